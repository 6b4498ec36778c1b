"""The controller values a ``schedule:`` change may set, in the column order of
:class:`pvfc.control.scheduled.CompiledSchedule` (issue 33).

A module of its own, without JAX: the scenario schema validates a schedule against it
(``pvfc validate``, ``pvfc schema`` and ``pvfc presets`` import no JAX: start-up time)."""

#: the scheduled values: ``Ē_ref``, the stored energy, ``γ_ref``, ``K_p``, ``K_d``, ``v_I``
VALUES = ("energy_ref", "energy", "gamma_ref", "Kp", "Kd", "v_I")

__all__ = ["VALUES"]
