# %% [markdown]
# # General PVFC on a two-link arm
#
# `pvfc.core` is PVFC for any mechanical system (MODEL.md §1,
# [General PVFC](../general-pvfc.md)): give `M(q)`, and `C(q, q̇)` is its Christoffel
# form by automatic differentiation. The arm's tip follows a circle in task space
# through the forward kinematics.

# %%
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from pvfc.core import PVFC, TaskSpaceField, simulate, two_link_arm
from pvfc.fields import CircleField

system, fk = two_link_arm()  # MechanicalSystem(mass_matrix): C(q, q̇) by AD
field = TaskSpaceField(fk, CircleField(center=(1.0, 0.6), radius=0.5, speed=0.3))
ctrl = PVFC(system, field, energy=2.0, gamma=2.0)
res = simulate(ctrl, jnp.array([0.3, 1.2]), jnp.zeros(2), duration=10.0, dt=1e-3)
print("samples:", len(res.t), "final tip:", np.asarray(fk(res.q[-1])))

# %% [markdown]
# ## Lossless: `q̄̇ᵀ τ̄ = 0` (MODEL.md §1, P1)
#
# Both matrices of the law are skew, so the augmented system's energy
# `H = ½ q̄̇ᵀ M̄ q̄̇` is constant with no external force (P2): its drift over the run is
# float64 rounding and the integrator's error.

# %%
H = np.asarray(res.energy)
print(f"energy at start {H[0]:.6f} J, relative drift {abs(H[-1] - H[0]) / H[0]:.2e}")
assert abs(H[-1] - H[0]) / H[0] < 1e-6

# %%
tip = np.asarray(jnp.stack([fk(q) for q in res.q[::10]]))
a = np.linspace(0, 2 * np.pi, 200)
fig, ax = plt.subplots(figsize=(5, 5))
ax.plot(1.0 + 0.5 * np.cos(a), 0.6 + 0.5 * np.sin(a), "k:", label="task circle")
ax.plot(tip[:, 0], tip[:, 1], label="tip")
ax.set_aspect("equal")
ax.legend()

# %% [markdown]
# ## Convergence (P4)
#
# The angle `α` between `q̄̇` and `V̄` in the `M̄` metric obeys
# `tan(α/2) = tan(α(0)/2) e^(−2γ√(kĒ) t)` exactly in continuous time, with `k = H`
# the (constant) energy: a straight line on a log scale.

# %%
t = np.asarray(res.t)
alpha = np.asarray(res.alpha)
predicted = np.tan(alpha[0] / 2) * np.exp(-2 * 2.0 * np.sqrt(H[0] * 2.0) * t)
fig, ax = plt.subplots(figsize=(6, 3))
ax.semilogy(t, np.tan(alpha / 2), label="simulated")
ax.semilogy(t, predicted, "--", label="P4")
ax.set_xlabel("t (s)")
ax.set_ylabel("tan(α/2)")
ax.legend()
k = t < 2.0
print(f"largest relative difference over the first 2 s: "
      f"{np.max(np.abs(np.tan(alpha[k] / 2) / predicted[k] - 1)):.2e}")
