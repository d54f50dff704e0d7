"""The docs site: it builds with warnings as errors, the API reference names every public name, every
command has its page, and a new page under docs/guide/ joins the navigation without editing anything."""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import symilc
from symilc.cli import build_parser
from symilc.version import VERSION

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def build(config: Path, site: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
                          capture_output=True, text=True, env=env, cwd=config.parent, timeout=300)


def test_every_public_name_is_in_the_api_reference():
    api = (DOCS / "api.md").read_text()
    documented = set(re.findall(r"^::: symilc\.(\w+)$", api, re.M))
    assert set(symilc.__all__) <= documented, sorted(set(symilc.__all__) - documented)


def test_every_command_has_a_page_with_its_options():
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    pages = "\n".join(p.read_text() for p in (DOCS / "commands").glob("*.md"))
    for name in commands:
        assert f"<!-- options: {name} -->" in pages, name


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site built from a copy of the docs with one extra page in docs/guide/ (the way engineers add one)."""
    work = tmp_path_factory.mktemp("docs")
    shutil.copytree(DOCS, work / "docs")
    shutil.copy(ROOT / "mkdocs.yml", work / "mkdocs.yml")
    shutil.copy(ROOT / "CHANGELOG.md", work / "CHANGELOG.md")   # the changelog page includes it
    (work / "docs" / "guide").mkdir(exist_ok=True)
    (work / "docs" / "guide" / "a-new-topic.md").write_text("# A new topic\n\nAdded without touching the nav.\n")
    built = build(work / "mkdocs.yml", work / "site")
    assert built.returncode == 0, built.stdout + built.stderr
    return work / "site", built.stdout + built.stderr


def test_the_site_builds_with_warnings_as_errors(site):
    path, log = site
    assert (path / "index.html").is_file() and (path / "api" / "index.html").is_file()
    assert "WARNING" not in log
    api = (path / "api" / "index.html").read_text()
    for name in ("load_problem", "verify", "PaperLaw", "write_report"):
        assert f'id="symilc.{name}"' in api, name


def test_a_page_added_under_guide_is_in_the_navigation(site):
    path, _ = site
    assert (path / "guide" / "a-new-topic" / "index.html").is_file()
    assert "A new topic" in (path / "index.html").read_text()     # the nav of every page lists it


def test_the_command_pages_carry_the_options_of_the_parser(site):
    path, _ = site
    page = (path / "commands" / "learn" / "index.html").read_text()
    for option in ("--iterations", "--tol", "--q-filter", "--plot"):
        assert option in page, option


def test_the_changelog_names_the_version_and_is_on_the_site(site):
    """The newest changelog entry is the package's version (semantic versioning: MAJOR.MINOR.PATCH)."""
    version = VERSION   # symilc/version.py, which the packaging reads (pyproject.toml: dynamic)
    assert re.fullmatch(r"\d+\.\d+\.\d+", version)
    headings = re.findall(r"^## (\S+)", (ROOT / "CHANGELOG.md").read_text(), re.M)
    assert headings[0] == version
    path, _ = site
    assert f"{version}" in (path / "changelog" / "index.html").read_text()
