# %% [markdown]
# # Your own payload and N robots
#
# The number of robots is the payload's number of attachment points
# ([N robots and payloads](../robots-payloads.md)). Here three robots carry a
# triangular plate (`payload.type: polygon`, `n: 3`), sharing its inertial load
# equally (`controller.rho`); then one robot of the three is made heavier than the
# others, per robot (`robots.each`). The runs start 0.3 m off the circle and last 15 s,
# so the contour error below is mostly the start's.

# %%
import matplotlib.pyplot as plt
import numpy as np

import pvfc

plate = {"type": "polygon", "n": 3, "radius": 0.5, "mass": 3.0}
scenario = pvfc.load_scenario(
    "paper", payload=plate, controller__rho=[1 / 3, 1 / 3, 1 / 3], duration=15.0
)
result = pvfc.simulate(scenario)
print(result.status, "robots:", result.n_robots)
print("attachment points a_i (m, object frame):")
print(np.array2string(np.asarray(result.attachments), precision=3))

# %% [markdown]
# With `Σ ρ_i a_i = 0` the inertial loads make no torque on the object (MODEL.md §5):
# equal shares on a regular polygon satisfy it.

# %%
a = np.asarray(result.attachments)
rho = np.asarray(scenario.controller.rho)
print("Σ ρ_i a_i =", np.array2string(rho @ a, precision=3))
assert np.allclose(rho @ a, 0.0, atol=1e-12)

# %%
d = result.data
fig, ax = plt.subplots(figsize=(5, 5))
ax.plot(d["object_x"], d["object_y"], "k", label="plate centre")
for i in range(result.n_robots):
    ax.plot(d["robot_x"][:, i], d["robot_y"][:, i], lw=0.8, label=f"robot {i}")
ax.set_aspect("equal")
ax.legend(fontsize=8)
ax.set_title("three robots, one plate")

# %% [markdown]
# ## One robot heavier: `robots.each`
#
# `robots.each` holds one entry per robot, applied after `robots.overrides`. The
# controllers know each robot's own model (no mismatch), and the minor loop cancels
# each robot's own inertia (the joint behaves as the point mass `μ`, eqs. 39 and 56,
# MODEL.md §5 step 6): the object's motion and the virtual energies stay nearly those
# of equal robots (the difference printed below is what the sampled, filtered loop does
# not cancel), while the heavy robot's torques grow.

# %%
heavy = pvfc.load_scenario(
    scenario, robots={"each": [{"m_b": 40.0}, {}, {}]}
)
r2 = pvfc.simulate(heavy)
print(r2.status, "m_b:", [p["m_b"] for p in r2.robots])
for name, r in (("equal", result), ("robot 0 at 40 kg", r2)):
    drift = r.data["energy"][-1] / r.data["energy"][0] - 1
    print(f"{name:18s} energy drift {np.array2string(drift, precision=4)}, "
          f"contour rms {r.metrics['contour_error_rms']:.3g} m, "
          f"max |torque| per robot {np.abs(r.data['torque_right']).max(axis=0).round(2)} N m")
dx = np.abs(r2.data["object_x"] - result.data["object_x"]).max()
print(f"largest difference of the object's x between the two runs: {dx:.1e} m")

fig, ax = plt.subplots(figsize=(6, 3))
for i in range(r2.n_robots):
    ax.plot(r2.time, r2.data["torque_right"][:, i], lw=0.8, label=f"robot {i}")
ax.set_xlabel("t (s)")
ax.set_ylabel("right wheel torque (N m)")
ax.legend(fontsize=8)
