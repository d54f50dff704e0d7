"""Every file symilc writes (checkpoints, trial files, gains, reports, figures, summaries) is written atomically.

The content goes to a temporary file in the target's folder, is flushed and fsync'ed, gets the
usual permissions (0666 less the umask) and is then ``os.replace``d onto the target in one step: a
crash or an error mid-write leaves the previous file exactly as it was (or no file), never half of one.

The temporary file is named ``.<target>.<host>-<pid>.<random>.tmp``. It is removed on any exception,
including the ``Terminated`` that the CLI raises on SIGTERM and the KeyboardInterrupt of SIGINT; one left
by a process killed outright (SIGKILL, a power cut) is removed by the next write of the same target on
the same host once its process is gone.

Every file symilc reads from a user goes through the bounded readers at the end (``read_text``,
``read_json``, ``read_npz``): a size limit before reading, a nesting limit before parsing, array
headers checked against what the caller needs before anything is allocated.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import secrets
import socket
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from symilc.errors import SymilcValueError


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", permissions: int | None = None, exclusive: bool = False) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``, on error it is removed.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)write; its folder must exist.
    mode : str
        "wb" (bytes) or "w" (text, UTF-8).
    permissions : int, optional
        The file's mode bits (e.g. 0o600 for a private file); default the usual ones, 0666 less the umask.
    exclusive : bool
        Create ``path`` only if it does not exist (a hard link, atomic): when another writer made it first, the
        new content is dropped and FileExistsError is raised.

    Returns
    -------
    context manager yielding the open temporary file.
    """
    path = Path(path)
    host = host_tag()
    remove_stale_temporaries(path, host)
    tmp = None
    try:
        fd, tmp = _new_temporary(path, host)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        if permissions is None:
            umask = os.umask(0)
            os.umask(umask)
            permissions = 0o666 & ~umask   # mkstemp makes 0600; give the file the usual permissions
        os.chmod(tmp, permissions)
        if exclusive:
            os.link(tmp, path)
            tmp.unlink()
        else:
            os.replace(tmp, path)
    except BaseException:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        raise
    finally:
        _UNFINISHED.discard(tmp)


_UNFINISHED: set[Path] = set()


def _new_temporary(path: Path, host: str) -> tuple[int, Path]:
    """A new temporary file beside ``path`` (its descriptor and name), named before it is made.

    The name joins ``_UNFINISHED`` before the file exists, so that a signal landing anywhere between its creation
    and the caller's cleanup (even before ``atomic_write`` holds the name) still leaves ``remove_unfinished`` a
    name to remove."""
    while True:
        name = path.parent / f".{path.name}.{host}-{os.getpid()}.{secrets.token_hex(6)}.tmp"
        _UNFINISHED.add(name)
        try:
            return os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o600), name
        except FileExistsError:   # another writer's (48 random bits: practically never); not ours to remove
            _UNFINISHED.discard(name)


def remove_unfinished() -> list[Path]:
    """The temporary files this process began and did not finish, removed (the CLI calls it on its way out after
    a signal or an error, whatever point the write had reached)."""
    removed = []
    for name in list(_UNFINISHED):
        with contextlib.suppress(OSError):
            if name.exists():
                name.unlink()
                removed.append(name)
        _UNFINISHED.discard(name)
    return removed


def write_npz(handle: IO, arrays: dict, compress: bool = False) -> None:
    """``arrays`` (name -> array) as a numpy .npz archive on the open binary ``handle``.

    As ``numpy.savez``, but a write cut short (a signal) abandons the archive: no zip object is left for the garbage
    collector to flush later into the closed file (numpy's savez closes its archive only on success)."""
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    archive = zipfile.ZipFile(handle, mode="w", compression=method, allowZip64=True)
    try:
        for name, value in arrays.items():
            with archive.open(f"{name}.npy", mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
        archive.close()
    except BaseException:
        archive.fp = None   # abandoned half-written (the caller removes the file): nothing may flush it later
        raise


def host_tag() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())[:40] or "host"


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:   # it exists but belongs to someone else
        return True
    return True


def remove_stale_temporaries(path, host: str | None = None) -> list[Path]:
    """The temporary files of ``atomic_write`` for ``path`` left by dead processes of this host, removed.

    Returns
    -------
    list of Path
        The files removed (a temporary file of a live process, or of another host, is left alone).
    """
    path = Path(path)
    host = host or host_tag()
    return remove_stale(path.parent, re.escape(f".{path.name}.{host}-") + r"(\d+)\.[^.]+\.tmp")


def remove_stale(folder, pattern: str) -> list[Path]:
    """The entries of ``folder`` whose name matches ``pattern`` (its first group: the pid of the process that
    made them) and whose process is gone, removed (files, or folders with what they hold)."""
    import shutil

    regex, removed = re.compile(pattern), []
    try:
        candidates = list(Path(folder).iterdir())
    except OSError:
        return removed
    for candidate in candidates:
        match = regex.fullmatch(candidate.name)
        if match and int(match.group(1)) != os.getpid() and not process_alive(int(match.group(1))):
            with contextlib.suppress(OSError):
                if candidate.is_dir() and not candidate.is_symlink():
                    shutil.rmtree(candidate)
                else:
                    candidate.unlink()
                removed.append(candidate)
    return removed


def write_bytes(path, content: bytes) -> Path:
    """``content`` written atomically to ``path``; returns the path."""
    with atomic_write(path, "wb") as handle:
        handle.write(content)
    return Path(path)


def write_text(path, text: str) -> Path:
    """``text`` written atomically (UTF-8) to ``path``; returns the path."""
    return write_bytes(path, text.encode("utf-8"))


def save_figure(figure, path, **options) -> Path:
    """A matplotlib figure written atomically, in the format of the path's suffix (default png)."""
    path = Path(path)
    with atomic_write(path, "wb") as handle:
        figure.savefig(handle, format=path.suffix.lstrip(".").lower() or "png", **options)
    return path


# --- reading what a user hands symilc: bounded before anything is allocated or recursed -------------------------
MAX_JSON_DEPTH = 64   # nesting a symilc file ever needs is below 10


def read_text(path, field: str, fix: str, max_bytes: int) -> str:
    """The UTF-8 text of ``path`` (a byte-order mark accepted and dropped), at most ``max_bytes`` long.

    Every refusal is a SymilcValueError naming ``field`` with ``fix``: a file larger than the bound
    (checked before it is read), one that is not UTF-8 text.
    """
    path = Path(path)
    size = path.stat().st_size
    if size > max_bytes:
        raise SymilcValueError(field, f"{str(path)!r} is {size} bytes, more than the {max_bytes} this file can need", fix)
    with open(path, "rb") as handle:
        data = handle.read(size + 1)   # read(n) allocates n bytes at once: the file's size, not the bound
    if len(data) > size:   # it grew while being read
        raise SymilcValueError(field, f"{str(path)!r} grew while it was read", "give a file that is not being written")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SymilcValueError(field, f"{str(path)!r} is not UTF-8 text ({exc.reason} at byte {exc.start})", fix) from exc


_JSON_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]')


def json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON ``text`` (strings skipped), found without recursion."""
    depth = deepest = 0
    for token in _JSON_TOKENS.finditer(text):
        char = token.group(0)
        if char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    return deepest


def parse_json(text: str, where: str, field: str, fix: str, max_depth: int = MAX_JSON_DEPTH):
    """``text`` parsed as JSON after its nesting is checked against ``max_depth`` (a SymilcValueError otherwise)."""
    depth = json_depth(text)
    if depth > max_depth:
        raise SymilcValueError(field, f"{where} nests {depth} levels deep, more than {max_depth}", fix)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SymilcValueError(field, f"{where} is not JSON ({exc.msg} at line {exc.lineno})", fix) from exc


def read_json(path, field: str, fix: str, max_bytes: int, max_depth: int = MAX_JSON_DEPTH):
    """The JSON in ``path``: its size bounded before reading, its nesting before parsing (``read_text``, ``parse_json``)."""
    return parse_json(read_text(path, field, fix, max_bytes), repr(str(path)), field, fix, max_depth)


def read_npz(path, field: str, fix: str, shapes: dict, optional: tuple[str, ...] = (),
             max_bytes: int = 1 << 32, fields: dict | None = None, text: tuple[str, ...] = ()) -> dict:
    """The arrays ``shapes`` names from the .npz ``path``, each header checked before its array is allocated.

    Parameters
    ----------
    path : str or os.PathLike
        The .npz file (numpy's zip of .npy members; nothing pickled is ever loaded).
    field, fix : str
        What a SymilcValueError names, and the fix it gives.
    shapes : dict
        {name: element count the array must have, or None (any count)}.
    optional : tuple of str
        Names in ``shapes`` that may be absent.
    max_bytes : int
        The most bytes one array may declare.
    fields : dict, optional
        {name: the field a wrong element count of that array names} (default ``field``).
    text : tuple of str
        Names whose array may be text (numpy's unicode dtype); every other array must be numeric.

    Returns
    -------
    dict
        {name: ndarray} of the arrays present. A member whose header declares more bytes than its
        own uncompressed size, than ``max_bytes``, or another element count than ``shapes`` gives, or
        of another kind than numbers (or text, see ``text``), is refused before anything is read.
    """
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise SymilcValueError(field, f"{str(path)!r} is not an .npz file ({exc})", fix) from exc
    out = {}
    with archive:
        members = {info.filename: info for info in archive.infolist()}
        for name, count in shapes.items():
            info = members.get(f"{name}.npy")
            if info is None:
                if name in optional:
                    continue
                raise SymilcValueError(field, f"{str(path)!r} has no array {name!r}", fix)
            try:
                with archive.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                              else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = reader(member)
            except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
                raise SymilcValueError(field, f"array {name!r} of {str(path)!r} has no valid header ({exc})", fix) from exc
            elements = math.prod(shape)
            declared = elements * dtype.itemsize
            if dtype.kind not in ("biufU" if name in text else "biuf") or dtype.hasobject:
                raise SymilcValueError(field, f"array {name!r} of {str(path)!r} has dtype {dtype}", fix)
            if declared > min(info.file_size, max_bytes):
                raise SymilcValueError(field, f"array {name!r} of {str(path)!r} declares shape {shape} "
                                       f"({declared} bytes) in a member of {info.file_size} bytes", fix)
            if count is not None and elements != count:
                raise SymilcValueError((fields or {}).get(name, field), f"array {name!r} of {str(path)!r} has shape {shape} "
                                       f"({elements} numbers); {count} are needed", fix)
        try:
            with np.load(path, allow_pickle=False) as data:
                out = {name: data[name] for name in shapes if f"{name}.npy" in members}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise SymilcValueError(field, f"{str(path)!r} is not readable ({exc})", fix) from exc
    return out
