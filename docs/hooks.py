"""MkDocs hook: ``<!-- options: COMMAND -->`` in a page becomes the usage and the option table of
``symilc COMMAND``, read from the command line's own parser, so the pages cannot drift from ``--help``."""

from __future__ import annotations

import argparse
import re

from symilc.cli import build_parser

MARK = re.compile(r"<!-- options: (\w+) -->")


def _table(parser: argparse.ArgumentParser) -> str:
    rows = ["| argument | meaning |", "|---|---|"]
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if action.option_strings:
            name = ", ".join(action.option_strings)
            if action.nargs != 0:
                metavar = action.metavar or ("|".join(map(str, action.choices)) if action.choices else action.dest.upper())
                name += " " + (" ".join(metavar) if isinstance(metavar, tuple) else metavar)
        else:
            name = (action.metavar or action.dest).upper()
        rows.append(f"| `{name}` | {(action.help or '').replace('|', '&#124;')} |")
    usage = parser.format_usage().removeprefix("usage: ").strip()
    epilog = parser.epilog or ""
    return "\n".join([f"```\n{usage}\n```", "", *rows, "", f"```\n{epilog}\n```" if epilog else ""])


def on_page_markdown(markdown: str, **kwargs) -> str:
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    return MARK.sub(lambda m: _table(commands[m.group(1)]), markdown)
