# %% [markdown]
# # Tuning with gradients
#
# Every scenario value is an argument of the compiled loop, so JAX differentiates a
# whole sampled run with respect to gains and sensor settings
# ([Stability analysis and tuning](../stability.md)). Here: the paper's preset with
# 0.5 mrad of joint-encoder noise, started on the circle (`initial.object.x=1.0`, so
# that the start's contour error does not dominate a short run), 4 s runs with the
# error terms over 1–4 s, and a few Adam steps on the orientation PD's `K_d` and the
# observer poles. The measured 30-step, 60 s example is on the
# stability page; this one is kept short for the site's build.

# %%
import matplotlib.pyplot as plt

from pvfc.analysis import Objective, tune

res = tune(
    "paper",
    ["controller.Kd", "sensors.observer.poles"],
    "sensors.joint_encoder.noise_std=0.0005",
    "initial.object.x=1.0",
    objective=Objective.parse([], "1:4"),
    steps=4,
    learning_rate=0.2,
    duration=4.0,
)
print("initial:", res.initial["values"], f"objective {res.initial['objective']:.4f}")
print("best:   ", res.best["values"], f"objective {res.best['objective']:.4f}")
print(f"{res.wall_s:.1f} s in all, {res.compile_s:.1f} s compiling")

# %% [markdown]
# The objective is the sum of the rms contour error per 0.1 mm, the rms orientation
# error per mrad and the rms relative energy drift, over the metrics window. Each step
# computes its gradient by forward-mode differentiation through every period of the run.

# %%
steps = [h["step"] for h in res.history]
obj = [h["objective"] for h in res.history]
fig, ax = plt.subplots(figsize=(5, 3))
ax.plot(steps, obj, "o-")
ax.set_xlabel("Adam step")
ax.set_ylabel("objective")
assert res.best["objective"] <= res.initial["objective"]

# %% [markdown]
# `pvfc tune paper --vary controller.Kd,sensors.observer.poles --steps 30` is the same
# from the command line; `--out tune.json` writes the history after every step.
