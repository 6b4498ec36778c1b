"""Shared by tests/test_analysis.py and tests/test_traced.py: a tuning objective's
forward-mode gradient through the sampled loop against its central differences."""

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.analysis.tune import Objective, make_objective


def assert_gradient_is_central_differences(b, tuning, x0, start: int, rtol: float = 1e-5):
    """``jacfwd`` of the default :class:`Objective` over periods ``start … n`` of the
    built loop ``b`` at ``x0`` (the tuned values of ``tuning``): finite, non-zero, and
    each component within ``rtol`` of its central difference (step ``1e-4 |x0_i|``)."""
    n = b.loop.timing.n_periods
    f = make_objective(b.loop, tuning, Objective(), (start, n), n)
    J = jax.jit(lambda x: f(x, jnp.asarray(0))[0])
    g = np.asarray(jax.jit(jax.jacfwd(J))(x0))
    assert np.all(np.isfinite(g)) and np.all(g != 0)
    keys = [t.key for t in tuning.tunables]
    for i in range(len(x0)):
        h = 1e-4 * abs(float(x0[i]))
        e = jnp.zeros(len(x0)).at[i].set(h)
        fd = (float(J(x0 + e)) - float(J(x0 - e))) / (2 * h)
        assert abs(g[i] - fd) <= rtol * abs(fd), (keys[i], g[i], fd)
