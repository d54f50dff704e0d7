"""Command line: ``symilc SUBCOMMAND MODEL ...``; bad input becomes one line and exit status 2."""

from __future__ import annotations

import argparse
import sys

from symilc.errors import SymilcError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="symilc", description=__doc__)
    parser.add_subparsers(dest="command", required=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except SymilcError as exc:
        print(f"symilc {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
