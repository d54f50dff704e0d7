"""Deprecated since 0.2.0 (removed in 0.4.0): the shipped models' registry is ``symilc.shipped``.

``symilc.models.names()``, ``model_file()`` and ``FOLDER`` still work and warn. The model files themselves
are in the top-level ``models/`` folder (installed as data next to this module).
"""

from __future__ import annotations

import warnings

from symilc import shipped

warnings.warn("symilc.models is deprecated since symilc 0.2.0 and will be removed in 0.4.0; use symilc.shipped "
              "(names(), model_file(), folder())", DeprecationWarning, stacklevel=2)

names = shipped.names
model_file = shipped.model_file
FOLDER = shipped.folder()
