"""Read-only objects: a Problem and a complete Plant cannot change after they are built.

Every public attribute is read-only: assignment and deletion raise a SymilcAttributeError naming
the fix, numpy arrays are stored non-writeable, and a CasADi expression is handed out as a copy, so
an in-place edit (``problem.reference[0] = ...``) cannot reach the object either. Compiled code built
from such an object (its CasADi Functions, its compiled trial) therefore never goes stale.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from symilc.errors import SymilcAttributeError


def readonly(value):
    """``value`` as stored on a frozen object: arrays non-writeable copies, lists tuples, the rest as is."""
    if isinstance(value, np.ndarray):
        value = value.copy()
        value.flags.writeable = False
    elif isinstance(value, list):
        value = tuple(value)
    return value


class Expression:
    """A read-only CasADi SX attribute: reading it gives a copy (the same symbols, a new matrix)."""

    def __set_name__(self, owner, name: str) -> None:
        self.slot = "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        value = obj.__dict__[self.slot]
        return None if value is None else ca.SX(value)


class Frozen:
    """Base class whose attributes are set only through ``_set`` (by the class's own methods)."""

    _fix = "build a new object"

    def __setattr__(self, name: str, value) -> None:
        raise SymilcAttributeError(f"{type(self).__name__.lower()}.{name}", "is read-only", self._fix)

    def __delattr__(self, name: str) -> None:
        raise SymilcAttributeError(f"{type(self).__name__.lower()}.{name}", "cannot be deleted", self._fix)

    def _set(self, **values) -> None:
        for name, value in values.items():
            slot = name if not isinstance(getattr(type(self), name, None), Expression) else "_" + name
            object.__setattr__(self, slot, readonly(value))
