"""pvfc.lanes.vmap_last: ``jax.vmap`` computed with the lanes as the trailing axis.

Each check compares against :func:`jax.vmap`, an independent batching of the same
function. The two are different XLA programs (the lanes on another axis, jnp's own
``jit`` wrappers inlined here), which XLA may simplify differently (a division by a
broadcast scalar, a contraction into FMA): they agree to a few ulp, not bit for bit
(measured: at most 1 ulp on the period below).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pvfc
from conftest import walk_eqns
from pvfc.lanes import vmap_last

pvfc.configure()


def _period(p, x, k):
    """A small period with the loop's kinds of operation: rotations of 2-vectors,
    2 × 2 products as broadcast products and sums (as :mod:`pvfc.linalg`), slices,
    stacks, a reduction, a select, an integer power, a shared constant array and the
    shared index ``k``."""
    c, s = jnp.cos(x[..., 2]), jnp.sin(x[..., 2])
    R = jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
    v = jnp.sum(R * x[None, :2], axis=1) + p["gain"] * jnp.array([1.0, -0.5])
    M = jnp.outer(v, x[:2]) + p["M"].T
    w = jnp.sum(M * M, axis=0) ** 2 / (1.0 + jnp.sum(v**2))
    phi = jnp.where(w[0] > w[1], jnp.arctan2(v[1], v[0]), -x[2])
    return jnp.concatenate([w[:1] - v[1:], jnp.sum(M * v, axis=1)[1:], phi[None] + 0.001 * k])


_VMAP = jax.jit(jax.vmap(_period, in_axes=(0, 0, None)))
_LAST = jax.jit(vmap_last(_period, in_axes=(0, 0, None)))


def _lanes(B, seed):
    rng = np.random.default_rng(seed)
    p = {"gain": rng.normal(size=B), "M": rng.normal(size=(B, 2, 2))}
    x = rng.normal(size=(B, 3))
    return p, x


@settings(max_examples=25, deadline=None)
@given(B=st.sampled_from([1, 3, 8]), seed=st.integers(0, 2**31 - 1), k=st.integers(0, 50))
def test_a_period_equals_vmaps_to_rounding(B, seed, k):
    """The lanes-last period is ``jax.vmap``'s to 1e-15 relative (≈ 4 ulp), over random
    lane counts, states and parameters."""
    p, x = _lanes(B, seed)
    # compiled, as the batch runs it (one program a lane count, not one an operation)
    want = _VMAP(p, x, k)
    got = _LAST(p, x, k)
    assert got.shape == want.shape == (B, 3)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-15, atol=1e-15)


def _loop(p, x0, rows):
    """A scan over periods: the state a carry, the counter an unbatched carry that
    indexes the log (a scatter at the counter) and a shared table (a dynamic slice)."""
    table = jnp.linspace(0.0, 1.0, 40)

    def body(c, _):
        x, k, log = c
        x = x + 0.1 * jnp.concatenate([jnp.tanh(_period(p, x, k)[:2]), jnp.zeros(1)])
        x = x.at[2].add(0.01 * jax.lax.dynamic_slice(table, (k,), (1,))[0])
        log = log.at[k].set(x)
        return (x, k + 1, log), jnp.sum(x)

    (x, k, log), ys = jax.lax.scan(body, (x0, jnp.asarray(0), rows), None, length=30)
    return x, log, ys, k


def test_a_scan_agrees_with_vmap_and_keeps_the_lanes_last_and_the_counter_shared():
    """Compiled, the lanes-last loop agrees with ``jax.vmap``'s to rounding, the
    counter stays unbatched (so its scatter and slice need no per-lane index: no
    gather), and no transpose in the body moves the lanes (they stay last)."""
    B = 8
    p, x = _lanes(B, 3)
    rows = np.zeros((B, 40, 3))
    want = jax.jit(jax.vmap(_loop, in_axes=(0, 0, 0)))(p, x, rows)
    f = vmap_last(_loop, in_axes=(0, 0, 0))
    got = jax.jit(f)(p, x, rows)
    for a, b in zip(got[:3], want[:3], strict=True):
        assert np.all(np.isfinite(np.asarray(b)))
        # 30 steps of rounding (measured: equal bit for bit on this machine)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=1e-14)
    assert np.all(np.asarray(got[3]) == 30)
    closed = jax.make_jaxpr(f)(p, x, rows)
    (scan,) = [e for e in closed.jaxpr.eqns if e.primitive.name == "scan"]
    body = {e.primitive.name for e in walk_eqns(scan.params["jaxpr"].jaxpr)}
    # the only transposes in the body are the period's own (``p["M"].T``), over the
    # per-lane axes: none moves the lane axis
    for e in scan.params["jaxpr"].jaxpr.eqns:
        if e.primitive.name == "transpose":
            assert e.params["permutation"][-1] == len(e.params["permutation"]) - 1
    assert "gather" not in body
    (k_in,) = [v for v in scan.params["jaxpr"].jaxpr.invars if v.aval.shape == ()]
    assert k_in.aval.dtype == jnp.int64 or k_in.aval.dtype == jnp.int32


def test_lanes_last_inputs_and_outputs():
    """``in_axes = -1`` and ``out_axes = -1``: the same values with the lanes stored last."""
    B = 5
    p, x = _lanes(B, 11)
    want = np.asarray(jax.vmap(_period, in_axes=(0, 0, None))(p, x, 3))
    pl = jax.tree.map(lambda a: np.moveaxis(a, 0, -1), p)
    got = vmap_last(_period, in_axes=(-1, -1, None), out_axes=-1)(pl, x.T, 3)
    assert np.asarray(got).shape == (3, B)
    assert np.moveaxis(np.asarray(got), -1, 0).tobytes() == want.tobytes()


def test_dot_general_with_batch_dimensions_and_one_side_shared():
    """``dot_general`` with per-lane batch dimensions, both sides batched or one shared:
    the values of ``jax.vmap``'s, and the lanes last."""
    rng = np.random.default_rng(0)
    B = 7
    a, b = rng.normal(size=(B, 3, 2, 4)), rng.normal(size=(B, 3, 4, 5))
    sb, sa = rng.normal(size=(3, 4, 5)), rng.normal(size=(3, 2, 4))
    f = lambda a, b: jnp.einsum("kij,kjl->kil", a, b)  # noqa: E731
    g = lambda a: jnp.einsum("kij,kjl->kli", a, sb)  # noqa: E731
    h = lambda b: jnp.einsum("kij,kjl->kil", sa, b)  # noqa: E731
    for fn, args, axes in ((f, (a, b), (0, 0)), (g, (a,), (0,)), (h, (b,), (0,))):
        want = np.asarray(jax.vmap(fn, in_axes=axes)(*args))
        got = np.asarray(vmap_last(fn, in_axes=axes)(*args))
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=4 * 2.0**-52 * np.max(np.abs(want)))
        f_last = vmap_last(fn, axes, out_axes=-1)
        assert np.moveaxis(np.asarray(f_last(*args)), -1, 0).tobytes() == got.tobytes()


def test_primitives_without_a_rule_go_through_vmap():
    """Batched keys (``random_*``), a ``cond`` and a gather at a per-lane index have no
    lanes-last rule: they are computed by ``jax.vmap`` of that equation, bit for bit."""

    def f(key, x, i):
        k1, k2 = jax.random.split(key)
        n = jax.random.normal(k1, (3,)) + jax.random.uniform(k2, ())
        y = jax.lax.cond(x[0] > 0, lambda v: v * 2.0, lambda v: -v, x)
        return n + y + x[i]

    keys = jax.random.split(jax.random.key(0), 6)
    x = np.random.default_rng(1).normal(size=(6, 3))
    i = np.array([0, 1, 2, 2, 1, 0])
    want = np.asarray(jax.vmap(f)(keys, x, i))
    got = np.asarray(vmap_last(f, in_axes=(0, 0, 0))(keys, x, i))
    assert got.tobytes() == want.tobytes()


def test_an_output_that_depends_on_no_lane_is_broadcast_and_bad_axes_are_refused():
    out = vmap_last(lambda x, c: (x + c, c * 2.0), in_axes=(0, None))(np.ones((3, 2)), 1.5)
    assert np.asarray(out[1]).tolist() == [3.0, 3.0, 3.0]
    with pytest.raises(ValueError, match="in_axes: each entry must be 0, -1 or None, got"):
        vmap_last(lambda x: x, in_axes=(1,))
    with pytest.raises(ValueError, match="out_axes must be 0 or -1, got 2"):
        vmap_last(lambda x: x, in_axes=(0,), out_axes=2)
    with pytest.raises(ValueError, match="one lane count, got \\[2, 3\\]"):
        vmap_last(lambda x, y: x + y[0], in_axes=(0, 0))(np.ones((2, 1)), np.ones((3, 1)))


def test_gradients_through_the_lanes_last_loop_are_vmaps():
    """``jax.grad`` of a loss over every lane, through the lanes-last scan and its
    scatter at the shared counter, equals the gradient through ``jax.vmap``'s to
    rounding; so does ``jax.vmap`` of the lanes-last function (lanes of lanes)."""
    B = 4
    p, x = _lanes(B, 5)
    rows = np.zeros((B, 40, 3))

    def loss(T, p):
        x_end, log, ys, _ = T(_loop, in_axes=(0, 0, 0))(p, x, rows)
        return jnp.sum(x_end**2) + jnp.sum(jnp.sin(log)) + jnp.sum(ys)

    want = jax.jit(jax.grad(lambda p: loss(jax.vmap, p)))(p)
    got = jax.jit(jax.grad(lambda p: loss(vmap_last, p)))(p)
    for k in p:
        scale = np.max(np.abs(np.asarray(want[k])))
        np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want[k]), rtol=0,
                                   atol=1e-14 * scale)  # fmt: skip (measured ≤ 1e-15)
    outer = jax.vmap(vmap_last(_period, in_axes=(0, 0, None)), in_axes=(0, 0, None))
    pp = jax.tree.map(lambda a: np.stack([a, a[::-1]]), p)
    xx = np.stack([x, x[::-1]])
    want2 = jax.vmap(jax.vmap(_period, in_axes=(0, 0, None)), in_axes=(0, 0, None))(pp, xx, 2)
    np.testing.assert_allclose(np.asarray(outer(pp, xx, 2)), np.asarray(want2), rtol=1e-15,
                               atol=1e-15)  # fmt: skip
