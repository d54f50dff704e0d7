"""A study's folder: one manifest, one running study at a time, chunks that say which study wrote them.

- ``_study.json``, the manifest: the settings that decide the table (problem fingerprint, law, sampler,
  seed, sample count, ..., symilc's version) and ``identity``, the SHA-256 of those settings. It is
  written to a temporary file and linked into place, so it appears complete or not at all, and only
  once: a second run that races to create it finds the first one's (``os.link`` fails on an existing
  name, as ``O_EXCL`` does).
- ``_study.lock``: a run holds an exclusive ``flock`` on it from before it reads the manifest until it
  has written its last chunk; a second run into the same folder is refused at once. The lock goes
  with the process (a killed run leaves no stale lock).
- ``part-CCCCCC.parquet``: chunk C, written atomically, with the manifest's identity (and its
  settings) in the Parquet schema's metadata. A chunk is reused only when its identity is the
  folder's; a chunk of another study is an error naming what differs; an unreadable chunk or one
  of the wrong length is recomputed.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from pathlib import Path

from symilc.errors import SymilcTypeError, SymilcValueError
from symilc.files import atomic_write, parse_json, read_json

MANIFEST, LOCK = "_study.json", "_study.lock"
_KEY = b"symilc.study.identity"
_SETTINGS = b"symilc.study.settings"
MAX_MANIFEST_BYTES = 1 << 20


def arrow():
    """pyarrow with its parquet module, or None when it is not installed."""
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        return None
    return pyarrow


def identity(settings: dict) -> str:
    """The SHA-256 of the settings' canonical JSON (sorted keys): equal settings, equal identity."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def differences(old: dict, new: dict) -> list[str]:
    """The settings that differ, as "key: old vs new" (values shortened)."""
    def short(value) -> str:
        text = json.dumps(value, sort_keys=True)
        return text if len(text) <= 60 else text[:57] + "..."

    return [f"{key}: {short(old.get(key))} there vs {short(new.get(key))} here"
            for key in sorted(set(old) | set(new)) if old.get(key) != new.get(key)]


class StudyFolder:
    """The open folder of one study; ``close`` (or the ``with`` block's end) releases its lock.

    Parameters
    ----------
    out : str or os.PathLike
        The folder: new (created), or holding a study with the same settings (resumed).
    settings : dict
        JSON-able settings that decide the table.
    """

    def __init__(self, out, settings: dict):
        if not isinstance(out, (str, os.PathLike)):
            raise SymilcTypeError("out", f"is a {type(out).__name__}", "give a folder path or None")
        if arrow() is None:
            raise SymilcValueError("out", "needs pyarrow to write Parquet, which is not installed",
                                   "pip install 'symilc[study]', or run without out")
        folder = Path(out)
        if folder.exists() and not folder.is_dir():
            raise SymilcValueError("out", f"{str(folder)!r} is a file", "give a folder (new, or of the same study)")
        if not folder.parent.is_dir():
            raise SymilcValueError("out", f"{str(folder.parent)!r} does not exist", "give a folder in an existing one")
        folder.mkdir(exist_ok=True)
        self.folder = folder
        self.settings = json.loads(json.dumps(settings))
        self.identity = identity(self.settings)
        self._lock = os.open(folder / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock)
            raise SymilcValueError("out", f"{str(folder)!r} is in use by another running study",
                                   "wait until it has finished, or give another folder") from None
        try:
            self._manifest()
        except BaseException:
            self.close()
            raise

    def _manifest(self) -> None:
        path = self.folder / MANIFEST
        content = dict(self.settings, identity=self.identity)
        if not path.exists():
            try:
                with atomic_write(path, "w", permissions=0o644, exclusive=True) as handle:
                    json.dump(content, handle, indent=1)   # exclusive: another run may have created it first
                return
            except FileExistsError:
                pass
        old = self._read_manifest(path)
        if old.get("identity") != self.identity or {k: v for k, v in old.items() if k != "identity"} != self.settings:
            differ = differences({k: v for k, v in old.items() if k != "identity"}, self.settings)
            raise SymilcValueError("out", f"{str(self.folder)!r} holds a study with other settings "
                                   f"({'; '.join(differ) or 'its identity differs'})",
                                   "give a new folder, or the same settings to resume that study")

    def _read_manifest(self, path: Path) -> dict:
        fix = "give a new folder (this one does not hold a study symilc wrote)"
        old = read_json(path, "out", fix, MAX_MANIFEST_BYTES)
        if not isinstance(old, dict):
            raise SymilcValueError("out", f"{str(path)!r} is not a study manifest", fix)
        return old

    def part(self, index: int) -> Path:
        return self.folder / f"part-{index:06d}.parquet"

    def save(self, index: int, columns: dict) -> None:
        """Chunk ``index`` written atomically, stamped with this study's identity."""
        pa = arrow()
        table = pa.table(columns)
        table = table.replace_schema_metadata({_KEY: self.identity.encode(),
                                               _SETTINGS: json.dumps(self.settings, sort_keys=True).encode()})
        with atomic_write(self.part(index)) as handle:
            pa.parquet.write_table(table, handle)

    def load(self, index: int, rows: int) -> dict | None:
        """Chunk ``index`` when this study wrote it (None when missing, unreadable or of the wrong length:
        then it is recomputed); a chunk another study wrote is a SymilcValueError saying what differs."""
        path = self.part(index)
        if not path.exists():
            return None
        pq = arrow().parquet
        try:
            metadata = pq.read_schema(path).metadata or {}
        except (OSError, ValueError):
            return None
        if metadata.get(_KEY) != self.identity.encode():
            try:
                theirs = parse_json(metadata[_SETTINGS].decode("utf-8"), repr(str(path)), "out", "")
                differ = "; ".join(differences(theirs, self.settings)) or "its identity differs"
            except (KeyError, ValueError, TypeError, AttributeError):   # SymilcValueError: too deep, not JSON
                differ = "it carries no study identity"
            raise SymilcValueError("out", f"{str(path)!r} was written by another study ({differ})",
                                   "give a new folder; a folder holds one study")
        try:
            table = pq.read_table(path)
        except (OSError, ValueError):
            return None
        if table.num_rows != rows:
            return None
        return {name: (table[name].to_pylist() if name == "message" else table[name].to_numpy())
                for name in table.column_names}

    def close(self) -> None:
        """Release the lock (idempotent)."""
        if self._lock is not None:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            os.close(self._lock)
            self._lock = None

    def __enter__(self) -> StudyFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
