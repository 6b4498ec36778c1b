"""pvfc: Passive Velocity Field Control of cooperative mobile robots.

Importing the package enables float64 in JAX.

Quick tour::

    import pvfc
    s = pvfc.load_scenario("paper", controller__mu=1.0)
    r = pvfc.simulate(s)           # -> Result
    r.metrics, r.plot("out"), r.save("out/result.nc")
"""

from pvfc import _jax  # noqa: F401  (float64 before anything else touches JAX)
from pvfc.core import PVFC, MechanicalSystem, self_paced
from pvfc.fields import CircleField, FunctionField, LevelSetField, check_field, ellipse_field

__version__ = "0.1.0"


def simulate(scenario, *args, **kwargs):
    """Run a scenario (preset name, file, or :class:`Scenario`) and return a ``Result``.

    Given a :class:`pvfc.core.PVFC` controller instead, this is
    :func:`pvfc.core.simulate` (a general mechanical system under PVFC).
    """
    if isinstance(scenario, PVFC):
        from pvfc.core.simulate import simulate as core_simulate

        return core_simulate(scenario, *args, **kwargs)
    from pvfc.sim.run import simulate_scenario

    return simulate_scenario(scenario, *args, **kwargs)


def simulate_batch(scenario, overrides, **kwargs):
    """See :func:`pvfc.sim.batch.simulate_batch` (variants of one scenario, one vmap)."""
    from pvfc.sim.batch import simulate_batch as _batch

    return _batch(scenario, overrides, **kwargs)


def load_scenario(source, *assignments, **overrides):
    """See :func:`pvfc.scenarios.load.load_scenario`."""
    from pvfc.scenarios.load import load_scenario as _load

    return _load(source, *assignments, **overrides)


def load_result(path):
    """See :func:`pvfc.io.netcdf.load_result`."""
    from pvfc.io.netcdf import load_result as _load

    return _load(path)


__all__ = [
    "PVFC",
    "CircleField",
    "FunctionField",
    "LevelSetField",
    "MechanicalSystem",
    "__version__",
    "check_field",
    "ellipse_field",
    "load_result",
    "load_scenario",
    "self_paced",
    "simulate",
    "simulate_batch",
]
