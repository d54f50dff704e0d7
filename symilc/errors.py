"""symilc's own exceptions: every one names the offending field and how to fix it."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


class SymilcError(Exception):
    """Base class of every error symilc raises on purpose: ``field`` names the input, ``fix`` says what is right.

    The message reads "field: problem; fix".

    Parameters
    ----------
    field : str
        The input at fault, as the caller spells it (an argument, an option such as --gain, a model field).
    problem : str
        What is wrong with it.
    fix : str
        What to give instead.
    """

    def __init__(self, field: str, problem: str, fix: str):
        self.field = field
        self.problem = problem
        self.fix = fix
        super().__init__(f"{field}: {problem}; {fix}")


class SymilcValueError(SymilcError, ValueError):
    """A value is wrong."""


class SymilcTypeError(SymilcError, TypeError):
    """A value has the wrong type."""


class SymilcAttributeError(SymilcError, AttributeError):
    """An attribute of a frozen object (a Problem, a complete Plant) was assigned or deleted."""


class SymilcRunError(RuntimeError):
    """A run that could not finish for a reason outside its input (a Dask worker lost too often, the
    scheduler gone): ``reason`` says what happened; the CLI prints it with the command that resumes (exit 1)."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


class SymilcWarning(UserWarning):
    """Something symilc did differently from what was asked, and why (e.g. a cached library it refused)."""


def existing_file(path, field: str, fix: str) -> Path:
    """``path`` as a Path to an existing file, or a SymilcValueError naming ``field`` with ``fix``."""
    path = Path(path)
    if not path.is_file():
        raise SymilcValueError(field, f"{str(path)!r} {'is a folder' if path.is_dir() else 'does not exist'}", fix)
    return path


def check_choice(value, choices, field: str):
    """``value`` when it is one of ``choices``, else a SymilcValueError naming ``field`` and the choices."""
    if value not in choices:
        raise SymilcValueError(field, f"{value!r} is unknown", f"use one of {', '.join(map(str, choices))}")
    return value


def output_file(path, field: str, suffixes: tuple[str, ...] = (), example: str = "results/NAME") -> Path:
    """``path`` as a Path symilc may write, checked before any work: the one rule for every output.

    The file's folder is created when it is missing (``writable_folder``) and must be writable; the path
    may not name a folder; with ``suffixes`` its suffix must be one of them. Anything else is a
    SymilcValueError naming ``field``.
    """
    if not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
        raise SymilcTypeError(field, "is empty" if isinstance(path, str) else f"is a {type(path).__name__}",
                              f"give a file path, e.g. {example}{(suffixes or ('',))[0]}")
    path = Path(path)
    if path.is_dir():
        raise SymilcValueError(field, f"{str(path)!r} is a folder", f"give a file name in it, e.g. "
                               f"{path / Path(example).name}{(suffixes or ('',))[0]}")
    if suffixes and path.suffix.lower() not in suffixes:
        raise SymilcValueError(field, f"{str(path)!r} does not end in {' or '.join(suffixes)}",
                               f"give a file name like {example}{suffixes[0]}")
    writable_folder(path.parent, field)
    return path


def writable_folder(folder, field: str) -> Path:
    """``folder`` as a Path to a folder a file can be created in, created (with its parents) when it is missing;
    else a SymilcValueError naming ``field``."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise SymilcValueError(field, f"{str(folder)!r} is a file, not a folder", "give a folder")
    if not folder.is_dir():
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SymilcValueError(field, f"folder {str(folder)!r} cannot be created ({exc.strerror})",
                                   "give a folder inside one you can write, e.g. reports/") from exc
    try:   # a real probe: os.access says yes to root even where nothing can be created (/proc)
        fd, probe = tempfile.mkstemp(prefix=".symilc-probe-", dir=folder)
    except OSError as exc:
        raise SymilcValueError(field, f"folder {str(folder)!r} is not writable ({exc.strerror})",
                               "write into a folder you can create files in") from exc
    os.close(fd)
    os.unlink(probe)
    return folder
