"""The ``schedule:`` section: changes of the controller's values during a run.

A mission over time (issue 33; docs/missions.md): each entry changes some of the
decentralized controller's values, ``energy_ref`` (``Ē_ref``, the law's energy level),
``energy`` (the energy each robot stores, J/kg of ``c_i``), ``gamma_ref``, ``Kp``,
``Kd`` and ``v_I``, at a time or on an event, blended in over ``ramp`` seconds::

    schedule:
      - at: 30.0                        # s on each robot's clock
        ramp: 4.0
        set: {energy: 2.0}              # J/kg: four times 0.5, twice the speed
      - when: {near: [0.0, 0.0], within: 0.05}
        set: {Kp: 4.0, v_I: 2.0}
      - when: {pseudo_time: 12.566}     # or {laps: 2.0} (self-paced paths)
        set: {gamma_ref: 5.0}

Each robot evaluates every trigger on its own clock and its own signals (its estimate of
the object, its own pseudo-time), so the robots' changes need no communication; with
exact signals they fire together. :func:`compile_schedule` turns the section into
arrays (:class:`~pvfc.control.scheduled.CompiledSchedule`, the changes as traced data)
which :class:`pvfc.control.scheduled.ScheduledController` reads every evaluation.

Energy (MODEL.md §5): PVFC conserves each robot's ``E_i`` up to the environment's work,
so a change of the stored energy needs a supply. ``energy`` is that target; it follows
``energy_ref`` unless given: changing ``Ē_ref`` alone keeps ``E_i = Ē_i`` (the speed,
``β = sqrt(E_i/Ē_i) = 1``, unchanged), changing ``energy`` alone sets
``β = sqrt(energy/energy_ref)`` (Li & Horowitz: the speed is set by the energy). Energy
changes need ``ramp > 0`` (a supply of finite power, ``P_i = c_i dē/dt``).
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field, ValidationError, model_validator

from pvfc.control.schedule_keys import VALUES
from pvfc.safeio.render import quote
from pvfc.scenarios.base import Model

Positive = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]


class ChangeValues(Model):
    """The values one change sets (``None``: unchanged).

    Attributes
    ----------
    energy_ref : float, optional
        ``Ē_ref`` (J/kg), > 0: robot ``i``'s law uses ``Ē_i = c_i Ē_ref``; the stored
        energy follows it (a supply) unless ``energy`` is given.
    energy : float, optional
        The stored energy per kg of ``c_i`` (J/kg), > 0, reached through the supply.
    gamma_ref : float, optional
        ``γ_ref`` (> 0): ``γ_i = γ_ref / c_i``.
    Kp, Kd : float, optional
        Orientation PD gains (N m/rad, N m s/rad), >= 0.
    v_I : float, optional
        The internal-force set-point (N).
    field : dict, optional
        A field spec (as the scenario's ``field``, time-invariant or one self-paced
        path): the robots' task blends from the fields before into it over the ramp
        (:class:`pvfc.fields.blend.BlendedReference`).
    """

    energy_ref: Positive | None = None
    energy: Positive | None = None
    gamma_ref: Positive | None = None
    Kp: NonNeg | None = None
    Kd: NonNeg | None = None
    v_I: float | None = None
    field: dict | None = None

    @model_validator(mode="after")
    def _some(self):
        if all(getattr(self, k) is None for k in (*VALUES, "field")):
            raise ValueError(f"set: give at least one of {', '.join(VALUES)}, field")
        return self


class EventSpec(Model):
    """An event, evaluated by each robot on its own signals (exactly one kind).

    Attributes
    ----------
    near : (float, float), optional
        A point (m): the robot's estimate of the object's centre within ``within`` of it.
    within : float
        The distance of ``near`` (m), > 0.
    pseudo_time : float, optional
        The robot's pseudo-time reaches this value (rad; a self-paced path).
    laps : float, optional
        The robot's pseudo-time has gone ``laps`` times round from ``s0`` (> 0).
    after : int, optional
        An earlier change's index: ``delay`` seconds after it fired for this robot
        (e.g. two laps of a circle at its speed after reaching its start).
    delay : float
        Seconds after ``after`` (> 0).
    """

    near: tuple[float, float] | None = None
    within: Positive = 0.05
    pseudo_time: float | None = None
    laps: Positive | None = None
    after: int | None = Field(None, ge=0)
    delay: Positive = 1.0

    @model_validator(mode="after")
    def _one(self):
        kinds = ("near", "pseudo_time", "laps", "after")
        given = [k for k in kinds if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"when: give exactly one of {', '.join(kinds)} (got {given or 'none'})"
            )
        return self


class ChangeSpec(Model):
    """One change: a trigger (``at`` or ``when``), a ramp and the values it sets.

    Attributes
    ----------
    at : float, optional
        The time (s, on each robot's clock), >= 0 and below the scenario's duration.
    when : EventSpec, optional
        An event instead of a time.
    ramp : float
        Seconds over which the change blends in (``0``: a step), >= 0; the blend is
        ``w(u) = 6u⁵ − 15u⁴ + 10u³`` of ``u = (t − t_k)/ramp`` (C², so the supply's
        power is continuous).
    set : ChangeValues
        The new values.
    """

    at: NonNeg | None = None
    when: EventSpec | None = None
    ramp: NonNeg = 0.0
    set: ChangeValues

    @model_validator(mode="after")
    def _trigger(self):
        if (self.at is None) == (self.when is None):
            raise ValueError("give exactly one of at (s) and when (an event)")
        energy = self.set.energy_ref is not None or self.set.energy is not None
        if energy and not self.ramp > 0:
            raise ValueError(
                f"ramp = {self.ramp!r} s with an energy change: an energy change needs "
                "ramp > 0 s (a supply of finite power)"
            )
        return self


def check_schedule(changes: list[ChangeSpec], duration: float, paced: bool,
                   decentralized: bool, field_spec=None) -> None:  # fmt: skip
    """What a schedule needs of the rest of the scenario.

    Parameters
    ----------
    changes : list of ChangeSpec
        The section.
    duration : float
        The scenario's duration (s): every ``at`` must lie below it.
    paced : bool
        Whether the field is self-paced (``pseudo_time`` and ``laps`` events need it).
    decentralized : bool
        Whether ``controller.type`` is ``decentralized`` (the schedule's controller).
    field_spec : callable, optional
        Validates a ``set.field`` dict as a field spec (the schema's field union); with
        field changes the scenario's own field must be time-invariant.

    Raises
    ------
    ValueError
        Naming the entry, the value and what is allowed.
    """
    if changes and not decentralized:
        raise ValueError("schedule: needs controller.type = decentralized")
    switching = [c for c in changes if c.set.field is not None]
    if switching and paced:
        raise ValueError(
            "schedule: a field change starts from a time-invariant field: the scenario's "
            "field is self-paced (allowed: circle, ellipse, path, line, point as field:)"
        )
    n_paced = 0
    for i, c in enumerate(changes):
        if c.set.field is not None and field_spec is not None:
            try:
                spec = field_spec(c.set.field)
            except ValidationError as e:
                raise ValueError(_field_errors(e, i, c.set.field.get("type"))) from None
            except ValueError as e:
                raise ValueError(f"schedule[{i}].set.field: {e}") from None
            n_paced += spec.type == "figure_eight"
            if spec.type == "obstacles":
                raise ValueError(f"schedule[{i}].set.field.type = 'obstacles': allowed: a "
                                 "field without obstacles")  # fmt: skip
        if n_paced > 1:
            raise ValueError(f"schedule[{i}].set.field: at most one self-paced path in a "
                             "schedule")  # fmt: skip
        if c.at is not None and not c.at < duration:
            raise ValueError(
                f"schedule[{i}].at = {c.at!r} s: allowed 0 <= at < duration ({duration!r} s)"
            )
        paced_now = paced or n_paced > 0
        if c.when is not None and c.when.after is not None and not c.when.after < i:
            raise ValueError(
                f"schedule[{i}].when.after = {c.when.after}: allowed an earlier change's "
                f"index, 0 <= after < {i}"
            )
        if c.when is not None and not paced_now and c.when.near is None and (
            c.when.after is None
        ):
            kind = "pseudo_time" if c.when.pseudo_time is not None else "laps"
            raise ValueError(
                f"schedule[{i}].when.{kind}: needs a self-paced field (figure_eight); "
                "allowed on this field: near"
            )


def compile_schedule(changes: list[ChangeSpec]):
    """The section as :class:`CompiledSchedule` arrays: :data:`VALUES`' columns, then,
    with field changes, one weight column per field (the scenario's first, then each
    change's ``set.field`` in order, :func:`schedule_fields`).

    Parameters
    ----------
    changes : list of ChangeSpec
        The validated section.

    Returns
    -------
    CompiledSchedule
    """
    n_fields = len(schedule_fields(changes))
    K, P = len(changes), len(VALUES) + (n_fields if n_fields > 1 else 0)
    kind, arg = np.zeros(K, dtype=np.int32), np.zeros((K, 3))
    ramp, value, mask = np.zeros(K), np.zeros((K, P)), np.zeros((K, P))
    for k, c in enumerate(changes):
        ramp[k] = c.ramp
        if c.at is not None:
            kind[k], arg[k, 0] = 0, c.at
        elif c.when.near is not None:
            kind[k], arg[k] = 1, (*c.when.near, c.when.within)
        elif c.when.after is not None:
            kind[k], arg[k, :2] = 4, (c.when.after, c.when.delay)
        elif c.when.pseudo_time is not None:
            kind[k], arg[k, 0] = 2, c.when.pseudo_time
        else:
            kind[k], arg[k, 0] = 3, c.when.laps
        for j, name in enumerate(VALUES):
            v = getattr(c.set, name)
            if name == "energy" and v is None:
                v = c.set.energy_ref  # the stored energy follows Ē_ref unless given
            if v is not None:
                value[k, j], mask[k, j] = v, 1.0
        if c.set.field is not None:
            j = len(VALUES) + 1 + sum(d.set.field is not None for d in changes[:k])
            value[k, len(VALUES):], mask[k, len(VALUES):] = 0.0, 1.0
            value[k, j] = 1.0
    import jax.numpy as jnp  # start-up: validating a schedule needs no JAX

    from pvfc.control.scheduled import CompiledSchedule  # start-up: as above

    return CompiledSchedule(
        kind=jnp.asarray(kind), arg=jnp.asarray(arg), ramp=jnp.asarray(ramp),
        value=jnp.asarray(value), mask=jnp.asarray(mask),
    )  # fmt: skip


def _field_errors(err: ValidationError, i: int, kind) -> str:
    """A ``set.field``'s errors, one line each with its dotted path from the scenario's
    top (``schedule.0.set.field.center.0: …``), as the loader names a section's."""
    lines = []
    for e in err.errors(include_url=False)[:10]:
        loc = [str(x) for x in e["loc"]]
        if loc and loc[0] == str(kind):  # the discriminated member's tag
            loc = loc[1:]
        msg = e["msg"].removeprefix("Value error, ")
        lines.append(f"schedule.{i}.set.field{''.join('.' + x for x in loc)}: {msg} "
                     f"(got {quote(e.get('input'))})")  # fmt: skip
    return "\n".join(lines)


def schedule_fields(changes: list[ChangeSpec]) -> list:
    """The fields a schedule blends: index 0 the scenario's own (``None`` here), then
    each ``set.field`` in order (the weight columns of :func:`compile_schedule`).

    Parameters
    ----------
    changes : list of ChangeSpec
        The section.

    Returns
    -------
    list
        ``[None, field dict, …]``; one entry (``[None]``) without field changes.
    """
    return [None] + [c.set.field for c in changes if c.set.field is not None]
