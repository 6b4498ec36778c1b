"""The package's shape: layers that run one way, no import cycle at module or package
level, no global state changed by ``import pvfc``, and the results page's table
(docs/results.md) generated from the variable registry.

:data:`LAYERS` is the house's one layer table: ARCHITECTURE.md and docs/extending.md
cite it, they do not restate it."""

import ast
import os
import pathlib
import subprocess
import sys

import pvfc
from pvfc.sim import variables

SRC = pathlib.Path(pvfc.__file__).parent
ROOT = SRC.parent.parent

#: module prefix → layer (the longest matching prefix wins). An import goes to the same
#: layer or down, never up (but for :data:`HANDOFFS`). Every module has a prefix here
#: (a new package or top-level module is given its layer when it is added).
LAYERS = {
    # the bottom floor: pure helpers and the parts' contracts, importing no layer above
    "pvfc.linalg": 0, "pvfc.params": 0, "pvfc.integrators": 0, "pvfc.runtime": 0,
    "pvfc.parts": 0, "pvfc.version": 0, "pvfc.safeio": 0, "pvfc.registry": 0,
    "pvfc.lanes": 0,  # vmap with the lanes last (the batch's program)
    "pvfc.fields": 1,  # velocity fields and the task's reference
    "pvfc.core": 2,  # general PVFC for any mechanical system
    "pvfc.models": 3,  # robots, payload, the cooperative plant's equations, environment
    "pvfc.sensors": 4, "pvfc.control": 4, "pvfc.plants": 4,  # the parts
    "pvfc.sim": 5,  # the closed loop, timing, metrics, variables, Result and its writer
    "pvfc.scenarios": 6, "pvfc.analysis": 6,  # schema, loading, building, checks, batch
    "pvfc.io": 7, "pvfc.viz": 7, "pvfc.study": 7,  # result files read back, figures, studies
    "pvfc.identify": 7,  # the robots' parameters and odometry from their own logs
    "pvfc.deploy": 7,  # one robot's controller as a program of its own, its wire layout
    "pvfc.cli": 8, "pvfc.cli_render": 8, "pvfc.__main__": 8,  # the command line
    "pvfc": 9,  # the package's own __init__: the public API over everything
}  # fmt: skip

#: upward imports allowed: a result's hand-off to its plotters (inside the method, as
#: python-control's .plot() does)
HANDOFFS = {
    ("pvfc.sim.result", "pvfc.viz.figures"),
    ("pvfc.sim.result", "pvfc.viz.animation"),
    ("pvfc.core.simulate", "pvfc.viz.core_plots"),
    ("pvfc.scenarios.run", "pvfc.deploy.lockstep"),  # network.split: the period cut at the wire
}


def layer(module: str) -> int:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[best]


def modules():
    for f in sorted(SRC.rglob("*.py")):
        rel = f.relative_to(SRC.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), f


def imports(path: pathlib.Path, module: str):
    """``(imported module, line, inside a function)`` for every pvfc import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    in_func, typing_only = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for n in ast.walk(node):
                in_func.add(id(n))
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for n in ast.walk(node):
                typing_only.add(id(n))
    pkg = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue  # annotations only, never imported at run time
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            # `from a.b import c` imports a.b.c when c is a module, else a.b (_resolve)
            names = [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            if name == "pvfc" or name.startswith("pvfc."):
                yield name, node.lineno, id(node) in in_func


def _resolve(name: str) -> str:
    """``pvfc.x.y`` names a module or a symbol of a module: the module."""
    mods = {m for m, _ in modules()}
    while name not in mods and "." in name:
        name = name.rsplit(".", 1)[0]
    return name


def package(module: str) -> str:
    """The package-level node of a module: ``pvfc.X`` (a subpackage or a top-level
    module), or ``pvfc`` itself."""
    return ".".join(module.split(".")[:2])


def import_graph(level: str) -> dict[str, set[str]]:
    """Who imports whom at run time (module- and function-level imports; annotations
    only and the documented :data:`HANDOFFS` left out), between modules or packages.

    Parameters
    ----------
    level : {"module", "package"}
        The nodes: modules, or :func:`package` of each.
    """
    node = (lambda m: m) if level == "module" else package
    graph: dict[str, set[str]] = {}
    for mod, path in modules():
        for name, _, _ in imports(path, mod):
            target = _resolve(name)
            if (mod, target) in HANDOFFS:
                continue
            a, b = node(mod), node(target)
            graph.setdefault(a, set())
            if a != b:
                graph[a].add(b)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan's algorithm,
    iterative): each is a set of nodes that import each other round a circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_every_module_has_a_layer():
    """Only the package's ``__init__`` falls to the catch-all ``pvfc``: a new package
    or top-level module is given its layer in :data:`LAYERS`."""
    bare = [m for m, _ in modules() if m != "pvfc" and layer(m) == LAYERS["pvfc"]]
    assert not bare, f"modules without a layer in LAYERS: {bare}"


def test_no_module_imports_a_higher_layer():
    bad = []
    for mod, path in modules():
        for name, line, _ in imports(path, mod):
            target = _resolve(name)
            if layer(target) > layer(mod) and (mod, target) not in HANDOFFS:
                bad.append(f"{path.relative_to(SRC)}:{line} {mod} (layer {layer(mod)}) "
                           f"imports {target} (layer {layer(target)})")  # fmt: skip
    assert not bad, "\n".join(bad)


def test_the_layer_check_can_fail():
    """The check sees an upward import (a control module importing the loop), and the
    bottom-floor helpers sit below every layer that uses them."""
    assert layer("pvfc.control.decentralized") < layer("pvfc.sim.loop")
    assert layer("pvfc.safeio.atomic") == 0 and layer("pvfc.io.netcdf") == 7
    assert layer("pvfc.sim.result_file") == layer("pvfc.sim.result") < layer("pvfc.io.netcdf")


def test_no_import_cycles_between_modules_or_packages():
    """No circle of imports at run time, between modules nor between packages (the
    strongly connected components of both graphs are single nodes): the result's writer
    is the sim layer's own (``sim.result_file``), io only reads files back, and the
    bottom floor (``safeio``) imports nothing above it."""
    for level in ("module", "package"):
        found = cycles(import_graph(level))
        assert not found, f"{level}-level import cycles: {found}"


def test_the_cycle_check_can_fail():
    """Tarjan's components on graphs with known circles: a 2-cycle, a 3-cycle beside a
    chain, a self-contained DAG; and the package graph of the tree before this round's
    change (io.netcdf ↔ sim.result through Result and save_result, with io ↔ scenarios
    ↔ sim through the bottom-floor helpers then in io)."""
    assert cycles({"a": {"b"}, "b": {"a"}}) == [["a", "b"]]
    g = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": {"e"}, "e": set()}
    assert cycles(g) == [["a", "b", "c"]]
    assert cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []
    before = {
        "pvfc.io": {"pvfc.sim", "pvfc.scenarios"},  # io.netcdf: Result, validate
        "pvfc.sim": {"pvfc.io"},  # sim.result: save_result; sim.aot: io.atomic
        "pvfc.scenarios": {"pvfc.io", "pvfc.sim"},  # load: io.safe_yaml; base: io.render
    }
    assert cycles(before) == [["pvfc.io", "pvfc.scenarios", "pvfc.sim"]]


def test_function_level_imports_say_why():
    """A function-level import of a pvfc module is a documented hand-off or buys
    start-up time, and says so in a comment (the CLI and the package's __init__ defer
    their imports as a whole, which their docstrings say)."""
    bad = []
    for mod, path in modules():
        if mod in ("pvfc", "pvfc.cli"):
            continue
        lines = path.read_text(encoding="utf-8").splitlines()
        for _, line, in_func in imports(path, mod):
            if not in_func:
                continue
            context = " ".join(lines[max(0, line - 3) : line]).lower()
            if "hand-off" not in context and "start-up" not in context:
                bad.append(f"{path.relative_to(SRC)}:{line}")
    assert not bad, "function-level imports without a reason: " + ", ".join(bad)


def test_import_pvfc_changes_no_jax_setting():
    code = (
        "import os, pvfc, jax; print(jax.config.jax_enable_x64, "
        "jax.config.jax_compilation_cache_dir, os.environ.get('XLA_FLAGS'))"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True,
        env={**env, "PVFC_CACHE_DIR": "/nonexistent-pvfc-cache"},
    ).stdout.split()  # fmt: skip
    assert out == ["False", "None", "None"], out
    code = "import pvfc, jax; pvfc.configure(cache=False); print(jax.config.jax_enable_x64)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_importing_every_module_creates_no_jax_backend():
    # configure() can place XLA's threads only before JAX creates its CPU client; a
    # module that makes a jax.Array at import time (a constant) creates it
    mods = sorted(
        ".".join(p.relative_to(SRC.parent).with_suffix("").parts)
        for p in SRC.rglob("*.py")
        if p.name != "__main__.py"
    )
    mods = [m.removesuffix(".__init__") for m in mods]
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        "from jax._src import xla_bridge\n"
        "print(xla_bridge.backends_are_initialized())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_float32_gets_a_clear_error():
    # without a configure() call every entry point configures on first use
    # (tests/test_float64.py); a process that switched float64 off gets the error
    code = (
        "import pvfc\n"
        "pvfc.configure(x64=False, cache=False)\n"
        "from pvfc.scenarios.build import build\n"
        "try:\n"
        "    build(pvfc.load_scenario('paper'))\n"
        "except RuntimeError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pvfc needs float64" in out.stdout and "pvfc.configure()" in out.stdout


def test_the_results_page_variable_table_is_the_registry():
    """docs/results.md (the README's table moved there with the docs site) shows the
    result variables exactly as :data:`pvfc.sim.variables.REGISTRY` defines them."""
    page = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
    assert variables.markdown_table() in page


def test_unknown_result_variable_is_an_error():
    import numpy as np
    import pytest

    from pvfc.sim.result import Result

    data = {"robot_x": np.zeros((1, 2)), "object_xx": np.zeros(1)}
    r = Result(time=np.zeros(1), data=data, scenario=pvfc.load_scenario("paper"))
    with pytest.raises(KeyError, match="unknown result variable 'object_xx'"):
        r.to_xarray()
