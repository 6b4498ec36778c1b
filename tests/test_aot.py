"""Compiled loop chunks on disk (pvfc.sim.aot): a stored program computes the bits of
one compiled in the process, a new loop of the same program finds it after lowering, and
a damaged file is compiled again, never trusted."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from pvfc.scenarios.build import build
from pvfc.sim import aot, compiled


def _chunk_args(built):
    loop = built.loop
    per = compiled.CHUNK  # the program pvfc.simulate compiles: build_counted's
    p = loop.params()
    c = loop.initial_carry(p, loop.initial)
    return loop, per, (p, c, jnp.asarray(0), jnp.asarray(loop.n_logs))


def _get(loop, per, args):
    return aot.compiled_chunk(
        loop.structure, per, args, lambda: jax.jit(loop.build_counted(per)).lower(*args)
    )


def _bits(out):
    return [np.asarray(x).tobytes() for x in jax.tree.leaves(out)]


@pytest.fixture
def store(tmp_path, monkeypatch):
    d = tmp_path / "aot"
    monkeypatch.setattr(aot, "folder", lambda: d)
    return d


def test_a_stored_chunk_computes_the_bits_of_one_compiled_here(store):
    built = build(pvfc.load_scenario("paper", duration=0.4))
    loop, per, args = _chunk_args(built)
    here = jax.jit(loop.build_counted(per)).lower(*args).compile()  # the process's own
    first = _get(loop, per, args)  # compiled (JAX's cache off) and stored
    bins, refs = sorted(store.glob("*.bin")), sorted(store.glob("*.ref"))
    assert len(bins) == 1 and len(refs) == 1
    assert refs[0].read_text() == bins[0].stem
    loaded = _get(loop, per, args)  # from the file: no tracing
    assert loaded is not first
    want = _bits(here(*args))
    assert _bits(first(*args)) == want
    assert _bits(loaded(*args)) == want


def test_a_new_loop_of_the_same_program_finds_it_and_a_damaged_file_is_compiled_again(store):
    a = build(pvfc.load_scenario("paper", duration=0.4))
    loop_a, per, args_a = _chunk_args(a)
    _get(loop_a, per, args_a)
    (program,) = store.glob("*.bin")
    # another metrics window: another structure (a new .ref), the same program (the
    # metrics are computed after the run; a gain is a parameter of the same structure)
    b = build(pvfc.load_scenario("paper", "metrics.last=0.2", duration=0.4))
    assert b.loop.structure != a.loop.structure
    loop_b, per_b, args_b = _chunk_args(b)
    got = _get(loop_b, per_b, args_b)
    assert sorted(store.glob("*.bin")) == [program]
    assert len(list(store.glob("*.ref"))) == 2
    want = _bits(jax.jit(loop_b.build_counted(per_b)).lower(*args_b).compile()(*args_b))
    assert _bits(got(*args_b)) == want
    # a truncated program is dropped and compiled again, with the same bits
    program.write_bytes(program.read_bytes()[:1000])
    again = _get(loop_b, per_b, args_b)
    assert _bits(again(*args_b)) == want
    assert program.stat().st_size > 1000


def test_loops_of_one_program_text_but_other_trees_keep_programs_of_their_own(store):
    """An empty leaf changes the arguments' tree, not the program: the two loops must
    not share a file (the stored tree rebuilds the arguments; another layout's crashed
    the process, SIGSEGV, in CI at 28ee3a4)."""

    def f(x, extra):
        return x * 2.0 + 1.0

    x = jnp.arange(3.0)
    a_args, b_args = (x, None), (x, (None, None))
    lower_a = lambda: jax.jit(f).lower(*a_args)  # noqa: E731
    lower_b = lambda: jax.jit(f).lower(*b_args)  # noqa: E731
    assert lower_a().as_text() == lower_b().as_text()  # one program text
    aot.compiled_chunk("a", 1, a_args, lower_a)
    aot.compiled_chunk("b", 1, b_args, lower_b)
    assert len(list(store.glob("*.bin"))) == 2
    for structure, args, lower in (("a", a_args, lower_a), ("b", b_args, lower_b)):
        loaded = aot.compiled_chunk(structure, 1, args, lower)  # from its file
        assert np.asarray(loaded(*args)).tobytes() == np.asarray(x * 2.0 + 1.0).tobytes()


def test_a_program_with_a_custom_call_is_not_stored(store):
    """The continuous loop solves with LAPACK (a custom call): its ``.ref`` says so, and
    each process compiles it (a loaded copy would crash in a new process, below)."""
    s = pvfc.load_scenario(
        "paper", "timing.mode=continuous", "sensors.observer.type=exact",
        "sensors.force.filter=ideal", "sensors.dead_reckoning=false", duration=0.4,
    )  # fmt: skip
    loop, per, args = _chunk_args(build(s))
    first = _get(loop, per, args)
    assert not list(store.glob("*.bin"))
    (ref,) = store.glob("*.ref")
    assert ref.read_text() == aot.UNSTORABLE
    assert _bits(_get(loop, per, args)(*args)) == _bits(first(*args))


def test_the_key_names_what_the_program_depends_on(store):
    built = build(pvfc.load_scenario("paper", duration=0.4))
    loop, per, args = _chunk_args(built)
    k = aot.key(loop.structure, per, args)
    assert k == aot.key(loop.structure, per, args)
    assert k != aot.key(loop.structure, per + 1, args)
    assert k != aot.key(loop.structure + " ", per, args)
    p, c, _, n = args
    assert k != aot.key(loop.structure, per, (p, c, jnp.asarray(0, dtype=jnp.int32), n))
    with jax.log_compiles(True):  # any JAX setting enters the key
        assert aot.key(loop.structure, per, args) != k


def test_no_folder_without_pvfc_s_compilation_cache(monkeypatch):
    monkeypatch.setenv("PVFC_NO_CACHE", "1")
    assert aot.folder() is None


_CHILD = """
import sys, numpy as np, jax, jax.numpy as jnp
import pvfc
pvfc.configure()
from pvfc.scenarios.build import build
from pvfc.sim import aot
loop = build(pvfc.load_scenario("paper", *sys.argv[2:], duration=0.4)).loop
from pvfc.sim.compiled import CHUNK as per
p = loop.params(); c = loop.initial_carry(p, loop.initial)
args = (p, c, jnp.asarray(0), jnp.asarray(loop.n_logs))
lowered = []
def lower():
    lowered.append(1)
    return jax.jit(loop.build_counted(per)).lower(*args)
out = aot.compiled_chunk(loop.structure, per, args, lower)(*args)
np.savez(sys.argv[1], lowered=len(lowered), *[np.asarray(x) for x in jax.tree.leaves(out)])
"""


@pytest.mark.parametrize("sets", [[], ["timing.mode=continuous", "sensors.observer.type=exact",
                                       "sensors.force.filter=ideal",
                                       "sensors.dead_reckoning=false"]])  # fmt: skip
def test_a_new_process_runs_the_stored_program_with_the_bits_of_this_one(tmp_path, sets):
    """Across processes, in pvfc's own folder: the discrete loop's chunk is loaded without
    lowering; the continuous loop's (LAPACK's solve: a custom call) is never stored, as
    a process that has not lowered it lacks its registration and would crash in it."""
    import subprocess
    import sys

    if aot.folder() is None:
        pytest.skip("pvfc's compilation cache is off in this process")
    loop, per, args = _chunk_args(build(pvfc.load_scenario("paper", *sets, duration=0.4)))
    _get(loop, per, args)  # stored here when it was not yet (and may be stored)
    want = _bits(jax.jit(loop.build_counted(per)).lower(*args).compile()(*args))
    out = tmp_path / "child.npz"
    subprocess.run([sys.executable, "-c", _CHILD, str(out), *sets], check=True, timeout=300)
    got = np.load(out)
    assert int(got["lowered"]) == (1 if sets else 0)
    assert [got[f"arr_{i}"].tobytes() for i in range(len(want))] == want
