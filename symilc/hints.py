"""What the command line tells a user to run next: one sentence per situation, shared by every command.

The same situation gets the same words from every command: a missing gain (``missing_gain``: the gain
``symilc synthesize MODEL`` proposes and the command that writes it), a law that does not converge as it
runs (``cure``: the Q-filter verify's frozen-time check suggests), and the step after a success. Each hint
is a ``Hint``: why, and the exact command line, built from the options the user gave so that copying it
runs the next step on the same model, gain and law: the law is the CLI's {option: value} mapping of the law
options given, written into a command by ``law_flags`` alone, and every word is quoted by ``command``.
"""

from __future__ import annotations

import math
import os
import shlex
from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Hint:
    """One suggested next step: ``reason`` in words and the ``command`` to run (a shell line)."""

    reason: str
    command: str

    def __str__(self) -> str:
        return f"next: {self.command}   # {self.reason}"


def command(*words) -> str:
    """``words`` as one shell line, quoted where a word needs it (``symilc verify 'my model.py'``)."""
    return shlex.join(str(w) for w in words if w is not None)


def nice_below(value: float) -> float:
    """The largest of 1, 2, 3, 5 x 10^k at or below 0.7 ``value``: a round cutoff with a margin under a bound."""
    target = 0.7 * value
    exponent = math.floor(math.log10(target))
    for mantissa in (5, 3, 2, 1):
        if mantissa * 10.0 ** exponent <= target:
            return float(f"{mantissa * 10.0 ** exponent:.12g}")
    return float(f"{10.0 ** exponent:.12g}")


def nice_above(value: float) -> float:
    """The smallest of 1, 2, 5 x 10^k at or above 1.5 ``value``: a round tolerance with a margin over a floor."""
    target = 1.5 * value
    exponent = math.floor(math.log10(target))
    for mantissa in (1, 2, 5, 10):
        if mantissa * 10.0 ** exponent >= target:
            return float(f"{mantissa * 10.0 ** exponent:.12g}")
    return float(f"{10.0 ** (exponent + 1):.12g}")


def word(value) -> str:
    """``value`` as a command-line word that reads back as the same value: a float in its shortest such form
    (``10``, ``1e-05``, ``0.1``), a path or anything else as its text."""
    if isinstance(value, float):
        short = f"{value:g}"
        return short if float(short) == value else repr(value)
    return os.fspath(value) if isinstance(value, os.PathLike) else str(value)


def law_flags(law: Mapping[str, object]) -> list[str]:
    """The words of the law options ``law`` ({"--option": value} as the CLI collects them from what the user gave):
    a flag alone for True, a flag and each element of a list or tuple, a flag and its value otherwise; None and
    False are left out. The one place a next step's law options are written (``command`` quotes them)."""
    words = []
    for flag, value in law.items():
        if value is None or value is False:
            continue
        words.append(flag)
        if value is not True:
            words += [word(v) for v in value] if isinstance(value, (list, tuple)) else [word(value)]
    return words


def missing_gain(model: str, design, more_inputs: bool = False) -> Hint:
    """No gain given and the model proposes none: the gain ``symilc synthesize MODEL`` proposes (``design``, its
    ``SynthesisResult`` with the default options) and the command that writes it. Every command says this.
    ``more_inputs``: the plant has more inputs than outputs, so no L of any structure meets (7) (I - B_L g_x B keeps
    an eigenvalue 1); the next step is then a model-based law, which needs no (7)."""
    if not design.meets and more_inputs:
        return Hint("no gain: the model proposes none and no --gain was given, and with more inputs than outputs no "
                    "gain L of any structure meets (7) (I - B_L g_x B keeps an eigenvalue 1); the model-based laws "
                    "need no (7)", command("symilc", "verify", model, "--law", "noilc"))
    if design.meets:
        coefficients = [[round(float(v), 4) for v in row] for row in design.gain.evaluate([0.0])[0]]
        reason = (f"no gain: the model proposes none and no --gain was given; symilc synthesize proposes the constant "
                  f"L = {coefficients} (rho* = {design.rho:.3g} < 1): this writes it, then pass --gain gain.json")
    else:
        reason = ("no gain: the model proposes none and no --gain was given, and no constant L meets (7) "
                  f"({design.message}); try a time-varying structure")
        return Hint(reason, command("symilc", "synthesize", model, "-o", "gain.json", "--structure", "poly:3"))
    return Hint(reason, command("symilc", "synthesize", model, "-o", "gain.json"))


def cutoff_bound(verdict) -> float | None:
    """The largest Q-filter cutoff (rad/s) under which verify's frozen-time row of ``verdict``'s law passes (sup
    |Q| r(w) below 1 - ``Budget.certificate_margin``), or None when no low-pass Q makes it pass."""
    frozen = verdict.results.get("frozen")
    bound = None if frozen is None else frozen.suggest_cutoff(target=1.0 - verdict.budget.certificate_margin)
    return None if bound is None or not math.isfinite(bound) or bound <= 0 else bound


def suggested_cutoff(verdict) -> float | None:
    """The Q-filter cutoff (rad/s) verify's frozen-time check suggests for ``verdict``'s law: ``cutoff_bound``
    rounded down with a margin (``nice_below``), or None when verify knows no such cure."""
    bound = cutoff_bound(verdict)
    return None if bound is None else nice_below(bound)


def after_verify(model: str, verdict, law: Mapping[str, object]) -> Hint | None:
    """The next step after ``symilc verify`` of the law ``law`` (as ``law_flags`` takes it): verify a law that
    applies (when this one does not), write the proposed gain, the cure of a law that does not converge (a
    Q-filter below the suggested cutoff, where the frozen-time row fails; a synthesized gain, where the model's own
    gain misses (7)), or, when it converges, the learning run of the same law."""
    if verdict.laws_that_apply:
        applies = verdict.laws_that_apply[0]
        return Hint(f"the law asked for does not apply to this plant ({verdict.checked}); {applies} does",
                    command("symilc", "verify", model, "--law", applies))
    design = verdict.results.get("proposal")
    if design is not None:
        return missing_gain(model, design, verdict.results.get("more_inputs", False))
    if verdict.converges is True:
        return Hint("verify certifies convergence: run the learning loop",
                    command("symilc", "learn", model, *law_flags(law)))
    cutoff = suggested_cutoff(verdict)
    q_filter = law.get("--q-filter")
    frozen_failed = any(c.kind == "frozen" and c.status == "fail" for c in verdict.checks)
    # a lower cutoff cures only what the frozen-time row finds: where that row passes with the law's own Q, the
    # divergence lies elsewhere (a delay, a parameter), and a lower cutoff can make it worse
    if cutoff is not None and frozen_failed and (q_filter is None or q_filter > cutoff):
        return Hint(f"the cure verify found: a Q-filter with cutoff below {cutoff_bound(verdict):.3g} rad/s (its "
                    "frozen-time row)",
                    command("symilc", "verify", model, *law_flags({**law, "--q-filter": cutoff})))
    condition = next((c for c in verdict.checks if c.kind == "(7)" and c.status == "fail" and c.value is not None), None)
    if condition is not None and law.get("--gain") is None:   # the model's own L misses (7): a gain made for the box
        return Hint(f"(7) fails with the model's gain (sup rho = {condition.value:.3g}): symilc synthesize designs a gain "
                    "for the whole box; then verify with --gain gain.json and the same options",
                    command("symilc", "synthesize", model, "-o", "gain.json"))
    return None


def rerun(argv: list[str], option: str, value) -> str:
    """The command line ``symilc ARGV`` again with ``option`` set to ``value`` (replaced when it was given)."""
    words = list(argv)
    for i, given in enumerate(words):
        if given == option and i + 1 < len(words):
            words[i + 1] = word(value)
            return command("symilc", *words)
        if given.startswith(option + "="):
            words[i] = f"{option}={word(value)}"
            return command("symilc", *words)
    return command("symilc", *words, option, word(value))


def verify_first(model: str, law: Mapping[str, object], what: str) -> Hint:
    """``what`` went wrong in a run (learn, report) of the law ``law`` (as ``law_flags`` takes it): verify says
    whether that law converges as it runs and names the cure when it knows one."""
    return Hint(f"{what}; verify says why and names the cure when it knows one",
                command("symilc", "verify", model, *law_flags(law)))
