"""symilc's own exceptions: every one names the offending field and how to fix it."""

from __future__ import annotations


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
