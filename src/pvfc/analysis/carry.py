"""The carry of the sampled loop as a flat state vector, and the symmetries that act on it.

The analysis linearises :meth:`pvfc.sim.loop.ClosedLoop.step` over every continuous
state the loop carries from one period to the next: the floating-point leaves of the
plant's, the analog filters', the sensors' and the controller's states, in their pytree
order (:func:`jax.flatten_util.ravel_pytree`). The discrete leaves (the divergence
check's health, the observer's ``started``, counters) and the environment's state are
held, not linearised: the analysis requires a loop without disturbances, whose
environment state is inert.

The circle field and everything in the loop are invariant under a rotation of the world
about the field's centre, and some coordinates are cyclic (nothing depends on their
values, only on differences: wheel angles against their last encoder reading, work
integrals). How a part's state transforms is the part's to declare: a state that
implements :class:`SymmetricState` gives its rotation, its cyclic directions, the
coordinates the slice fixes, its estimates against the truth and its group names
(:class:`~pvfc.plants.minimal.MinimalState`, :class:`~pvfc.sensors.suite.SensorState`);
any other state (the analog force filters, in the robot frame; a controller's
flywheels, a reference's pseudo-time) is invariant under the rotation and free: each
of its leaves is a coordinate of the flat vector, labelled by its path.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from pvfc.sim.loop import Carry

Array = jax.Array

#: the parts of the carry that hold continuous states, in the flat vector's order
PARTS = ("plant", "analog", "sensors", "controller")
#: the default group names of a part's leaves (a state without :meth:`~SymmetricState.labels`)
DEFAULT_LABELS = {"analog": "force filters", "controller": "controller"}


@runtime_checkable
class SymmetricState(Protocol):
    """What a part's state declares for the analysis (all optional together: a state
    without them is invariant under the rotation and has no cyclic direction).

    ``psi`` is the rotation's angle (rad), ``center`` the (2,) centre it turns about,
    ``gains`` the φ observer's ``L`` (zeros without an observer: its ``z`` is unused).
    """

    def rotated(self, psi, center, gains) -> Any:
        """The state in the world rotated by ``psi`` about ``center``.

        Parameters
        ----------
        psi : scalar
            The rotation's angle (rad).
        center : (2,) array
            The centre it turns about (m).
        gains : (2,) array
            The φ observer's ``L`` (zeros without an observer).
        """

    def cyclic(self) -> dict[str, tuple[Any, Array | None]]:
        """Named cyclic directions: ``name → (tangents, values)``, ``tangents`` NumPy
        arrays shaped like the state with a leading axis (one per direction; constants,
        also where the state is traced), ``values`` the state's
        coordinate along each (``None``: the state moves along a direction another part
        declares the coordinate of, e.g. the encoder readings with the wheel angles)."""

    def on_slice(self) -> Any:
        """Booleans shaped like the state: the coordinates the slice fixes."""

    def against(self, truth, gains) -> Any:
        """The state with its estimates expressed against the plant's ``truth``.

        Parameters
        ----------
        truth : Truth
            The plant's true signals at the state's instant.
        gains : (2,) array
            The φ observer's ``L`` (zeros without an observer).
        """

    def labels(self) -> Any:
        """Group names shaped like the state (one string per leaf)."""

    def object_position(self) -> Array | None:
        """The object's centre ``x_o`` (m) where the state holds it, else ``None``."""


def _parts(c: Carry) -> dict[str, Any]:
    """The parts' states by name, in :data:`PARTS` order (a pytree of them is the
    tuple of the values: a dict's leaves would come in sorted order)."""
    return {k: getattr(c, k) for k in PARTS}


def _floating(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.floating)


def _split(tree):
    """``(floating leaves, rebuild)``: ``rebuild(leaves)`` puts them back among the
    discrete leaves of ``tree``."""
    leaves, treedef = jax.tree.flatten(tree)
    mask = [_floating(x) for x in leaves]

    def rebuild(new):
        it = iter(new)
        return jax.tree.unflatten(
            treedef, [next(it) if m else x for x, m in zip(leaves, mask, strict=True)]
        )

    return [x for x, m in zip(leaves, mask, strict=True) if m], rebuild


@dataclass(frozen=True)
class Layout:
    """Where each state group sits in the flat vector of one loop's carry.

    Attributes
    ----------
    slices : group name → ``slice`` into the flat vector
    size : length of the flat vector
    filters : whether the loop has analog force filters
    drop : flat indices the reduced vector leaves out (fixed on the slice, and the
        cyclic coordinates, zero after the cyclic shift)
    """

    slices: dict
    size: int
    filters: bool
    drop: tuple = ()

    def labels(self) -> list[str]:
        """The group of every entry of the flat vector."""
        out = [""] * self.size
        for name, sl in self.slices.items():
            for i in range(sl.start, sl.stop):
                out[i] = name
        return out

    def index(self, group: str, offset: int = 0) -> int:
        """The flat index of entry ``offset`` of ``group``.

        Parameters
        ----------
        group : str
            A state group's name (a key of :attr:`slices`).
        offset : int, default 0
            The entry's position within the group.

        Returns
        -------
        int
            Its index into the flat vector.
        """
        return self.slices[group].start + offset


def _labels(name: str, state) -> list[str]:
    """One group name per floating leaf of a part's state."""
    if isinstance(state, SymmetricState):
        lab = jax.tree.leaves(state.labels())
        leaves = jax.tree.leaves(state)
        return [g for g, x in zip(lab, leaves, strict=True) if _floating(x)]
    base = DEFAULT_LABELS.get(name, name)
    paths = jax.tree_util.tree_flatten_with_path(state)[0]
    return [
        base + jax.tree_util.keystr(p).replace("[", ".").replace("]", "").replace("'", "")
        if name == "controller" else base
        for p, x in paths if _floating(x)
    ]  # fmt: skip


def flatten(c: Carry) -> Array:
    """The carry's continuous states as one vector (the parts' floating leaves in
    :data:`PARTS` order, each raveled).

    Parameters
    ----------
    c
        The carry.
    """
    leaves, _ = _split(tuple(_parts(c).values()))
    return ravel_pytree(leaves)[0]


def unflatten(v: Array, template: Carry) -> Carry:
    """The carry with the continuous states of ``v``; the discrete ones (health,
    the observer's ``started``) and the environment's state from ``template``.

    Parameters
    ----------
    v
        The flat vector (:func:`flatten`).
    template
        A carry of the same loop.
    """
    leaves, rebuild = _split(tuple(_parts(template).values()))
    states = rebuild(ravel_pytree(leaves)[1](v))
    return template._replace(**dict(zip(PARTS, states, strict=True)))


def layout_of(c: Carry) -> Layout:
    """The :class:`Layout` of a carry (concrete or abstract).

    Parameters
    ----------
    c
        The carry.
    """
    labels, fixed = [], []
    for name, state in _parts(c).items():
        leaves = [x for x in jax.tree.leaves(state) if _floating(x)]
        labels += [g for g, x in zip(_labels(name, state), leaves, strict=True)
                   for _ in range(int(np.prod(np.shape(x))))]  # fmt: skip
        fixed.append(_on_slice(state))
    size = len(labels)
    slices: dict[str, slice] = {}
    for i, g in enumerate(labels):
        s = slices.get(g)
        slices[g] = slice(i, i + 1) if s is None else slice(s.start, i + 1)
    drop = set(np.flatnonzero(np.concatenate([np.ravel(m) for m in fixed])).tolist())
    for _, _, own in _cyclic(c).values():
        drop |= set(np.flatnonzero(own).tolist())
    return Layout(slices, size, c.analog is not None, tuple(sorted(drop)))


def _on_slice(state) -> np.ndarray:
    """The flat mask of a part's coordinates fixed on the slice."""
    leaves = [x for x in jax.tree.leaves(state) if _floating(x)]
    if not isinstance(state, SymmetricState):
        return np.zeros(sum(int(np.prod(np.shape(x))) for x in leaves), bool)
    marks = jax.tree.leaves(state.on_slice())
    full = [m for m, x in zip(marks, jax.tree.leaves(state), strict=True) if _floating(x)]
    return np.concatenate([np.ravel(np.broadcast_to(m, np.shape(x)))
                           for m, x in zip(full, leaves, strict=True)] or [np.zeros(0, bool)])  # fmt: skip


def _cyclic(c: Carry) -> dict[str, tuple[Array, Array | None, np.ndarray]]:
    """Every cyclic direction of the carry: ``name → (tangents (K, size), values (K,),
    coordinates (size,) bool)``: the parts' tangents of one name joined, the values of
    the part that declares them, and the flat coordinates of that part's tangents (the
    reduced vector leaves them out)."""
    names: dict[str, dict] = {}
    for name, state in _parts(c).items():
        if isinstance(state, SymmetricState):
            for k, (tan, val) in state.cyclic().items():
                names.setdefault(k, {})[name] = (tan, val)

    def flat(per, j, only=None):
        # in NumPy: the tangents are constants, also where the carry is traced
        tree = tuple(
            jax.tree.map(lambda a: np.asarray(a)[j], per[name][0])
            if name in per and only in (None, name)
            else jax.tree.map(lambda x: np.zeros(np.shape(x), jnp.result_type(x)), state)
            for name, state in _parts(c).items()
        )  # fmt: skip
        return np.concatenate([np.ravel(x) for x in _split(tree)[0]])

    out = {}
    for k, per in names.items():
        K = next(int(np.shape(jax.tree.leaves(t)[0])[0]) for t, _ in per.values())
        owner = next((name for name, (_, v) in per.items() if v is not None), None)
        tangents = np.stack([flat(per, j) for j in range(K)])
        if owner is None:
            out[k] = (tangents, None, np.zeros(tangents.shape[1], bool))
            continue
        own = np.any([flat(per, j, owner) != 0 for j in range(K)], axis=0)
        out[k] = (tangents, jnp.ravel(per[owner][1]), own)
    return out


def _each(c: Carry, fn) -> Carry:
    """``c`` with ``fn(state)`` applied to every part's state that declares the hooks."""
    return c._replace(**{name: fn(s) for name, s in _parts(c).items()
                         if isinstance(s, SymmetricState)})  # fmt: skip


def rotate(c: Carry, psi, center, gains) -> Carry:
    """The carry of the world rotated by ``psi`` about ``center`` (each part's
    :meth:`SymmetricState.rotated`; other states are invariant).

    Parameters
    ----------
    c
        The carry.
    psi
        The angle (rad).
    center
        (2,) the field's centre.
    gains
        (2,) the observer's ``L`` (zeros without an observer: its ``z`` is unused).
    """
    return _each(c, lambda s: s.rotated(psi, center, gains))


def polar_angle(c: Carry, center) -> Array:
    """The object's polar angle about ``center`` (rad).

    Parameters
    ----------
    c
        The carry.
    center
        (2,) the field's centre.
    """
    xo = next(p for s in _parts(c).values() if isinstance(s, SymmetricState)
              for p in [s.object_position()] if p is not None)  # fmt: skip
    r = xo - jnp.asarray(center)
    return jnp.arctan2(r[1], r[0])


def to_slice(c: Carry, center, gains) -> Carry:
    """The carry on the slice: rotated so that the object lies on the ray ``ψ = 0`` from
    the centre, and shifted along every cyclic direction to its coordinate's zero (the
    wheel angles zero, their previous readings shifted with them, the work zero).

    Parameters
    ----------
    c
        The carry.
    center
        (2,) the field's centre.
    gains
        (2,) the observer's ``L``.
    """
    c = rotate(c, -polar_angle(c, center), center, gains)
    shifts = _shifts(c)
    return _each(c, lambda s: _shifted(s, shifts))


def _shifts(c: Carry) -> dict[str, Array]:
    """The coordinate of each cyclic direction whose value a part declares."""
    out = {}
    for state in _parts(c).values():
        if isinstance(state, SymmetricState):
            for k, (_, val) in state.cyclic().items():
                if val is not None:
                    out[k] = jnp.ravel(val)
    return out


def _shifted(state, shifts: dict):
    """``state`` moved by ``−value`` along each cyclic direction of ``shifts``."""
    for k, (tan, _) in state.cyclic().items():
        if k in shifts:
            state = jax.tree.map(
                lambda x, t, v=shifts[k]: x - jnp.tensordot(v, t, axes=1) if _floating(x) else x,
                state, tan,
            )  # fmt: skip
    return state


def reduced_indices(lay: Layout) -> np.ndarray:
    """Flat indices kept in the reduced vector: all but the coordinates the slice fixes
    (the object's ``y``) and the cyclic coordinates (zero after the cyclic shift).

    Parameters
    ----------
    lay
        The carry's :class:`Layout`.
    """
    drop = set(lay.drop)
    return np.array([i for i in range(lay.size) if i not in drop])


def generators(c: Carry, center, gains) -> dict[str, np.ndarray]:
    """Tangent vectors of the exact symmetries at the carry ``c`` (flat coordinates):
    the rotation about the centre and every cyclic direction the parts declare (each
    wheel-angle shift with its previous reading, each work integral).

    Parameters
    ----------
    c
        The carry (the point the tangents are taken at).
    center
        (2,) the field's centre.
    gains
        (2,) the observer's ``L``.
    """
    _, g = jax.jvp(lambda s: flatten(rotate(c, s, center, gains)), (0.0,), (1.0,))
    out = {"rotation along the circle": np.asarray(g)[:, None]}
    for k, (tangents, _, _) in _cyclic(c).items():
        out[k] = np.asarray(tangents).T
    return out


#: the groups renamed in :func:`error_coordinates`
ERROR_NAMES = {
    "pose estimates": "pose-estimate errors",
    "encoder readings": "encoder increments",
    "observer": "observer (at the true φ)",
}


def error_coordinates(c: Carry, truth_fn, gains) -> Array:
    """The flat state with the estimates expressed against the truth (for participation).

    A perturbation of the true pose moves the dead-reckoned estimate with it on the next
    samples, so in raw coordinates every mode of the object shows up in the estimates
    too. In these coordinates each part's state is its :meth:`SymmetricState.against`
    the truth (the sensors: pose errors, encoder increments, the observer at the true
    φ). The map is triangular with unit diagonal, so it is invertible and the
    eigenvalues are unchanged.

    Parameters
    ----------
    c
        The carry.
    truth_fn
        ``state -> Truth`` of the plant.
    gains
        (2,) the observer's ``L``.
    """
    truth = truth_fn(c.plant)
    return flatten(_each(c, lambda s: s.against(truth, gains)))
