"""The batch program (issue 35): its vectorised sines and cosines, and what keeps it
portable to another JAX backend (no host callbacks, no CPU-only custom calls)."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from conftest import walk_eqns
from pvfc.scenarios import batch as bt
from pvfc.scenarios.build import build

pvfc.configure()


def _ulps(a, b) -> float:
    """Largest |a − b| in units of the last place of ``b`` (0 where both are equal)."""
    a, b = np.asarray(a), np.asarray(b)
    d = np.abs(a - b)
    return float(np.max(np.where(d == 0, 0.0, d / np.spacing(np.abs(b)))))


@pytest.mark.parametrize("hi", [np.pi / 4, 10.0, 1e3, bt.VECTOR_TRIG_RANGE])
def test_vector_sin_cos_within_one_ulp_of_libm(hi):
    """musl's reduction and kernels as array arithmetic: within 1 ulp of glibc's sin and
    cos over [−hi, hi] (2·10⁵ samples), and sin² + cos² = 1 to 2 ulp."""
    x = np.random.default_rng(35).uniform(-hi, hi, 200_000)
    s = np.asarray(jax.jit(bt.vector_sin)(x))
    c = np.asarray(jax.jit(bt.vector_cos)(x))
    assert _ulps(s, np.sin(x)) <= 1.0
    assert _ulps(c, np.cos(x)) <= 1.0
    assert np.max(np.abs(s * s + c * c - 1.0)) <= 4.5e-16


def test_vector_sin_cos_special_values():
    """Quadrant edges exactly, NaN for ±inf and NaN (as libm), sin 0 = 0, cos 0 = 1."""
    k = np.arange(-8, 9)
    x = k * (np.pi / 2)
    assert _ulps(jax.jit(bt.vector_sin)(x), np.sin(x)) <= 1.0
    assert _ulps(jax.jit(bt.vector_cos)(x), np.cos(x)) <= 1.0
    bad = np.array([np.inf, -np.inf, np.nan])
    assert np.all(np.isnan(jax.jit(bt.vector_sin)(bad)))
    assert np.all(np.isnan(jax.jit(bt.vector_cos)(bad)))
    assert float(jax.jit(bt.vector_sin)(0.0)) == 0.0
    assert float(jax.jit(bt.vector_cos)(0.0)) == 1.0


def test_the_batch_lowering_replaces_libm_only_inside_it():
    """Under the batch's lowering a float64 sine is arithmetic (no ``sine`` op left, so
    no libm call); after it, the table is restored: a plain jit lowers XLA's sine, and a
    float32 sine keeps XLA's own inside it too. Its gradient (``cos``) is vectorised as
    well and within 1 ulp of libm's cosine."""
    x = jnp.linspace(-7.0, 7.0, 101)
    f = jax.jit(lambda a: jnp.sin(a) + jnp.cos(a))
    inside = bt._lower_batch(f, (x,)).as_text()
    assert "stablehlo.sine" not in inside and "stablehlo.cosine" not in inside
    assert "round_nearest_even" in inside
    outside = jax.jit(lambda a: jnp.sin(a) + jnp.cos(a) + 0.0).lower(x).as_text()
    assert "stablehlo.sine" in outside and "stablehlo.cosine" in outside
    f32 = bt._lower_batch(jax.jit(jnp.sin), (x.astype(jnp.float32),)).as_text()
    assert "stablehlo.sine" in f32
    g = jax.jit(jax.grad(lambda a: jnp.sum(jnp.sin(a))))
    compiled = bt._lower_batch(g, (x,)).compile()
    assert _ulps(compiled(x), np.cos(np.asarray(x))) <= 1.0


@pytest.mark.parametrize("preset", ["paper", "experiment"])
def test_the_batch_path_has_no_cpu_only_call(preset):
    """What would keep the batch off a GPU backend (issue 35, item 4): a host callback
    (``pure_callback``, ``io_callback``, ``debug_callback``) in the traced vmapped chunk,
    or a custom call (a LAPACK solver, a registered host function) in its lowering. The
    paper and the experiment (noise, quantised encoders) have neither."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        builts = [build(pvfc.load_scenario(preset, f"seed={i}", duration=0.02)) for i in (0, 1)]
    plan = bt._Plan(builts, 0, 2)
    params, c = plan.lanes([b.loop for b in builts])
    P = jax.tree.unflatten(plan.trees[0], [jnp.asarray(x) for x in params])
    C = jax.tree.unflatten(plan.trees[1], [jnp.asarray(x) for x in c])
    fn = bt.batch_program(plan.e0, plan.key[2])
    closed = jax.make_jaxpr(fn)(P, C, jnp.asarray(0))
    names = {e.primitive.name for e in walk_eqns(closed.jaxpr)}
    assert "scan" in names  # the walk reaches the loop's body
    assert not {n for n in names if "callback" in n}, names
    text = bt._lower_batch(jax.jit(fn), (P, C, jnp.asarray(0))).as_text()
    assert "custom_call" not in text


@pytest.mark.slow  # two vmapped programs compiled: 2-6 min on the loaded 2-core machine
def test_the_batch_is_bit_identical_across_chunk_sizes():
    """A variant computes the same bits in a chunk of 8 lanes and of 16, in its lane of
    either; and it stays within 1e-10 of its single run (the vectorised sines round
    within 1 ulp of libm's). Fewer lanes than two vectors differ: 4 lanes against 8 give
    other φ bits, with XLA's sines as with the vector ones (measured, session 10)."""
    s = pvfc.load_scenario("paper", duration=0.2)
    over = {"controller.mu": [1.0 + 0.01 * i for i in range(16)]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sixteen = pvfc.simulate_batch(s, over, chunk_size=16, check=False)
        eight = pvfc.simulate_batch(s, over, chunk_size=8, check=False)
        single = pvfc.simulate(pvfc.load_scenario(s, "controller.mu=1.05"), check=False)
    for i in range(16):
        for k in ("object_x", "object_phi", "torque_right", "energy"):
            a, b = np.asarray(eight[i][k]), np.asarray(sixteen[i][k])
            assert a.tobytes() == b.tobytes(), (i, k)
    for k in ("object_x", "object_phi", "torque_right"):
        a, b = np.asarray(eight[5][k]), np.asarray(single[k])
        assert np.max(np.abs(a - b)) <= 1e-10 * (1 + np.max(np.abs(b))), k
