"""``vmap`` with the lane axis last: a batching transform for many small programs.

:func:`jax.vmap` puts the batch axis first (most of its batching rules move it there). A
study's lanes then run as arrays ``[B, 2]``, ``[B, 2, 2]``, … whose every slice, stack
and transpose of the two robots' 2 × 2 and 2 × 3 algebra is a strided copy, and XLA:CPU
vectorises the period four lanes at a time at best (issue 35; benchmarks/results.md,
session 10). :func:`vmap_last` computes the same function with the lanes as the
*trailing*, contiguous axis of every batched value: a per-lane ``[2, 2]`` is ``[2, 2, B]``,
each element a contiguous vector of ``B`` lanes, and every elementwise operation of the
period is one loop over contiguous lanes (what LLVM emits for it was not inspected; the
measured gain is in benchmarks/results.md, session 15).

It interprets the function's jaxpr, one equation at a time, with a rule per primitive
that keeps the lane axis last (:data:`RULES`). With the lanes last, most primitives keep
their own parameters: a reduction's axes, a slice's bounds, a broadcast's dimensions, a
transpose's permutation (extended by the lane axis), a concatenation's or a stack's axis
are the per-lane values unchanged. ``scan`` bodies, ``jit`` calls and ``custom_jvp``
functions are interpreted recursively (the latter two inlined: the forward computation
is the same; a ``custom_jvp`` rule is not kept, so differentiate the function, not its
transform, where such a rule matters). A primitive without a rule is computed by
:func:`jax.vmap` on that equation alone, its lanes moved to the front and back again:
every program is transformed, at the cost of two transposes where no rule exists.

Values that do not depend on a batched input stay unbatched (an iota, a loop counter, a
log index), so the scatter that writes a log row at the counter and the slices at it
keep unbatched indices.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from types import MappingProxyType
from typing import Any

import jax
import numpy as np
from jax import lax
from jax.extend import core as jcore

__all__ = ["ELEMENTWISE", "RULES", "vmap_last"]

#: primitives computed element by element (operands of one shape, or rank-0 beside
#: arrays): their lanes-last form is the primitive itself on lanes-last operands
ELEMENTWISE = frozenset(
    [
        "abs", "acos", "acosh", "add", "add_any", "and", "asin", "asinh", "atan", "atan2",
        "atanh", "cbrt", "ceil", "clamp", "conj", "convert_element_type", "copy", "copy_p",
        "cos", "cosh", "div", "eq", "erf", "erf_inv", "erfc", "exp", "exp2", "expm1", "floor",
        "ge", "gt", "imag", "integer_pow", "is_finite", "le", "lgamma", "log", "log1p",
        "logistic", "lt", "max", "min", "mul", "ne", "neg", "nextafter", "not", "or", "pow",
        "real", "reduce_precision", "rem", "round", "rsqrt", "select_n", "shift_left",
        "shift_right_arithmetic", "shift_right_logical", "sign", "sin", "sinh", "sqrt",
        "square", "sub", "tan", "tanh", "xor",
    ]
)  # fmt: skip


def vmap_last(fun: Callable, in_axes: Sequence[int | None], out_axes: int = 0) -> Callable:
    """``jax.vmap(fun, in_axes, out_axes)`` computed with the lane axis last inside.

    Parameters
    ----------
    fun : callable
        A function of positional pytree arguments, traceable by JAX.
    in_axes : sequence of {0, -1, None}
        Per positional argument: ``0`` if every leaf carries the lanes on its first
        axis, ``-1`` on its last, ``None`` if it is shared by all lanes. Inputs given
        lanes last enter the program as they are stored; lanes first costs a transpose
        of each leaf at the entry, and XLA may then keep the lanes major in the loop.
    out_axes : {0, -1}
        Where the lanes are in every output.

    Returns
    -------
    callable
        The batched function (an output that depends on no batched input is broadcast
        over the lanes).
    """
    in_axes = tuple(in_axes)
    if any(a not in (0, -1, None) for a in in_axes):
        raise ValueError(f"in_axes: each entry must be 0, -1 or None, got {in_axes!r}")
    if out_axes not in (0, -1):
        raise ValueError(f"out_axes must be 0 or -1, got {out_axes!r}")

    def batched(*args):
        if len(args) != len(in_axes):
            raise TypeError(f"expected {len(in_axes)} arguments, got {len(args)}")
        leaves, flags, sizes, lane = [], [], set(), []
        for a, ax in zip(args, in_axes, strict=True):
            for x in jax.tree.leaves(a):
                flags.append(ax is not None)
                if ax is None:
                    leaves.append(x)
                    continue
                sizes.add(np.shape(x)[ax])
                leaves.append(x if ax == -1 else jax.numpy.moveaxis(x, 0, -1))
            lane.append(a if ax is None else jax.tree.map(
                lambda x, ax=ax: jax.ShapeDtypeStruct(
                    np.shape(x)[1:] if ax == 0 else np.shape(x)[:-1], x.dtype), a))
        if len(sizes) != 1:
            raise ValueError(f"batched inputs must share one lane count, got {sorted(sizes)}")
        (B,) = sizes
        closed, out_shape = jax.make_jaxpr(fun, return_shape=True)(*lane)
        outs, ob = _eval(closed.jaxpr, closed.consts, leaves, flags, B)
        outs = [y if b else _lanes(y, B) for y, b in zip(outs, ob, strict=True)]
        if out_axes == 0:
            outs = [jax.numpy.moveaxis(y, -1, 0) for y in outs]
        return jax.tree.unflatten(jax.tree.structure(out_shape), outs)

    return batched


def _lanes(x, B: int):
    """``x`` (per-lane shape ``s``, shared by the lanes) as a batched ``s + (B,)``."""
    x = jax.numpy.asarray(x)
    return lax.broadcast_in_dim(x, (*x.shape, B), tuple(range(x.ndim)))


def _eval(jaxpr, consts, args, flags, B: int):
    """Evaluate ``jaxpr`` on lanes-last ``args`` (``flags``: which are batched).

    Returns
    -------
    outputs, batched : list, list of bool
    """
    env: dict[Any, tuple[Any, bool]] = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return v.val, False
        return env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = (c, False)
    for v, a, f in zip(jaxpr.invars, args, flags, strict=True):
        env[v] = (a, f)
    for eqn in jaxpr.eqns:
        vals, bs = zip(*map(read, eqn.invars), strict=True) if eqn.invars else ((), ())
        name = eqn.primitive.name
        if not any(bs):
            out = eqn.primitive.bind(*vals, **eqn.params)
            outs = out if eqn.primitive.multiple_results else [out]
            obs = [False] * len(outs)
        else:
            avals = [v.aval for v in eqn.invars]
            rule = RULES.get(name)
            if rule is None:
                rule = _elementwise if name in ELEMENTWISE else _vmapped
            outs, obs = rule(list(vals), list(bs), B, avals, eqn, **eqn.params)
        for v, o, b in zip(eqn.outvars, outs, obs, strict=True):
            env[v] = (o, b)
    res = [read(v) for v in jaxpr.outvars]
    return [r[0] for r in res], [r[1] for r in res]


def _batched_out(jaxpr, flags) -> list[bool]:
    """Which outputs of ``jaxpr`` depend on a batched input (as :func:`_eval` computes
    them, without computing)."""
    env = {v: f for v, f in zip(jaxpr.invars, flags, strict=True)}
    for v in jaxpr.constvars:
        env[v] = False
    for eqn in jaxpr.eqns:
        bs = [False if isinstance(v, jcore.Literal) else env[v] for v in eqn.invars]
        name = eqn.primitive.name
        if name == "scan" and any(bs):
            obs = _scan_flags(eqn.params, bs)[1]
        elif name in _RECURSIVE and any(bs):
            obs = _batched_out(_inner(eqn.params).jaxpr, bs)
        else:
            obs = [any(bs)] * len(eqn.outvars)
        for v, b in zip(eqn.outvars, obs, strict=True):
            env[v] = b
    return [False if isinstance(v, jcore.Literal) else env[v] for v in jaxpr.outvars]


# -- rules -------------------------------------------------------------------------------


def _elementwise(vals, bs, B, avals, eqn, **params):
    """Every operand broadcast to the output's lanes-last shape (XLA fuses the
    broadcasts): a per-lane operand may be rank 0 or have dimensions of size 1 where the
    output's are larger (lax broadcasts those)."""
    shape = eqn.outvars[0].aval.shape
    full = (*shape, B)
    args = []
    for x, b, a in zip(vals, bs, avals, strict=True):
        dims = tuple(range(len(shape))) if a.shape else ()
        if b:
            if a.shape != shape:
                x = lax.broadcast_in_dim(x, full, (*dims, len(shape)))
        else:
            x = lax.broadcast_in_dim(jax.numpy.asarray(x, a.dtype), full, dims)
        args.append(x)
    out = eqn.primitive.bind(*args, **params)
    outs = out if eqn.primitive.multiple_results else [out]
    return list(outs), [True] * len(outs)


def _all_lanes(vals, bs, B):
    return [x if b else _lanes(x, B) for x, b in zip(vals, bs, strict=True)]


def _one(out):
    return [out], [True]


def _broadcast_in_dim(vals, bs, B, avals, eqn, *, shape, broadcast_dimensions, sharding):
    x, *dyn = vals
    if any(bs[1:]):
        return _vmapped(vals, bs, B, avals, eqn)
    return _one(eqn.primitive.bind(x, *dyn, shape=(*shape, B),
                                   broadcast_dimensions=(*broadcast_dimensions, len(shape)),
                                   sharding=sharding))  # fmt: skip


def _reshape(vals, bs, B, avals, eqn, *, new_sizes, dimensions, sharding):
    if dimensions is not None or len(vals) > 1:
        return _vmapped(vals, bs, B, avals, eqn)
    return _one(eqn.primitive.bind(vals[0], new_sizes=(*new_sizes, B), dimensions=None,
                                   sharding=sharding))  # fmt: skip


def _same_params(vals, bs, B, avals, eqn, **params):
    """Primitives whose axes count from the front: the per-lane parameters serve."""
    if "axis" in params and params["axis"] < 0:
        params = {**params, "axis": params["axis"] + len(avals[0].shape)}
    out = eqn.primitive.bind(*vals, **params)
    outs = out if eqn.primitive.multiple_results else [out]
    return list(outs), [True] * len(outs)


def _joined(vals, bs, B, avals, eqn, **params):
    key = "axis" if "axis" in params else "dimension"
    axis = params[key]
    if axis < 0:
        axis += len(avals[0].shape) + (eqn.primitive.name == "stack")
    return _one(eqn.primitive.bind(*_all_lanes(vals, bs, B), **{**params, key: axis}))


def _transpose(vals, bs, B, avals, eqn, *, permutation):
    return _one(eqn.primitive.bind(vals[0], permutation=(*permutation, len(permutation))))


def _slice(vals, bs, B, avals, eqn, *, start_indices, limit_indices, strides):
    strides = None if strides is None else (*strides, 1)
    return _one(eqn.primitive.bind(vals[0], start_indices=(*start_indices, 0),
                                   limit_indices=(*limit_indices, B), strides=strides))  # fmt: skip


def _pad(vals, bs, B, avals, eqn, *, padding_config):
    if bs[1]:
        return _vmapped(vals, bs, B, avals, eqn)
    return _one(eqn.primitive.bind(vals[0], vals[1], padding_config=(*padding_config, (0, 0, 0))))


def _index_zero(idx):
    """A zero start index for the lane axis, of the other indices' type."""
    return np.zeros((), getattr(idx[0], "dtype", np.int32) if idx else np.int32)


def _dynamic_slice(vals, bs, B, avals, eqn, *, slice_sizes):
    if any(bs[1:]):
        return _vmapped(vals, bs, B, avals, eqn)
    x, *idx = vals
    z = _index_zero(idx)
    return _one(eqn.primitive.bind(x, *idx, z, slice_sizes=(*slice_sizes, B)))


def _dynamic_update_slice(vals, bs, B, avals, eqn, **params):
    if any(bs[2:]):
        return _vmapped(vals, bs, B, avals, eqn)
    x, u, *idx = _all_lanes(vals[:2], bs[:2], B) + list(vals[2:])
    z = _index_zero(idx)
    return _one(eqn.primitive.bind(x, u, *idx, z, **params))


def _scatter(vals, bs, B, avals, eqn, *, dimension_numbers, **params):
    dn = dimension_numbers
    if bs[1] or dn.operand_batching_dims:
        return _vmapped(vals, bs, B, avals, eqn)
    x, i, u = vals
    x = x if bs[0] else _lanes(x, B)
    u = u if bs[2] else _lanes(u, B)
    dn = dn._replace(update_window_dims=(*dn.update_window_dims, len(avals[2].shape)))
    return _one(eqn.primitive.bind(x, i, u, dimension_numbers=dn, **params))


def _dot_general(vals, bs, B, avals, eqn, *, dimension_numbers, **params):
    """The lanes a batch dimension of the dot (both sides batched) or a free one (one
    side), then moved last: a transpose of the dot's output. Written as a product and a
    sum over the contracted axes instead, with no transpose, the ``experiment`` preset's
    batch lane cost 1.2× as much (27 small dots a period; session 15)."""
    (lc, rc), (lb, rb) = dimension_numbers
    x, y = vals
    nx, ny = len(avals[0].shape), len(avals[1].shape)
    free_x, free_y = nx - len(lc) - len(lb), ny - len(rc) - len(rb)
    if bs[0] and bs[1]:  # the lanes the last of the batch dimensions
        out = eqn.primitive.bind(x, y, dimension_numbers=((lc, rc), ((*lb, nx), (*rb, ny))),
                                 **params)  # fmt: skip
        lane = len(lb)
    else:  # the lanes the last free dimension of the batched side
        out = eqn.primitive.bind(x, y, dimension_numbers=dimension_numbers, **params)
        lane = len(lb) + free_x if bs[0] else len(lb) + free_x + free_y
    perm = [d for d in range(out.ndim) if d != lane] + [lane]
    return _one(lax.transpose(out, perm) if perm != list(range(out.ndim)) else out)


_RECURSIVE = frozenset({"jit", "pjit", "custom_jvp_call", "custom_vjp_call"})


def _inner(params):
    for k in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        if k in params:
            return params[k]
    raise KeyError(f"no inner jaxpr among {sorted(params)}")


def _inline(vals, bs, B, avals, eqn, **params):
    """A call (``jit``, ``custom_jvp_call``, ``custom_vjp_call``) evaluated in place."""
    closed = _inner(params)
    return _eval(closed.jaxpr, closed.consts, vals, bs, B)


def _scan_flags(params, bs) -> tuple[list[bool], list[bool]]:
    """``(input flags, output flags)`` of a scan: the carries batched where an input or
    the body makes them so (a fixed point)."""
    nc, nk = params["num_consts"], params["num_carry"]
    body = params["jaxpr"].jaxpr
    carry = list(bs[nc : nc + nk])
    while True:
        out = _batched_out(body, [*bs[:nc], *carry, *bs[nc + nk :]])
        new = [a or b for a, b in zip(carry, out[:nk], strict=True)]
        if new == carry:
            return [*bs[:nc], *carry, *bs[nc + nk :]], [*carry, *out[nk:]]
        carry = new


def _scan(vals, bs, B, avals, eqn, **params):
    nc, nk = params["num_consts"], params["num_carry"]
    flags, out_flags = _scan_flags(params, bs)
    vals = [x if (b or not f) else _lanes(x, B) for x, b, f in zip(vals, bs, flags, strict=True)]
    closed = params["jaxpr"]
    consts, init, xs = vals[:nc], vals[nc : nc + nk], vals[nc + nk :]
    carry_flags = flags[nc : nc + nk]

    def body(c, x):
        outs, ob = _eval(closed.jaxpr, closed.consts, [*consts, *c, *x], flags, B)
        c_out = [o if b or not f else _lanes(o, B)
                 for o, b, f in zip(outs[:nk], ob[:nk], carry_flags, strict=True)]  # fmt: skip
        return c_out, outs[nk:]

    c, ys = lax.scan(body, init, xs, length=params["length"], reverse=params["reverse"],
                     unroll=params["unroll"])  # fmt: skip
    return [*c, *ys], out_flags


def _vmapped(vals, bs, B, avals, eqn, **_):
    """An equation without a lanes-last rule (or outside what its rule handles):
    :func:`jax.vmap` of it alone, its lanes moved to the front and back."""
    prim, params = eqn.primitive, eqn.params

    def one(*xs):
        out = prim.bind(*xs, **params)
        return list(out) if prim.multiple_results else [out]

    front = [jax.numpy.moveaxis(x, -1, 0) if b else x for x, b in zip(vals, bs, strict=True)]
    outs = jax.vmap(one, in_axes=tuple(0 if b else None for b in bs))(*front)
    return [jax.numpy.moveaxis(o, 0, -1) for o in outs], [True] * len(outs)


#: primitive name → ``rule(values, batched, B, avals, eqn, **params) -> (outputs,
#: batched)``: the values lanes last where ``batched``, ``avals`` their per-lane shapes
RULES: Mapping[str, Callable] = MappingProxyType(
    {
        "broadcast_in_dim": _broadcast_in_dim,
        "reshape": _reshape,
        "squeeze": _same_params,
        "reduce_sum": _same_params,
        "reduce_max": _same_params,
        "reduce_min": _same_params,
        "reduce_prod": _same_params,
        "reduce_and": _same_params,
        "reduce_or": _same_params,
        "argmax": _same_params,
        "argmin": _same_params,
        "cumsum": _same_params,
        "cumprod": _same_params,
        "cummax": _same_params,
        "cummin": _same_params,
        "cumlogsumexp": _same_params,
        "split": _same_params,
        "unstack": _same_params,
        "concatenate": _joined,
        "stack": _joined,
        "transpose": _transpose,
        "slice": _slice,
        "pad": _pad,
        "dynamic_slice": _dynamic_slice,
        "dynamic_update_slice": _dynamic_update_slice,
        "scatter": _scatter,
        "scatter-add": _scatter,
        "scatter_add": _scatter,
        "scatter_mul": _scatter,
        "scatter_min": _scatter,
        "scatter_max": _scatter,
        "dot_general": _dot_general,
        "scan": _scan,
        "custom_jvp_call": _inline,
        "custom_vjp_call": _inline,
        "jit": _inline,
        "pjit": _inline,
    }
)
