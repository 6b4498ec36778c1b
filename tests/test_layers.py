"""The package's shape: layers that run one way (docs/extending.md), no global state
changed by ``import pvfc``, and a README table generated from the variable registry."""

import ast
import os
import pathlib
import subprocess
import sys

import pvfc
from pvfc.sim import variables

SRC = pathlib.Path(pvfc.__file__).parent
ROOT = SRC.parent.parent

#: module prefix → layer (the longest matching prefix wins); docs/extending.md
LAYERS = {
    "pvfc.linalg": 0, "pvfc.params": 0, "pvfc.integrators": 0, "pvfc.runtime": 0,
    "pvfc.parts": 0, "pvfc.version": 0, "pvfc.safeio.atomic": 0, "pvfc.safeio.render": 0,
    "pvfc.safeio.safe_yaml": 0,
    "pvfc.fields": 1,
    "pvfc.core": 2,
    "pvfc.models": 3,
    "pvfc.sensors": 4, "pvfc.control": 4, "pvfc.plants": 4,
    "pvfc.sim": 5,
    "pvfc.scenarios": 6, "pvfc.analysis": 6,
    "pvfc.io": 7, "pvfc.viz": 7, "pvfc.study": 7,
    "pvfc.cli": 8, "pvfc.cli_render": 8,
    "pvfc": 9,  # the package's own __init__: the public API over everything
}  # fmt: skip

#: upward imports allowed: a result's hand-off to its writers and plotters (inside the
#: method, as python-control's .plot() does)
HANDOFFS = {
    ("pvfc.sim.result", "pvfc.io.netcdf"),
    ("pvfc.sim.result", "pvfc.viz.figures"),
    ("pvfc.sim.result", "pvfc.viz.animation"),
    ("pvfc.core.simulate", "pvfc.viz.core_plots"),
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
    """The check sees an upward import (a control module importing the loop)."""
    assert layer("pvfc.control.decentralized") < layer("pvfc.sim.loop")
    assert layer("pvfc.safeio.atomic") == 0 and layer("pvfc.io.netcdf") == 7


def test_no_import_cycles():
    """Module-level imports form a DAG (function-level ones are deferred by design)."""
    graph = {}
    for mod, path in modules():
        graph[mod] = {_resolve(n) for n, _, f in imports(path, mod) if not f} - {mod}
    state: dict = {}

    def visit(m, stack):
        state[m] = 1
        for n in graph.get(m, ()):
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*stack, m, n]))
            if n not in state:
                visit(n, [*stack, m])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [])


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
    code = (
        "import pvfc\n"
        "from pvfc.scenarios.build import build\n"
        "try:\n"
        "    build(pvfc.load_scenario('paper'))\n"
        "except RuntimeError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pvfc needs float64" in out.stdout and "pvfc.configure()" in out.stdout


def test_readme_variable_table_is_the_registry():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert variables.markdown_table() in readme


def test_unknown_result_variable_is_an_error():
    import numpy as np
    import pytest

    from pvfc.sim.result import Result

    data = {"robot_x": np.zeros((1, 2)), "object_xx": np.zeros(1)}
    r = Result(time=np.zeros(1), data=data, scenario=pvfc.load_scenario("paper"))
    with pytest.raises(KeyError, match="unknown result variable 'object_xx'"):
        r.to_xarray()
