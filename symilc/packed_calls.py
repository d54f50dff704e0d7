"""Independent elementary-function calls of CasADi's generated C packed into one vector call.

The C build of a fixed trial evaluates sin, cos, exp and log through glibc's vector math (libmvec) on a
broadcast scalar, so that a trial alone and the same trial in a SIMD lane give the same bits
(``templates/scalar_math.h``). A vector call costs what a broadcast one does, so calls whose arguments
are all known at one point of the interval can share it: the delayed state's functions at every stage
of an interval (their arguments are Hermite lookups of finished steps), the output's functions, a
delayed function's tangent. ``packed`` rewrites each of CasADi's straight-line functions so: every
call of one of ``FUNCTIONS`` takes along up to ``WIDTH - 1`` later calls of the same function whose
arguments need no other pending call, with the arithmetic those arguments need moved up before the
packed call. Everything else stays in CasADi's order: a call moved up keeps its result alive across
the calls in between (spilled: every register is caller-saved), while reordering all the arithmetic
would keep everything alive.

The rewrite renames CasADi's reused work variables into one variable per assignment (static single
assignment), so that moving a statement up can never read a later value of a reused name; every
statement is still evaluated once, with the same operation on the same operands, and libmvec computes
each lane alone: the packed build gives the bits of the unpacked one (tests/test_packed_calls.py).
A function whose body has a statement of another form than those CasADi writes for an SX function
(an assignment, a guarded store to ``res``, ``return 0``) is left as it is.
"""

from __future__ import annotations

import bisect
import re

FUNCTIONS = ("sin", "cos", "exp", "log")  # libmvec's (scalar_math.h: symilc_pack_*); not our own tanh and atan,
                                         # whose vector forms compute every branch and cost more than four scalars
WIDTH = 4                                 # the lanes of one packed call (two 2-wide calls on an SSE2 machine)
WINDOW = 1000                             # how many statements ahead a call looks for partners
PAD = "1.0"   # the unused lanes of a pack: an argument on every function's fast path (a copy of a lane's argument
              # would repeat libmvec's slow path of a |x| >= 2^23 in sin and cos, of 0 or < 0 in log)

_FUNCTION = re.compile(r"static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
                       r"casadi_real\* w, int mem\) \{\n")
_END = "\n  return 0;\n}\n"
_NAME = re.compile(r"\ba\d+\b")
_CALL = re.compile(rf"^(a\d+)=({'|'.join(FUNCTIONS)})\((a\d+)\);$")
_ASSIGN = re.compile(r"^(a\d+)=([^;]*);$")
_STORE = re.compile(r"^if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=(a\d+);$")
_REFERENCE = re.compile(r"\bv(\d+)\b")


def packed(code: str) -> str:
    """``code`` (CasADi's generated C) with the calls of every straight-line function packed."""
    out, start = [], 0
    for match in _FUNCTION.finditer(code):
        end = code.find(_END, match.end())
        body = _packed_body(code[match.end():end]) if end >= 0 else None
        if body is not None:
            out += [code[start:match.end()], body]
            start = end
    return "".join(out) + code[start:]


class _Statement:
    __slots__ = ("name", "text", "operands", "function")

    def __init__(self, name: str | None, text: str, operands: list[int], function: str | None = None):
        self.name, self.text, self.operands, self.function = name, text, operands, function


def _statements(body: str) -> list[_Statement] | None:
    """The body as statements in single assignment (``v<i>`` the value statement i assigns), or None."""
    current: dict[str, str] = {}
    statements: list[_Statement] = []

    def renamed(text: str) -> str:
        return _NAME.sub(lambda name: current[name.group(0)], text)

    for line in body.split("\n"):
        text = line.strip()
        if not text or line.startswith("  casadi_real "):
            continue
        if "w[" in text or "iw" in text:    # work vectors: not tracked here
            return None
        try:
            call, assign, store = _CALL.match(text), _ASSIGN.match(text), _STORE.match(text)
            if call:
                operand = current[call.group(3)]
                statement = _Statement(f"v{len(statements)}", "", [int(operand[1:])], call.group(2))
                current[call.group(1)] = statement.name
            elif assign:
                value = renamed(assign.group(2))
                statement = _Statement(f"v{len(statements)}", value, [int(i) for i in _REFERENCE.findall(value)])
                current[assign.group(1)] = statement.name
            elif store:
                text = renamed(text)
                statement = _Statement(None, text, [int(i) for i in _REFERENCE.findall(text)])
            else:
                return None
        except KeyError:    # a name read before it is assigned
            return None
        statements.append(statement)
    return statements


def _packed_body(body: str) -> str | None:
    statements = _statements(body)
    if statements is None:
        return None
    calls: dict[str, list[int]] = {}
    for i, s in enumerate(statements):
        if s.function:
            calls.setdefault(s.function, []).append(i)
    done = [False] * len(statements)
    lines: list[str] = []

    def needs(i: int) -> list[int] | None:
        """The statements not yet written that statement i needs, i first; None if one of them is a call."""
        order, stack, seen = [], [i], {i}
        while stack:
            j = stack.pop()
            order.append(j)
            for k in statements[j].operands:
                if not done[k] and k not in seen:
                    if statements[k].function:
                        return None
                    seen.add(k)
                    stack.append(k)
        return order

    def write(i: int) -> None:
        s = statements[i]
        if s.function:
            lines.append(f"  {s.name}={s.function}(v{s.operands[0]});")
        else:
            lines.append(f"  {s.name}={s.text};" if s.name else f"  {s.text}")
        done[i] = True

    for i, s in enumerate(statements):
        if done[i]:
            continue
        if not s.function:
            write(i)
            continue
        pack, later = [i], calls[s.function]
        for j in later[bisect.bisect_right(later, i):]:
            if len(pack) == WIDTH or j - i > WINDOW:
                break
            order = None if done[j] else needs(j)
            if order is not None:
                for k in sorted(order[1:]):   # CasADi's order is an order of dependence
                    write(k)
                pack.append(j)
        if len(pack) == 1:
            write(i)
            continue
        values = [f"v{statements[j].operands[0]}" for j in pack]
        values += [PAD] * (WIDTH - len(values))
        results = " ".join(f"{statements[j].name}=r[{lane}];" for lane, j in enumerate(pack))
        lines.append(f"  {{ symilc_pack r=symilc_pack_{s.function}((symilc_pack){{{', '.join(values)}}}); {results} }}")
        for j in pack:
            done[j] = True
    names = [s.name for s in statements if s.name]
    declarations = [f"  casadi_real {', '.join(names[k:k + 12])};" for k in range(0, len(names), 12)]
    return "\n".join(declarations + lines)
