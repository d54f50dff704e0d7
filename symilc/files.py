"""Every file symilc writes (checkpoints, trial files, gains, reports, figures, summaries) is written atomically.

The content goes to a temporary file in the target's folder, is flushed and fsync'ed, gets the
usual permissions (0666 less the umask) and is then ``os.replace``d onto the target in one step: a
crash or an error mid-write leaves the previous file exactly as it was (or no file), never half of one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``, on error it is removed.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)write; its folder must exist.
    mode : str
        "wb" (bytes) or "w" (text, UTF-8).

    Returns
    -------
    context manager yielding the open temporary file.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
