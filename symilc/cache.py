"""The private on-disk cache of compiled trials: a folder only the current user can write, files only it wrote.

A compiled trial is a shared library that symilc loads into its own process, so whoever can write
the cache can run code as the user. The rules:

- **The folder.** ``$SYMILC_CACHE`` when it is set, else the platform's per-user cache folder
  (``platformdirs.user_cache_dir("symilc")``, e.g. ``~/.cache/symilc``), else ``symilc-<uid>`` in
  the system's temporary folder. A folder is created with mode 0700 and used only when it is
  owned by the current user and writable by nobody else (mode & 0o022 == 0), and every folder above
  it is owned by the user or root and writable by nobody else unless sticky (as /tmp). The first
  candidate that passes is used; when none does, a fresh private folder of this process (mkdtemp,
  removed at exit). A candidate that is refused is said once (a ``SymilcWarning``) with the reason.
- **The files.** Every file symilc puts into the cache (``store_file``, ``store_text``) gets a
  sidecar ``<file>.sha256`` with the SHA-256 of its content, written atomically before the file is
  moved into place; a file is used (``trusted``) only when it and its sidecar are regular files
  owned by the user, writable by nobody else, and the content's hash equals the recorded one.
  Anything else (a planted library, a changed mode, a wrong hash, no sidecar) is not loaded: the
  caller rebuilds it, and the reason is said once.
- **Builds.** A library is compiled in a private ``build_folder`` of the cache and moved into place
  complete; the build folders of a process that was killed are removed by the next build on the same
  host, and its partial files (``files.atomic_write``'s) by the next write of the same file.
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import os
import re
import shutil
import stat
import tempfile
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path

from symilc.errors import SymilcWarning
from symilc.files import atomic_write, host_tag, remove_stale

SIDECAR = ".sha256"
_LOCK = threading.Lock()
_SAID: set[str] = set()             # reasons already said in this process (each is said once)
_PRIVATE: dict[str, Path] = {}       # the per-process fallback folder, made at most once


def say_once(reason: str) -> None:
    """``reason`` as a SymilcWarning, the first time this process meets it."""
    with _LOCK:
        if reason in _SAID:
            return
        _SAID.add(reason)
    warnings.warn(reason, SymilcWarning, stacklevel=3)


def _uid() -> int:
    return os.geteuid()


def folder_problem(folder: Path) -> str | None:
    """Why ``folder`` may not hold libraries symilc loads (None: it may).

    It must be a real folder owned by the current user and not writable by group or others; every
    folder above it must be owned by the user or root and not writable by others unless sticky.
    """
    try:
        info = os.lstat(folder)
    except OSError as exc:
        return f"it cannot be read ({exc.strerror})"
    if not stat.S_ISDIR(info.st_mode):
        return "it is not a folder" + (" (a symbolic link)" if stat.S_ISLNK(info.st_mode) else "")
    if info.st_uid != _uid():
        return f"it is owned by uid {info.st_uid}, not by you (uid {_uid()})"
    if info.st_mode & 0o022:
        who = "others" if info.st_mode & 0o002 else "its group"
        return f"it is writable by {who} (mode {info.st_mode & 0o777:o})"
    for parent in folder.parents:
        try:
            up = os.stat(parent)
        except OSError as exc:
            return f"its parent {str(parent)!r} cannot be read ({exc.strerror})"
        if up.st_uid not in (0, _uid()):
            return f"its parent {str(parent)!r} is owned by uid {up.st_uid}"
        if up.st_mode & 0o022 and not up.st_mode & stat.S_ISVTX:
            return f"its parent {str(parent)!r} is writable by others (mode {up.st_mode & 0o777:o}) and not sticky"
    return None


def _prepared(folder: Path) -> tuple[Path, str | None]:
    """``folder`` created (0700) if missing, a link the user set up resolved; and why it cannot be used, or None."""
    folder = folder.absolute()
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        return folder, f"it cannot be created ({exc.strerror})"
    folder = folder.resolve()
    problem = folder_problem(folder)
    if problem is None and not os.access(folder, os.W_OK):
        problem = "it is not writable"
    return folder, problem


def _candidates() -> list[tuple[str, Path]]:
    out = []
    chosen = os.environ.get("SYMILC_CACHE")
    if chosen:
        out.append(("$SYMILC_CACHE", Path(chosen).expanduser()))
    try:
        import platformdirs

        out.append(("the user cache folder", Path(platformdirs.user_cache_dir("symilc", appauthor=False))))
    except Exception:   # noqa: BLE001 -- no home folder known: the next candidate serves
        pass
    out.append(("the temporary cache folder", Path(tempfile.gettempdir()) / f"symilc-{_uid()}"))
    return out


def cache_dir() -> Path:
    """The folder of compiled trials: the first candidate (module docstring) that passes the checks.

    Returns
    -------
    Path
        A folder owned by the current user, mode 0700 when symilc created it, writable by nobody else.
    """
    for label, folder in _candidates():
        real, problem = _prepared(folder)
        if problem is None:
            return real
        say_once(f"compile cache: not using {label} {str(folder)!r}: {problem}; compiled trials go elsewhere")
    with _LOCK:
        if "folder" not in _PRIVATE:
            private = Path(tempfile.mkdtemp(prefix="symilc-cache-"))
            atexit.register(shutil.rmtree, private, True)
            _PRIVATE["folder"] = private
    return _PRIVATE["folder"]


def _digest(path: Path) -> str:
    sha = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            sha.update(block)
    return sha.hexdigest()


def _record_digest(target: Path, digest: str) -> None:
    """``digest`` written (atomically, mode 0600) to ``target``'s sidecar, before ``target`` itself is put in place."""
    with atomic_write(target.with_name(target.name + SIDECAR), permissions=0o600) as handle:
        handle.write((digest + "\n").encode("ascii"))


def _file_problem(path: Path) -> str | None:
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return "it is missing"
    except OSError as exc:
        return f"it cannot be read ({exc.strerror})"
    if not stat.S_ISREG(info.st_mode):
        return "it is not a regular file"
    if info.st_uid != _uid():
        return f"it is owned by uid {info.st_uid}, not by you"
    if info.st_mode & 0o022:
        return f"it is writable by others (mode {info.st_mode & 0o777:o})"
    return None


def trusted(path) -> bool:
    """Whether the cached file ``path`` may be used: it exists, passes the owner and mode checks, and its
    content hash equals the one its sidecar recorded when symilc stored it. A file that exists but fails
    is said once (the caller rebuilds it); a missing file is simply False."""
    path = Path(path)
    if not os.path.lexists(path):
        return False
    sidecar = path.with_name(path.name + SIDECAR)
    problem = _file_problem(path)
    if problem is None:
        problem = _file_problem(sidecar)
        if problem is not None:
            problem = f"its recorded hash {sidecar.name}: {problem}"
    if problem is None:
        try:
            recorded = sidecar.read_text(encoding="ascii").strip()
            if recorded != _digest(path):
                problem = "its content does not match the hash recorded when it was built"
        except (OSError, UnicodeDecodeError) as exc:
            problem = f"its recorded hash cannot be read ({exc})"
    if problem is not None:
        say_once(f"compile cache: not loading {str(path)!r}: {problem}; rebuilding it")
        return False
    return True


def store_file(built, target, mode: int = 0o700) -> Path:
    """The file ``built`` (in the cache folder) moved onto ``target`` with ``mode`` after its hash is
    recorded in ``target``'s sidecar (written atomically, mode 0600)."""
    built, target = Path(built), Path(target)
    os.chmod(built, mode)
    _record_digest(target, _digest(built))
    os.replace(built, target)
    return target


def store_text(target, text: str) -> Path:
    """``text`` stored at ``target`` in the cache (atomically, mode 0600) with its recorded hash (of the bytes in
    hand: the file is not read back)."""
    target, content = Path(target), text.encode("utf-8")
    _record_digest(target, hashlib.sha256(content).hexdigest())
    with atomic_write(target, permissions=0o600) as handle:
        handle.write(content)
    return target


def read_trusted_text(path) -> str | None:
    """The text of the cached file ``path`` when it is ``trusted``, else None."""
    return Path(path).read_text(encoding="utf-8") if trusted(path) else None


def _temporary_prefix(kind: str) -> str:
    return f".{kind}.{host_tag()}-{os.getpid()}."


_STALE = r"\.build\.{host}-(\d+)\..*"   # a partial file is atomic_write's: removed by the next write of its target


@contextlib.contextmanager
def build_folder(parent) -> Iterator[Path]:
    """A private folder in the cache (``parent``) for one build, removed afterwards, also on SIGTERM or Ctrl-C;
    the build folders and partial files of processes of this host that are gone are removed first."""
    remove_stale(parent, _STALE.format(host=re.escape(host_tag())))
    with tempfile.TemporaryDirectory(prefix=_temporary_prefix("build"), dir=parent) as tmp:
        yield Path(tmp)
