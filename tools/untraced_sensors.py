"""A copy of ``src/`` with the force filter's bandwidth and the φ observer's matrices
compiled in again, as f345e7a did (issue 27's bit-for-bit check).

    python tools/untraced_sensors.py src /tmp/untraced
    PYTHONPATH=/tmp/untraced python tools/baseline.py check BASE.npz

Since issue 27 both are traced leaves of ``SensorParams``; XLA then no longer folds
``ω_f`` into its neighbouring constants and the observer's ``(Φ, Γ0, Γ1)`` come from a
closed form instead of SciPy's ``expm``, which moves the first sample by one ulp and a
60 s closed loop by up to 1.6e-9 of a variable's scale. With this copy the round's tree
gives f345e7a's arrays bit for bit (742 of 742, session 9), which shows that nothing
else of the round changed a number.
"""

import shutil
import sys
from pathlib import Path

src, dest = Path(sys.argv[1]), Path(sys.argv[2])
shutil.rmtree(dest, ignore_errors=True)
shutil.copytree(src, dest)
f = dest / "pvfc" / "sensors" / "suite.py"
t = f.read_text(encoding="utf-8")
a = "        bw = params.force_bandwidth\n"
b = "            arrays = observer_arrays(params.observer_poles, self.period)\n"
if t.count(a) != 1 or t.count(b) != 1:
    sys.exit("sensors/suite.py changed: the two lines to replace are not there once each")
t = t.replace(a, "        bw = self.force_bandwidth\n")
t = t.replace(b, "            arrays = _scipy_arrays(self.observer.poles, self.period)\n")
t += '''

def _scipy_arrays(poles, T):
    """``(L, Φ, Γ0, Γ1)`` as f345e7a computed them: one SciPy ``expm`` of the augmented
    system, as constants of the compiled loop."""
    import numpy as _np
    import scipy.linalg as _sl

    p1, p2 = poles
    L = _np.array([-(p1 + p2), p1 * p2])
    F = _np.array([[-L[0], 1.0], [-L[1], 0.0]])
    M = _np.zeros((4, 4))
    M[:2, :2] = F
    M[:2, 2] = F @ L
    M[2, 3] = 1.0 / T
    X = _sl.expm(M * T)
    return (jnp.asarray(L), jnp.asarray(X[:2, :2]), jnp.asarray(X[:2, 2]),
            jnp.asarray(X[:2, 3]))
'''
f.write_text(t, encoding="utf-8")
print(f"{f}: force bandwidth and observer matrices compiled in")
