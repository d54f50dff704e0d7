"""symilc's own exceptions: every one names the offending field and how to fix it."""

from __future__ import annotations

from pathlib import Path


class SymilcError(Exception):
    """Base class of every error symilc raises on purpose: ``field`` names the input, ``fix`` says what is right.

    The message reads "field: problem; fix".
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


def existing_file(path, field: str, fix: str) -> Path:
    """``path`` as a Path to an existing file, or a SymilcValueError naming ``field`` with ``fix``."""
    path = Path(path)
    if not path.is_file():
        raise SymilcValueError(field, f"{str(path)!r} does not exist", fix)
    return path


def check_choice(value, choices, field: str):
    """``value`` when it is one of ``choices``, else a SymilcValueError naming ``field`` and the choices."""
    if value not in choices:
        raise SymilcValueError(field, f"{value!r} is unknown", f"use one of {', '.join(map(str, choices))}")
    return value
