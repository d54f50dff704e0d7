"""symilc's own exceptions: every one names the offending field and how to fix it."""

from __future__ import annotations


class SymilcError(Exception):
    """Base class of every error symilc raises on purpose."""


class SymilcValueError(SymilcError, ValueError):
    """A value is wrong: ``field`` names it, the message says what would be right."""

    def __init__(self, field: str, problem: str, fix: str):
        self.field = field
        self.problem = problem
        self.fix = fix
        super().__init__(f"{field}: {problem}; {fix}")


class SymilcTypeError(SymilcError, TypeError):
    """A value has the wrong type: ``field`` names it, the message says what is accepted."""

    def __init__(self, field: str, problem: str, fix: str):
        self.field = field
        self.problem = problem
        self.fix = fix
        super().__init__(f"{field}: {problem}; {fix}")
