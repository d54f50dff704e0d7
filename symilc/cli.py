"""Command line: ``symilc SUBCOMMAND MODEL ...``; bad input becomes one line and exit status 2."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from symilc.errors import SymilcError, SymilcValueError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="symilc", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_synthesize(subparsers)
    return parser


def _write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same directory and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _parse_domain(text: str | None):
    if text is None:
        return None
    try:
        domain = [[float(v) for v in part.split(":")] for part in text.split(",")]
        if any(len(pair) != 2 for pair in domain):
            raise ValueError(text)
        return domain
    except ValueError as exc:
        raise SymilcValueError("--domain", f"{text!r} does not parse", "give lo:hi per state, e.g. -4:4,-4:4") from exc


def _run_synthesize(args) -> int:
    from symilc.problem import load_problem
    from symilc.synthesize import synthesize

    problem = load_problem(args.model)
    result = synthesize(problem, structure=args.structure, norm=args.norm,
                        scenarios="global" if args.global_ else args.scenarios, domain=_parse_domain(args.domain),
                        rho0_max=args.rho0_max, gain_bound=args.gain_bound, grid=args.grid, box=args.box)
    if result.success and args.output is not None:
        _write_atomic(Path(args.output), json.dumps(result.gain.to_dict(), indent=1))
    if args.json:
        print(json.dumps(dict(result.to_dict(), output=args.output if result.success else None)))
    else:
        print(result.message)
        if result.success and args.output is not None:
            print(f"gain written to {args.output}")
    return 0 if result.success else 1


def _add_synthesize(subparsers) -> None:
    sub = subparsers.add_parser("synthesize", help="synthesize the learning gain L (convex program for the smallest rho)",
                                description="Minimize sup_t ||I - B_L(t) C(t)|| of condition (7) over L; write L as JSON.")
    sub.add_argument("model", help="model file defining problem()")
    sub.add_argument("-o", "--output", help="gain JSON file to write (atomically; only when the solve succeeds)")
    sub.add_argument("--structure", default="constant", help="constant | pwc:K | pwl:K | poly:D (default constant)")
    sub.add_argument("--norm", default="2", help="2 | 1 | inf (default 2)")
    sub.add_argument("--rho0-max", type=float, default=None, help="bound on rho_0 = ||I - Itilde L(0) g_x(x_d(0))||")
    sub.add_argument("--gain-bound", type=float, default=None, help="bound on ||L(t)||")
    sub.add_argument("--global", dest="global_", action="store_true",
                     help="impose (7) for every g_x over a state domain (the vertices of a g_x box)")
    sub.add_argument("--domain", default=None, help="state box for --global, lo:hi per state, e.g. --domain=-4:4,-4:4")
    sub.add_argument("--box", default="interval", choices=["interval", "samples"],
                     help="how --global bounds g_x over the domain (default interval arithmetic)")
    sub.add_argument("--scenarios", default="vertices", choices=["vertices", "nominal"],
                     help="parameter scenarios without --global (default: nominal and the parameter-box vertices)")
    sub.add_argument("--grid", type=int, default=None, help="number of grid times on [0, T] (default the sample times)")
    sub.add_argument("--json", action="store_true", help="print one JSON object (rho, status, ...)")
    sub.set_defaults(run=_run_synthesize)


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
