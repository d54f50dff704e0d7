"""The import graph of symilc is a DAG with no upward arrows: every module sits in one layer (listed here, once) and
imports only from its own layer or below; imports inside functions count the same as those at the top."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent / "symilc"

# lowest first; a module may import from its own layer or any below it, never from above
LAYERS = [
    # leaves: errors, helpers, the norms, the shipped-model registry (its files are data, at the top), the budget
    # and the decision (pure records)
    ["symilc.errors", "symilc.frozen", "symilc.files", "symilc.progress", "symilc.results", "symilc.mathfmt",
     "symilc.pointwise", "symilc.rates", "symilc.norms", "symilc.qfilter", "symilc.shipped",
     "symilc.hints", "symilc.lifted.budget", "symilc.lifted.decision", "symilc.version", "symilc.cache",
     "symilc.study_folder", "symilc.bridge", "symilc.law_protocol", "symilc.model_certificate",
     "symilc.parameter_sample", "symilc.packed_calls"],
    ["symilc.models"],   # the deprecated alias of the registry
    ["symilc.plant"],
    ["symilc.problem", "symilc.stepping", "symilc.implicit"],
    ["symilc.simulation", "symilc.desired", "symilc.gain"],
    ["symilc.sensitivities", "symilc.condition", "symilc.laws", "symilc.experiment"],
    ["symilc.bounds", "symilc.lifted.dense", "symilc.learning", "symilc.synthesis", "symilc.design_model",
     "symilc.model_free"],
    ["symilc.lifted.operator", "symilc.reproduce"],
    ["symilc.lifted.maps"],
    ["symilc.lifted", "symilc.cells"],
    ["symilc.verification", "symilc.model_laws", "symilc.inverse_law", "symilc.studies"],
    ["symilc.pipeline", "symilc.comparison"],
    ["symilc.report"],
    ["symilc", "symilc.cli"],
    ["symilc.__main__"],
    ["symilc.demo"],
]


def modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def layer_of(name: str) -> int:
    for i, layer in enumerate(LAYERS):
        for entry in layer:
            if name == entry or (entry.endswith(".*") and name.startswith(entry[:-1])):
                return i
    raise KeyError(name)


def _without_moved_names(tree: ast.Module) -> ast.Module:
    """The module without its module-level ``__getattr__``: the deprecated aliases of names that moved to a module
    above (``symilc.model_laws.compare_laws`` -> ``symilc.comparison``) import it only when the old name is used."""
    tree.body = [n for n in tree.body if not (isinstance(n, ast.FunctionDef) and n.name == "__getattr__")]
    return tree


def imports(path: pathlib.Path, known: set[str]) -> set[str]:
    """The symilc modules ``path`` imports (``from symilc import x`` names module x when x is one)."""
    found = set()
    for node in ast.walk(_without_moved_names(ast.parse(path.read_text()))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            targets = ([f"{node.module}.{a.name}" for a in node.names] if node.module == "symilc"
                       else [node.module])
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        for target in targets:
            while target not in known and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in known and target.startswith("symilc"):
                found.add(target)
    return found


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports(path, set(mods)) - {name} for name, path in mods.items()}


def test_every_module_has_a_layer():
    missing = [name for name in modules() if not _has_layer(name)]
    assert not missing, f"place these modules in LAYERS: {missing}"


def _has_layer(name: str) -> bool:
    try:
        layer_of(name)
    except KeyError:
        return False
    return True


def test_no_upward_import():
    upward = [f"{a} (layer {layer_of(a)}) imports {b} (layer {layer_of(b)})"
              for a, targets in graph().items() for b in targets if layer_of(b) > layer_of(a)]
    assert not upward, "\n".join(upward)


def test_no_cycle():
    edges, state, cycles = graph(), {}, []

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(edges):
        if node not in state:
            visit(node, [node])
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("source, bad", [("from symilc.cli import main\n", "symilc.cli"),
                                         ("def f():\n    import symilc.report\n", "symilc.report")])
def test_the_parser_sees_top_level_and_lazy_imports(tmp_path, source, bad):
    path = tmp_path / "m.py"
    path.write_text(source)
    assert bad in imports(path, set(modules()))
