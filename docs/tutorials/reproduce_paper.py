# %% [markdown]
# # Reproduce the paper
#
# Two robots carry a rod round the unit circle under the decentralized PVFC, with the
# paper's sensing (2 ms sampled control, the force filter `10/(s+10)`, the φ observer
# with poles at −50, dead reckoning). The full preset simulates 60 s
# (`pvfc run paper`); this tutorial runs 20 s so that the site builds quickly, and checks
# on its own output what [The paper reproduced](../paper.md) states.

# %%
import matplotlib.pyplot as plt
import numpy as np

import pvfc

scenario = pvfc.load_scenario("paper", duration=20.0)
result = pvfc.simulate(scenario)
print(result.status, result.message)
print(f"wall time after compilation {result.wall_time_s:.2f} s, "
      f"{result.realtime_factor:.0f}x real time")

# %% [markdown]
# The metrics are computed over the preset's metrics window, the last 20 s: here the
# whole run, which starts 0.3 m off the circle and converges with a 5 s time constant
# (the contour's slowest multiplier, [Stability analysis](../stability.md)). The 60 s
# preset's window (40–60 s) gives the 4.5e-5 m of [The paper reproduced](../paper.md).

# %%
for key in ("contour_error_rms", "orientation_error_rms", "speed_ratio", "energy_drift"):
    print(f"{key:24s} {result.metrics[key]}")

# %% [markdown]
# ## The figures of the paper
#
# The object's centre spirals onto the circle from its start at (1.3, 0) m; the two
# robots' axle midpoints run round it. `result.data` holds every logged variable
# ([Results](../results.md)).

# %%
d = result.data
fig, ax = plt.subplots(figsize=(5, 5))
ax.plot(d["object_x"], d["object_y"], "k", label="object centre")
for i in range(result.n_robots):
    ax.plot(d["robot_x"][:, i], d["robot_y"][:, i], label=f"robot {i}")
a = np.linspace(0, 2 * np.pi, 200)
ax.plot(np.cos(a), np.sin(a), "k:", lw=0.8, label="circle R = 1 m")
ax.set_aspect("equal")
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.legend(loc="upper right", fontsize=8)

# %% [markdown]
# Each robot's virtual energy `E_i = ½ c_i |ẋ_o|² + ½ M_F,i q̇_F,i²` (MODEL.md §5) is
# conserved by the law up to the digital loop's leaks (MODEL.md §9): it loses about 1 %
# in the first second, while the filtered force lags the true one, and then stays flat.

# %%
t = result.time
E = d["energy"]
fig, ax = plt.subplots(figsize=(6, 3))
for i in range(result.n_robots):
    ax.plot(t, E[:, i] / E[0, i] - 1.0, label=f"robot {i}")
ax.set_xlabel("t (s)")
ax.set_ylabel("E_i / E_i(0) − 1")
ax.legend()
drift = E[-1] / E[0] - 1.0
print("relative energy drift per robot:", np.array2string(drift, precision=4))
assert np.all(np.abs(drift) < 0.02)

# %% [markdown]
# ## The same run from the command line
#
# `pvfc run paper --out runs/paper` runs the 60 s preset and writes `result.nc`,
# `summary.json` and the three figures. A result file re-runs bit for bit:
# `pvfc run runs/paper/result.nc` compares every array with the file (exit code 3 if
# any differs). From Python the same check is:

# %%
path = result.save("paper20.nc")
again = pvfc.simulate(pvfc.load_result(path).scenario)
same = all(np.array_equal(again.data[k], result.data[k]) for k in result.data)
print("re-run bit-identical:", same)
assert same
