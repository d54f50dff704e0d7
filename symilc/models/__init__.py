"""The models shipped with symilc, one file each, installed with the package.

``symilc.load_problem("seed_example")`` (and every CLI command: ``symilc verify seed_example``) takes a
shipped model by its name as well as a model file by its path; a shipped name wins over a file of the
same name in the working folder.
"""

from __future__ import annotations

from pathlib import Path

FOLDER = Path(__file__).resolve().parent


def names() -> list[str]:
    """The shipped models' names, e.g. ``["linear_delay", "seed_example", ...]``."""
    return sorted(p.stem for p in FOLDER.glob("*.py") if not p.stem.startswith("_"))


def model_file(model) -> Path:
    """The file of the shipped model called ``model``, else ``model`` itself as a path."""
    if isinstance(model, str) and model in names():
        return FOLDER / f"{model}.py"
    return Path(model)
