"""The command line through >= 80 malformed inputs: every one is a single line on stderr and exit 2.

Models, flags, gain files, trial files and output paths, each rejected before any numerics (so the
walk is fast: ``symilc.cli.main`` in-process). A traceback, any exception other than argparse's
SystemExit(2), a second stderr line or another exit status fails the test.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import symilc
from symilc.cli import main

TINY = dict(name='"tiny"', nominal="1.0", bounds="(0.8, 1.2)", f="-a*x + 0.1*x_tau", B="1.0", g="x",
            reference="ca.sin(t)", horizon="1.0", sample_time="0.1", delay_bounds="(0.01, 0.02)", delay="0.015",
            x0="[0.0]", gain="0.5", extra="", before="")

TEMPLATE = """import casadi as ca
import symilc
{before}

def problem():
    plant = symilc.Plant(states=1, inputs=1, outputs=1, name={name})
    x, x_tau, t = plant.x, plant.x_tau, plant.t
    a = plant.parameter("a", nominal={nominal}, bounds={bounds})
    plant.set_dynamics(f={f}, B={B})
    plant.set_output(g={g})
    {extra}
    return symilc.Problem(plant, reference={reference}, horizon={horizon}, sample_time={sample_time},
                          delay_bounds={delay_bounds}, delay={delay}, x0={x0}, gain={gain})
"""


def model_text(**changes) -> str:
    return TEMPLATE.format(**{**TINY, **changes})


BAD_MODELS = {   # name: file text (or None: the file is not written)
    "missing": None,
    "empty": "",
    "syntax error": "def problem(:\n",
    "raises on import": "raise RuntimeError('boom')\n",
    "imports nothing known": "import no_such_module_for_symilc\n",
    "no problem()": "x = 1\n",
    "problem not callable": "problem = 3\n",
    "problem() raises": "def problem():\n    raise RuntimeError('model author bug')\n",
    "problem() returns a number": "def problem():\n    return 3\n",
    "problem() needs an argument": "def problem(x):\n    return x\n",
    "nominal is a word": model_text(nominal='"one"'),
    "bounds are words": model_text(bounds='("a", "b")'),
    "bounds exclude nominal": model_text(bounds="(2.0, 3.0)"),
    "bounds are one number": model_text(bounds="5"),
    "f wrong shape": model_text(f="ca.vertcat(x, x)"),
    "f uses u": model_text(f="plant.u"),
    "f is a string": model_text(f='"x + 1"'),
    "B uses x": model_text(B="x"),
    "g uses x_tau": model_text(g="x_tau"),
    "no output": model_text(extra="plant.g = None"),
    "horizon negative": model_text(horizon="-1.0"),
    "horizon a word": model_text(horizon='"ten"'),
    "horizon nan": model_text(horizon='float("nan")'),
    "sample time does not divide": model_text(sample_time="0.3"),
    "sample time zero": model_text(sample_time="0.0"),
    "delay bounds reversed": model_text(delay_bounds="(0.02, 0.01)"),
    "delay bounds one number": model_text(delay_bounds="0.01"),
    "delay outside bounds": model_text(delay="0.5"),
    "x0 wrong size": model_text(x0="[0.0, 1.0]"),
    "x0 nan": model_text(x0='[float("nan")]'),
    "x0 words": model_text(x0='["zero"]'),
    "reference wrong shape": model_text(reference="ca.vertcat(t, t)"),
    "reference uses x": model_text(reference="x"),
    "gain wrong shape": model_text(gain="[[1.0, 2.0]]"),
    "gain uses x": model_text(gain="x"),
    "state bound a word": model_text(extra='plant.set_state_bound("big")'),
    "state bound negative": model_text(extra="plant.set_state_bound(-1.0)"),
    "zero states": model_text().replace("states=1", "states=0"),
    "states a string": model_text().replace("states=1", 'states="1"'),
    "empty name": model_text(name='""'),
    "parameter name not an identifier": model_text().replace('parameter("a"', 'parameter("1a"'),
    "history wrong shape": model_text(extra="plant.set_history(ca.vertcat(t, t))"),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Every file the walk needs, written once: models, gain files, trial files, folders."""
    root = tmp_path_factory.mktemp("fuzz")
    good = root / "tiny.py"
    good.write_text(model_text())
    other = root / "other.py"
    other.write_text(model_text(name='"other"', horizon="2.0"))
    paths = {"root": root, "good": good, "other": other, "folder": root / "a_folder"}
    paths["folder"].mkdir()
    for name, text in BAD_MODELS.items():
        path = root / f"bad_{len(paths)}.py"
        if text is not None:
            path.write_text(text)
        paths[f"model:{name}"] = path
    (root / "binary.py").write_bytes(b"\x00\xff\xfe binary")
    paths["model:binary"] = root / "binary.py"
    paths["model:not python"] = root / "notes.txt"
    paths["model:not python"].write_text("hello")
    paths["model:a folder"] = paths["folder"]
    paths["model:no gain"] = root / "no_gain.py"
    paths["model:no gain"].write_text(model_text(gain="None"))

    problem = symilc.load_problem(good)
    gains = {
        "not json": "{",
        "a list": "[1, 2]",
        "no structure": json.dumps({"coefficients": [[[1.0]]], "horizon": 1.0}),
        "unknown structure": json.dumps({"structure": "spline", "coefficients": [[[1.0]]], "horizon": 1.0}),
        "wrong shape": json.dumps({"structure": "constant", "coefficients": [[[1.0, 2.0]]], "horizon": 1.0}),
        "nan coefficients": '{"structure": "constant", "coefficients": [[[NaN]]], "horizon": 1.0}',
        "word coefficients": json.dumps({"structure": "constant", "coefficients": "one", "horizon": 1.0}),
        "two constants": json.dumps({"structure": "constant", "coefficients": [[[1.0]], [[2.0]]], "horizon": 1.0}),
        "poly for another horizon": json.dumps({"structure": "poly", "coefficients": [[[1.0]], [[0.1]]],
                                                "horizon": 7.0}),
        "fingerprint a list": json.dumps({"structure": "constant", "coefficients": [[[1.0]]], "horizon": 1.0,
                                          "fingerprint": [1]}),
        "horizon a word": json.dumps({"structure": "constant", "coefficients": [[[1.0]]], "horizon": "ten"}),
        "info a string": json.dumps({"structure": "constant", "coefficients": [[[1.0]]], "horizon": 1.0,
                                     "info": "x"}),
        "structure a list": json.dumps({"structure": ["poly"], "coefficients": [[[1.0]]], "horizon": 1.0}),
        "bad expression": json.dumps({"structure": "expression", "coefficients": [[[1.0]]], "horizon": 1.0,
                                      "expression": "garbage"}),
    }
    for name, text in gains.items():
        path = root / f"gain_{len(paths)}.json"
        path.write_text(text)
        paths[f"gain:{name}"] = path
    paths["gain:binary"] = root / "binary.json"
    paths["gain:binary"].write_bytes(b"\xff\xfe\x00")
    paths["gain:missing"] = root / "no_gain.json"
    paths["gain:a folder"] = paths["folder"]
    paths["gain:for another model"] = symilc.Gain.constant([[0.5]], 2.0).save(
        root / "other_gain.json", symilc.load_problem(other))

    t = problem.timepts.tolist()
    header = "# x0: 0.0\nt,u1,y1\n"
    rows = "".join(f"{v!r},0.0,0.1\n" for v in t)
    trials = {
        "empty": "",
        "no x0 line": "t,u1,y1\n" + rows,
        "bad x0 line": "# x0: zero\nt,u1,y1\n" + rows,
        "x0 too long": "# x0: 0.0, 1.0\nt,u1,y1\n" + rows,
        "too few rows": header + "".join(rows.splitlines(True)[:3]),
        "no u column": "# x0: 0.0\nt,y1\n" + "".join(f"{v!r},0.1\n" for v in t),
        "a word in a row": header + rows.replace("0.1\n", "abc\n", 1),
        "a short row": header + rows.replace(",0.0,0.1\n", ",0.0\n", 1),
        "wrong times": header + "".join(f"{2 * v!r},0.0,0.1\n" for v in t),
        "y not measured": header + "".join(f"{v!r},0.0,\n" for v in t),
        "nan input": header + rows.replace(",0.0,", ",nan,", 1),
    }
    for name, text in trials.items():
        path = root / f"trial_{len(paths)}.csv"
        path.write_text(text)
        paths[f"trial:{name}"] = path
    paths["trial:missing"] = root / "no_trial.csv"
    paths["trial:wrong suffix"] = root / "trial.txt"
    paths["trial:wrong suffix"].write_text(header + rows)
    paths["trial:binary csv"] = root / "binary.csv"
    paths["trial:binary csv"].write_bytes(b"\xff\xfe\x00\x01")
    np.save(root / "one.npy", np.zeros(3))
    paths["trial:one npy array"] = root / "one.npz"
    (root / "one.npy").rename(paths["trial:one npy array"])
    np.savez(root / "keys.npz", t=t)
    paths["trial:npz missing keys"] = root / "keys.npz"
    paths["trial:good"] = root / "trial_ok.csv"
    paths["trial:good"].write_text(header + rows)
    return paths


def cases(files) -> dict[str, list[str]]:
    p = {k: str(v) for k, v in files.items()}
    root, good, folder = files["root"], p["good"], p["folder"]
    missing = str(Path(good) / "no" / "folder")   # under a file: a folder that cannot be created
    out = {}
    for name in BAD_MODELS:
        out[f"verify model {name}"] = ["verify", p[f"model:{name}"]]
    for name in ("binary", "not python", "a folder"):
        out[f"learn model {name}"] = ["learn", p[f"model:{name}"]]
    for command in ("synthesize", "learn", "report -o x.pdf", "trial -o t.csv"):
        out[f"{command} model problem() raises"] = [*command.split(), p["model:problem() raises"]]
    for name in [k.split(":", 1)[1] for k in p if k.startswith("gain:")]:
        out[f"learn gain {name}"] = ["learn", good, "--gain", p[f"gain:{name}"]]
    for command in ("verify", "report -o r.pdf"):
        out[f"{command} gain for another model"] = [*command.split(), good, "--gain", p["gain:for another model"]]
    for name in [k.split(":", 1)[1] for k in p if k.startswith("trial:") and k != "trial:good"]:
        out[f"measured trial {name}"] = ["learn", good, "--measured", p[f"trial:{name}"],
                                         "--next", str(root / "next.csv")]
    out |= {
        "measured without --next": ["learn", good, "--measured", p["trial:good"]],
        "--next without --measured": ["learn", good, "--next", str(root / "n.csv")],
        "--next into a missing folder": ["learn", good, "--measured", p["trial:good"], "--next", missing + "/n.csv"],
        "--next wrong suffix": ["learn", good, "--measured", p["trial:good"], "--next", str(root / "n.txt")],
        "--next a folder": ["learn", good, "--measured", p["trial:good"], "--next", folder],
        "--iterations 0": ["learn", good, "--iterations", "0"],
        "--iterations -3": ["learn", good, "--iterations", "-3"],
        "--iterations word": ["learn", good, "--iterations", "ten"],
        "--tol 0": ["learn", good, "--tol", "0"],
        "--tol nan": ["learn", good, "--tol", "nan"],
        "--tol -1": ["learn", good, "--tol", "-1"],
        "--delay outside": ["learn", good, "--delay", "5"],
        "--delay nan": ["learn", good, "--delay", "nan"],
        "--q-filter negative": ["learn", good, "--q-filter", "-1"],
        "--q-filter nan": ["learn", good, "--q-filter", "nan"],
        "--q-filter zero": ["verify", good, "--q-filter", "0"],
        "--q-filter above the Nyquist rate": ["verify", good, "--q-filter", "1e6"],
        "--q-filter negative, no gain": ["verify", p["model:no gain"], "--q-filter", "-2"],
        "trial --q-filter negative": ["trial", good, "--q-filter", "-1", "-o", str(root / "t.csv")],
        "trial --weights with the paper law": ["trial", good, "--weights", "1", "-o", str(root / "t.csv")],
        "trial gain for another model": ["trial", good, "--gain", p["gain:for another model"], "-o",
                                         str(root / "t.csv")],
        "--noise negative": ["learn", good, "--noise", "-1", "0"],
        "--noise nan": ["learn", good, "--noise", "nan", "0"],
        "--noise one value": ["learn", good, "--noise", "1"],
        "--seed negative": ["learn", good, "--noise", "0.1", "0", "--seed", "-1"],
        "--law unknown": ["learn", good, "--law", "nope"],
        "--save a folder": ["learn", good, "--save", folder],
        "--save wrong suffix": ["learn", good, "--save", str(root / "run.txt")],
        "--save missing folder": ["learn", good, "--save", missing + "/run.npz"],
        "--plot missing folder": ["learn", good, "--plot", missing + "/run.png"],
        "--plot unknown extension": ["learn", good, "--plot", str(root / "run.xyz")],
        "--plot a folder": ["learn", good, "--plot", folder],
        "--plot into /proc": ["learn", good, "--plot", "/proc/run.png"],
        "learn unknown option": ["learn", good, "--bogus"],
        "learn no model": ["learn"],
        "verify --delays outside": ["verify", good, "--delays", "0.5"],
        "verify --confirm -1": ["verify", good, "--confirm", "-1"],
        "verify --norm 7": ["verify", good, "--norm", "7"],
        "verify --delay-tol 0": ["verify", good, "--delay-tol", "0"],
        "verify --delay-tol word": ["verify", good, "--delay-tol", "fine"],
        "verify --weights with the paper law": ["verify", good, "--weights", "1", "2"],
        "learn --u-max with the paper law": ["learn", good, "--u-max", "1"],
        "learn --law noilc with --q-filter": ["learn", good, "--law", "noilc", "--q-filter", "3"],
        "learn --law noilc four weights": ["learn", good, "--law", "noilc", "--weights", "1", "2", "3", "4"],
        "learn --law gradient --robust": ["learn", good, "--law", "gradient", "--robust"],
        "study --plot unknown extension": ["study", good, "--plot", str(root / "s.xyz")],
        "study --out in a missing folder": ["study", good, "--out", missing + "/parts"],
        "study --samples 0": ["study", good, "--samples", "0", "--scheduler", "serial"],
        "synthesize -o a folder": ["synthesize", good, "-o", folder],
        "synthesize -o /proc": ["synthesize", good, "-o", "/proc/g.json"],
        "synthesize -o missing folder": ["synthesize", good, "-o", missing + "/g.json"],
        "synthesize -o wrong suffix": ["synthesize", good, "-o", str(root / "g.txt")],
        "synthesize --structure unknown": ["synthesize", good, "--structure", "spline"],
        "synthesize --structure pwc:0": ["synthesize", good, "--structure", "pwc:0"],
        "synthesize --structure poly:x": ["synthesize", good, "--structure", "poly:x"],
        "synthesize --structure poly:-1": ["synthesize", good, "--structure", "poly:-1"],
        "synthesize --norm 3": ["synthesize", good, "--norm", "3"],
        "synthesize --grid 0": ["synthesize", good, "--grid", "0"],
        "synthesize --grid -5": ["synthesize", good, "--grid", "-5"],
        "synthesize --domain words": ["synthesize", good, "--global", "--domain", "a:b"],
        "synthesize --domain without --global": ["synthesize", good, "--domain=-1:1"],
        "synthesize --domain wrong size": ["synthesize", good, "--global", "--domain=-1:1,-1:1"],
        "synthesize --rho0-max -1": ["synthesize", good, "--rho0-max", "-1"],
        "synthesize --gain-bound nan": ["synthesize", good, "--gain-bound", "nan"],
        "report -o a folder": ["report", good, "-o", folder],
        "report -o wrong suffix": ["report", good, "-o", str(root / "r.txt")],
        "report -o missing folder": ["report", good, "-o", missing + "/r.pdf"],
        "report -o /proc": ["report", good, "-o", "/proc/r.pdf"],
        "report --iterations 0": ["report", good, "-o", str(root / "r.pdf"), "--iterations", "0"],
        "report --structure unknown": ["report", good, "-o", str(root / "r.pdf"), "--structure", "x"],
        "report --skip unknown": ["report", good, "-o", str(root / "r.pdf"), "--skip", "everything"],
        "reproduce --outdir missing": ["reproduce", "seed", "--outdir", missing],
        "reproduce --outdir /proc": ["reproduce", "seed", "--outdir", "/proc"],
        "reproduce --outdir a file": ["reproduce", "seed", "--outdir", good],
        "reproduce --iterations 0": ["reproduce", "seed", "--outdir", str(root), "--iterations", "0"],
        "reproduce unknown what": ["reproduce", "everything"],
        "reproduce --gain missing": ["reproduce", "seed", "--outdir", str(root), "--gain", p["gain:missing"]],
        "trial -o wrong suffix": ["trial", good, "-o", str(root / "t.txt")],
        "trial -o missing folder": ["trial", good, "-o", missing + "/t.csv"],
        "trial -o a folder": ["trial", good, "-o", folder],
        "unknown command": ["bogus"],
        "no command": [],
    }
    return out


def run_cli(argv, capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:   # argparse: usage errors
        code = exc.code
    return code, capsys.readouterr().err


def test_the_walk_is_long_enough(files):
    assert len(cases(files)) >= 80


def test_every_malformed_input_is_one_line_and_exit_2(files, capsys, monkeypatch):
    monkeypatch.chdir(files["root"])   # report -o x.pdf and trial -o t.csv land here if they ever ran
    failures = []
    for name, argv in cases(files).items():
        try:
            code, err = run_cli(argv, capsys)
        except Exception as exc:   # a traceback: the bug this test exists for
            failures.append(f"{name}: raised {type(exc).__name__}: {exc}")
            continue
        lines = err.strip().splitlines()
        if code != 2 or len(lines) != 1 or not lines[0].startswith("symilc") or "Traceback" in err:
            failures.append(f"{name}: exit {code}, stderr {err!r}")
    assert not failures, "\n".join(failures)


def test_messages_name_the_field_and_the_fix(files, capsys):
    """Spot checks that the one line says what is wrong and what to do."""
    checks = {
        "verify model problem() raises": ("model: problem() in", "RuntimeError: model author bug", "fix problem()"),
        "verify model nominal is a word": ("parameter 'a'", "'one'", "give a number"),
        "synthesize -o missing folder": ("--output: folder", "cannot be created", "a folder inside one you can write"),
        "synthesize -o /proc": ("--output: folder '/proc' is not writable",),
        "--plot unknown extension": ("--plot:", ".png or .pdf or .svg"),
        "learn gain for another model": ("--gain:", "made for 'other'", "horizon T: 2.0 (gain) vs 1.0 (here)",
                                         "--force"),
        "reproduce --outdir missing": ("--outdir: folder", "cannot be created"),
        "verify model sample time does not divide": ("0.3 does not divide horizon 1;", "0.25 (N = 4) or 0.5 (N = 2)"),
        "--q-filter negative, no gain": ("--q-filter: is -2 rad/s", "0 < CUTOFF < pi/dT"),
        "trial gain for another model": ("--gain:", "made for 'other'", "(symilc synthesize ", " -o gain.json)"),
    }
    all_cases = cases(files)
    for name, parts in checks.items():
        code, err = run_cli(all_cases[name], capsys)
        assert code == 2
        for part in parts:
            assert part in err, (name, part, err)
