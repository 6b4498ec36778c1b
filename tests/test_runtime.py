"""pvfc.runtime: configure()'s one-kernel loops (what it sets, what it leaves alone, and
that the loop it compiles computes the run of XLA's default build to rounding), the core
claims, the process runtime (SIGTERM, warnings, the script's ending) and the one bounded
cache type that every module-level cache of the package is (an AST scan)."""

from __future__ import annotations

import ast
import importlib
import json
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from pvfc import runtime as config
from pvfc.runtime import Cache

_CHILD = r"""
import json, sys
import numpy as np
import pvfc
state = pvfc.configure(cache=False)
import jax
from pvfc.scenarios.build import build
loop = build(pvfc.load_scenario("paper", duration=2.0)).loop
p = loop.params(); c = loop.initial_carry(p, loop.initial)
n = jax.numpy.asarray(loop.n_logs)
text = jax.jit(loop.build_counted()).lower(p, c, jax.numpy.asarray(0), n).compile().as_text()
r = pvfc.simulate("paper", duration=2.0)
np.savez(sys.argv[1], x=r["object_x"], y=r["object_y"], phi=r["object_phi"], E=r["energy"])
print(json.dumps({"state": state["loop_kernel"], "kernels": text.count("xla_cpu_small_call"),
                  "flags": __import__("os").environ.get("XLA_FLAGS", "")}))
"""


def _child(tmp_path, name, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PVFC_LOOP_KERNEL")}
    out = tmp_path / f"{name}.npz"
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(out)], capture_output=True, text=True,
        env={**base, **env}, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), np.load(out)


def test_the_one_kernel_loop_computes_the_default_builds_run_to_rounding(tmp_path):
    """The default: the chunk is one kernel (XLA's small-call), and XLA_FLAGS says why;
    ``PVFC_LOOP_KERNEL=0``: XLA's kernel-by-kernel build. Same arithmetic, rounded
    differently once LLVM sees the whole period: the object's pose and the virtual
    energy agree to 5e-13 over 2 s (measured 1.4e-15 m, 3.7e-14 rad, 3.9e-14 J)."""
    on, a = _child(tmp_path, "on")
    off, b = _child(tmp_path, "off", PVFC_LOOP_KERNEL="0")
    assert on["state"] == "one kernel" and on["kernels"] >= 1
    assert f"{config.LOOP_KERNEL_OPTION}={config.LOOP_KERNEL_BYTES}" in on["flags"]
    assert off["state"] == "off" and off["kernels"] == 0 and off["flags"] == ""
    for k in ("x", "y", "phi", "E"):
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=5e-13)


@pytest.mark.parametrize(
    "flags, want",
    [
        ("", f"--xla_backend_extra_options={config.LOOP_KERNEL_OPTION}=1073741824"),
        ("--xla_dump_to=/tmp/x", "--xla_dump_to=/tmp/x --xla_backend_extra_options="
         f"{config.LOOP_KERNEL_OPTION}=1073741824"),
        ("--xla_backend_extra_options=a=1 --xla_dump_to=/tmp/x",
         f"--xla_backend_extra_options=a=1,{config.LOOP_KERNEL_OPTION}=1073741824 "
         "--xla_dump_to=/tmp/x"),
    ],
)  # fmt: skip
def test_the_option_joins_the_callers_xla_flags(monkeypatch, flags, want):
    """XLA reads one ``--xla_backend_extra_options``: the caller's is extended, not
    replaced, and every other flag is kept."""
    monkeypatch.setattr(config, "_backends_initialized", lambda jax: False)
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert config._loop_kernel(None, True) == "one kernel"
    assert os.environ["XLA_FLAGS"] == want


def test_a_threshold_the_caller_set_is_left_alone(monkeypatch):
    monkeypatch.setattr(config, "_backends_initialized", lambda jax: False)
    mine = f"--xla_backend_extra_options={config.LOOP_KERNEL_OPTION}=0"
    monkeypatch.setenv("XLA_FLAGS", mine)
    assert config._loop_kernel(None, True) == "XLA_FLAGS"
    assert os.environ["XLA_FLAGS"] == mine


def test_too_late_once_jax_has_its_cpu_client():
    """XLA reads XLA_FLAGS when the CPU client is created: afterwards configure() says
    so and changes nothing (a flag in the environment would only mislabel the cache)."""
    code = (
        "import os, jax; jax.devices(); import pvfc\n"
        "print(pvfc.configure(cache=False)['loop_kernel'], repr(os.environ.get('XLA_FLAGS')))"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PVFC_LOOP_KERNEL")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["unchanged", "None"]


_FMA_CHILD = r"""
import json, os
import numpy as np
import pvfc
state = pvfc.configure(cache=False)
import jax
a, b, c = np.random.default_rng(7).standard_normal((3, 1000))
fused = np.asarray(jax.jit(lambda a, b, c: a * b + c)(a, b, c))
print(json.dumps({"fma": state["fma"], "equal": int((fused == a * b + c).sum()),
                  "flags": os.environ.get("XLA_FLAGS", "")}))
"""


def _fma_child(**env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PVFC_FMA")}
    out = subprocess.run([sys.executable, "-c", _FMA_CHILD], capture_output=True, text=True,
                         env={**base, **env}, timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _has_fma() -> bool:
    try:
        return " fma " in f" {Path('/proc/cpuinfo').read_text()} "
    except OSError:
        return False


@pytest.mark.skipif(not _has_fma(), reason="the CPU has no FMA instruction to switch off")
def test_fma_off_rounds_every_product_and_sum_as_numpy():
    """``PVFC_FMA=0``: XLA_FLAGS caps the instruction set at AVX and a jitted ``a·b + c``
    is NumPy's (two roundings) on all of 1000 random inputs; by default XLA contracts it
    into one FMA (one rounding) and differs from NumPy on some (246 of 1000 here)."""
    off, on = _fma_child(PVFC_FMA="0"), _fma_child()
    assert off["fma"] == "off" and f"--{config.FMA_OPTION}=AVX" in off["flags"]
    assert off["equal"] == 1000
    assert on["fma"] == "on" and config.FMA_OPTION not in on["flags"]
    assert on["equal"] < 1000


def test_fma_option_leaves_the_callers_isa_and_other_machines_alone(monkeypatch):
    monkeypatch.setattr(config, "_backends_initialized", lambda jax: False)
    mine = f"--{config.FMA_OPTION}=AVX2"
    monkeypatch.setenv("XLA_FLAGS", mine)
    assert config._fma(None, False) == "XLA_FLAGS" and os.environ["XLA_FLAGS"] == mine
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
    assert config._fma(None, True) == "on" and os.environ["XLA_FLAGS"] == "--xla_dump_to=/tmp/x"
    monkeypatch.setattr(config.platform, "machine", lambda: "aarch64")
    assert config._fma(None, False) == "unavailable"
    monkeypatch.setattr(config.platform, "machine", lambda: "x86_64")
    assert config._fma(None, False) == "off"
    assert os.environ["XLA_FLAGS"] == f"--xla_dump_to=/tmp/x --{config.FMA_OPTION}=AVX"
    monkeypatch.setattr(config, "_backends_initialized", lambda jax: True)
    monkeypatch.setenv("XLA_FLAGS", "")
    assert config._fma(None, False) == "unchanged" and os.environ["XLA_FLAGS"] == ""


_HOLDER = r"""
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o600)
fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("held", flush=True)
sys.stdin.readline()
"""


def test_each_process_claims_a_core_no_other_holds_and_a_dead_ones_is_free(tmp_path, monkeypatch):
    """pvfc.runtime.claim_core: a core another process holds is passed over; a process's
    own claim is kept; with every core held there is none; a process that ended (here
    killed) holds nothing."""
    monkeypatch.setattr(config, "core_lock_folder", lambda: tmp_path)
    monkeypatch.setattr(config, "_HELD", {})
    other = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path / "core0.lock")],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert other.stdout.readline().strip() == "held"
        assert config.claim_core({0, 1}, first=0) == 1  # core 0 is the other's
        assert config.claim_core({0, 1}, first=0) == 1  # this process's own claim
        assert config.claim_core({0}, first=0) is None  # every core held
        other.kill()
        other.wait(timeout=30)
        assert config.claim_core({0}, first=0) == 0  # the killed process let it go
        assert sorted(config._HELD) == [0, 1]
    finally:
        if other.poll() is None:
            other.kill()
        for fd in config._HELD.values():
            os.close(fd)


def test_two_processes_configured_at_once_get_two_cores(tmp_path):
    if not hasattr(os, "sched_getaffinity") or (os.cpu_count() or 1) < 2:
        pytest.skip("needs two cores")
    # the children inherit this thread's affinity, which an in-process `pvfc run` of an
    # earlier test pinned to one core (the command pins its own thread: pvfc.cli)
    was = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, set(range(os.cpu_count())))
    except OSError:
        pytest.skip("this process may not use two cores")
    code = ("import sys, pvfc; print(pvfc.configure(cache=False)['threads'], flush=True); "
            "sys.stdin.readline()")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("PVFC_CPU", "PVFC_XLA_THREADS")}
    env["TMPDIR"] = str(tmp_path)  # the lock folder of these two alone
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
             for _ in range(2)]  # fmt: skip
    try:
        got = [p.stdout.readline().strip() for p in procs]
    finally:
        for p in procs:
            p.communicate("\n", timeout=60)
        os.sched_setaffinity(0, was)
    assert all(g.startswith("core ") for g in got) and got[0] != got[1], got


def test_on_xla_core_pins_the_thread_for_the_block_and_restores_it(monkeypatch):
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("Linux only")
    was = os.sched_getaffinity(0)
    core = max(was)
    monkeypatch.setitem(config._STATE, "threads", f"core {core}")
    with config.on_xla_core():
        assert os.sched_getaffinity(0) == {core}
    assert os.sched_getaffinity(0) == was
    monkeypatch.setitem(config._STATE, "threads", "default")
    with config.on_xla_core():  # threads not placed: nothing changes
        assert os.sched_getaffinity(0) == was


def test_a_cache_keeps_its_limit_dropping_the_oldest_or_the_least_recently_used():
    fifo, lru, dropped = Cache(3), Cache(3, lru=True), []
    for c in (fifo, lru):
        for k in "abc":
            c[k] = k.upper()
        assert c["a"] == "A"  # a read: the most recently used in ``lru`` alone
        c["d"] = "D"
        assert len(c) == c.limit == 3
    assert list(fifo) == ["b", "c", "d"] and list(lru) == ["c", "a", "d"]
    fifo["b"] = "B2"  # storing a key again makes it the newest
    fifo.put("e", "E")
    assert list(fifo) == ["d", "b", "e"] and fifo.put("f", 1) == 1
    closing = Cache(2, on_evict=lambda k, v: dropped.append(k))
    for k in range(5):
        closing[k] = k
    del closing[3]
    closing[4] = 40  # the value it replaces leaves the cache
    closing.clear()
    assert dropped == [0, 1, 2, 3, 4, 4] and len(closing) == 0
    with pytest.raises(ValueError, match="at least one"):
        Cache(0)


#: methods that change a container in place
_MUTATORS = {"append", "add", "update", "pop", "popitem", "clear", "setdefault", "extend",
             "insert", "remove", "discard", "__setitem__", "__delitem__"}  # fmt: skip
_CONTAINERS = {"dict", "list", "set", "bytearray", "OrderedDict", "defaultdict", "deque",
               "Counter", "WeakSet", "WeakValueDictionary", "WeakKeyDictionary"}  # fmt: skip


def _called(node) -> str | None:
    f = node.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None


def module_caches(path: Path) -> tuple[dict, list]:
    """A module's state, read from its source: ``({name: is a Cache}, offenders)``.

    A name bound at module level is state when a function of the module changes it (a
    subscript stored or deleted, a mutating method called, a ``global``) or when it is
    bound to an empty container (which only a function can fill, e.g. through an
    argument). Each must be bound to ``Cache(...)``. Constant tables (a non-empty
    literal nothing changes) are not state. A function cached by ``functools.cache`` or
    an unbounded ``lru_cache`` must take no argument (one entry)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    bound = {}
    for node in tree.body:
        if isinstance(node, ast.Assign):
            bound.update({t.id: node.value for t in node.targets if isinstance(t, ast.Name)})
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value:
            bound[node.target.id] = node.value
    changed, offenders = set(), []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, ast.Global):
                changed.update(node.names)
            elif isinstance(node, ast.Subscript) and isinstance(node.ctx, (ast.Store, ast.Del)):
                if isinstance(node.value, ast.Name):
                    changed.add(node.value.id)
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr in _MUTATORS
                and isinstance(node.func.value, ast.Name)
            ):
                changed.add(node.func.value.id)
        for dec in getattr(fn, "decorator_list", []):
            plain = getattr(dec, "attr", None) or getattr(dec, "id", None)
            name = _called(dec) if isinstance(dec, ast.Call) else plain
            unbounded = name == "cache" or (
                name == "lru_cache" and isinstance(dec, ast.Call)
                and any(k.arg == "maxsize" and getattr(k.value, "value", 0) is None for k in dec.keywords)
            )  # fmt: skip
            if unbounded and (fn.args.args or fn.args.posonlyargs or fn.args.kwonlyargs
                              or fn.args.vararg or fn.args.kwarg):  # fmt: skip
                offenders.append(f"{fn.name} (an unbounded functools cache with arguments)")
    state = {}
    for name, value in bound.items():
        is_call = isinstance(value, ast.Call)
        empty = (
            (isinstance(value, ast.Dict) and not value.keys)
            or (isinstance(value, (ast.List, ast.Set)) and not value.elts)
            or (is_call and _called(value) in _CONTAINERS and not value.args and not value.keywords)
        )
        if name in changed or empty or (is_call and _called(value) == "Cache"):
            state[name] = is_call and _called(value) == "Cache"
            if not state[name]:
                offenders.append(name)
    return state, offenders


_SRC = Path(__file__).resolve().parents[1] / "src" / "pvfc"


def test_every_module_level_cache_of_the_package_is_a_bounded_cache(tmp_path):
    """The scan over every module of src/pvfc finds no state but :class:`Cache`; and it
    does find what it must: the caches issue 27 names, and (in a module written here) a
    dict filled through an argument, a set a function adds to, a ``global``."""
    found, bad = {}, {}
    for path in sorted(_SRC.rglob("*.py")):
        state, offenders = module_caches(path)
        mod = ".".join(path.relative_to(_SRC.parent).with_suffix("").parts)
        found.update({f"{mod}.{k}": v for k, v in state.items()})
        if offenders:
            bad[mod] = offenders
    assert not bad, bad
    named = {"pvfc.sim.compiled._SHARED", "pvfc.scenarios.batch._COMPILED",
             "pvfc.analysis.analyze._MAPS", "pvfc.scenarios.load._PARSED",
             "pvfc.scenarios.checks._FIELD_SPEED", "pvfc.sim.aot._ENV", "pvfc.runtime._STATE",
             "pvfc.runtime._HELD", "pvfc.plants.native._STATE", "pvfc.sim.driver._FALLBACK_SAID"}  # fmt: skip
    assert named <= set(found), named - set(found)
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import functools\n_A = {}\n_B: set = set()\n_C = None\nTABLE = {'x': 1}\n"
        "_D = Cache(4)\n\ndef f(k):\n    remember(_A, k)\n    _B.add(k)\n    global _C\n"
        "    _C = k\n    _D[k] = TABLE['x']\n\n@functools.cache\ndef g(x):\n    return x\n"
    )
    state, offenders = module_caches(probe)
    assert state == {"_A": False, "_B": False, "_C": False, "_D": True}
    assert offenders == ["g (an unbounded functools cache with arguments)", "_A", "_B", "_C"]


#: the modules that hold caches, imported so that clear_caches finds them
_CACHED = ("pvfc.runtime", "pvfc.sim.compiled", "pvfc.sim.aot", "pvfc.sim.driver",
           "pvfc.scenarios.batch", "pvfc.scenarios.load", "pvfc.scenarios.checks",
           "pvfc.analysis.analyze", "pvfc.plants.native")  # fmt: skip


def test_clear_caches_empties_every_cache_and_releases_the_core_locks(monkeypatch, tmp_path):
    """Each cache replaced here by one with an entry (the process's own stay as they
    are): clear_caches() empties every one, and a core lock's file is closed."""
    fd = os.open(tmp_path / "core0.lock", os.O_RDWR | os.O_CREAT, 0o600)
    n = 0
    for name in _CACHED:
        module = importlib.import_module(name)
        for attr, value in list(vars(module).items()):
            if isinstance(value, Cache):
                fresh = Cache(value.limit, on_evict=value._on_evict)
                fresh[0] = fd if (name, attr) == ("pvfc.runtime", "_HELD") else "entry"
                monkeypatch.setattr(module, attr, fresh)
                n += 1
    assert n >= 10
    assert config.clear_caches() >= n
    for name in _CACHED:
        module = sys.modules[name]
        assert all(len(v) == 0 for v in vars(module).values() if isinstance(v, Cache))
    with pytest.raises(OSError):
        os.fstat(fd)  # closed: the lock is released


def test_sigterm_in_the_block_is_system_exit_and_the_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as e, config.terminate_cleanly():
        os.kill(os.getpid(), signal.SIGTERM)
    assert e.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before


def test_each_distinct_warning_once_with_its_count():
    with config.recorded_warnings() as caught:
        for _ in range(3):
            warnings.warn(
                "Error writing persistent compilation cache entry: disk full", stacklevel=1
            )
        warnings.warn("other", stacklevel=1)
        warnings.warn("other", stacklevel=1)
        warnings.warn("once", stacklevel=1)
    assert config.distinct_warnings(caught) == [
        "the compilation cache cannot be used: disk full (×3)",
        "other (×2)",
        "once",
    ]


@pytest.mark.parametrize("body, code, stderr", [
    ("pass", 0, ""), ("raise SystemExit(3)", 3, ""), ("sys.exit('bad input')", 1, "bad input"),
])  # fmt: skip
def test_a_script_ends_promptly_with_its_commands_exit_code(body, code, stderr):
    """run_script: the command's exit status, its atexit handlers run and its output
    flushed (the os._exit ending), full collections made rare while it ran."""
    src = (
        "import atexit, gc, sys\nfrom pvfc.runtime import GC_FULL_EVERY, run_script\n"
        "atexit.register(lambda: print('atexit ran'))\n"
        "def command():\n    print('gc', gc.get_threshold()[2] == GC_FULL_EVERY, end=' ')\n"
        f"    {body}\n"
        "run_script(command)\nprint('not reached')\n"
    )
    out = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, timeout=120)
    assert out.returncode == code, out.stderr
    assert out.stdout.split() == ["gc", "True", "atexit", "ran"]
    assert out.stderr.strip() == stderr


_BLOCKS = """
import ctypes, resource, sys
from pvfc.runtime import keep_freed_memory
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
if sys.argv[1] == "keep":
    assert keep_freed_memory()
faults = []
for _ in range(4):  # a 64 MB block, written, freed: as a chunk's rows are
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    p = libc.malloc(64 << 20)
    ctypes.memset(p, 1, 64 << 20)
    libc.free(p)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
print(faults)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_memory_serves_the_next_large_block_without_faulting_its_pages_again():
    """A 64 MB block allocated, written and freed four times: by default each is a new
    mapping whose 16384 pages all fault in (the kernel zeroes each); after
    :func:`pvfc.runtime.keep_freed_memory` the first block's pages serve the next three."""
    got = {}
    for mode in ("default", "keep"):
        out = subprocess.run([sys.executable, "-c", _BLOCKS, mode], capture_output=True,
                             text=True, check=True).stdout  # fmt: skip
        got[mode] = json.loads(out)
    pages = (64 << 20) // os.sysconf("SC_PAGE_SIZE")
    assert all(f >= pages for f in got["default"]), got
    assert got["keep"][0] > 0.99 * pages and max(got["keep"][1:]) < 0.01 * pages, got
