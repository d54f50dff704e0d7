"""The registry of the models shipped with symilc: their names and files. A leaf: it imports nothing of symilc.

The example plants live in the top-level ``models/`` folder of the source tree, one Python file each, and
the wheel installs that folder as ``symilc/models/`` (data, not a package). A shipped model is loaded
through the same loader as a user's model file (``symilc.load_problem``): this module only says where
the files are. ``symilc.load_problem("seed_example")`` and every command (``symilc verify seed_example``)
take a shipped model by its name; a shipped name wins over a file of the same name in the working folder.
"""

from __future__ import annotations

import difflib
import re
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def folder() -> Path:
    """The folder of the shipped model files: ``symilc/models`` in an installed wheel, else the source tree's
    ``models/`` (an editable install or a checkout on ``PYTHONPATH``)."""
    installed = _HERE / "models"
    return installed if any(installed.glob("*.py")) else _HERE.parent / "models"


def names() -> list[str]:
    """The shipped models' names, sorted, e.g. ``["linear_delay", "multi_sample_delay", "seed_example", ...]``."""
    return sorted(p.stem for p in folder().glob("*.py") if not p.stem.startswith("_"))


def is_shipped(model) -> bool:
    """Whether ``model`` is the name of a shipped model."""
    return isinstance(model, str) and model in names()


def model_file(model) -> Path:
    """The file of the shipped model called ``model``, else ``model`` itself as a path."""
    return folder() / f"{model}.py" if is_shipped(model) else Path(model)


def summary(name: str) -> str:
    """The first sentence of the shipped model ``name``'s module docstring (what ``symilc models`` lists), up to a
    colon that introduces an equation: an abbreviation's full stop (e.g., i.e.) does not end it."""
    import ast

    doc = ast.get_docstring(ast.parse(model_file(name).read_text(encoding="utf-8"))) or ""
    paragraph = " ".join(doc.strip().split("\n\n")[0].split())
    return _SENTENCE_END.split(paragraph, maxsplit=1)[0].rstrip(".:")


_SENTENCE_END = re.compile(r"(?<!\be\.g)(?<!\bi\.e)(?:\. |: )")   # a full stop or colon, not an abbreviation's


def closest(model) -> str | None:
    """The shipped model name closest to ``model`` (a typo's "did you mean"), or None when none is close."""
    if not isinstance(model, str):
        return None
    stem = Path(model).stem if model.endswith(".py") else model
    match = difflib.get_close_matches(stem, names(), n=1, cutoff=0.6)
    return match[0] if match else None
