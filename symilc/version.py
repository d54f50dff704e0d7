"""symilc's version, as installed: the one place it is read (a leaf)."""

from __future__ import annotations

from importlib import metadata


def version() -> str:
    """The installed distribution's version, or "unknown (not installed)" when run from a bare source tree."""
    try:
        return metadata.version("symilc")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"
