"""symilc's version: the one place it is written (a leaf). The packaging reads it from here
(``pyproject.toml``: ``[tool.setuptools.dynamic]``), so the version a tree reports is the tree's own, whatever
distribution is installed beside it."""

from __future__ import annotations

VERSION = "0.3.0"


def version() -> str:
    """symilc's version (``VERSION``)."""
    return VERSION
