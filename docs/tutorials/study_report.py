# %% [markdown]
# # A study and its report
#
# A study is a base scenario and the keys to vary ([Studies on Dask](../studies.md)).
# This one is a 2 × 2 grid of the virtual joint mass `μ` and the robots' yaw inertia
# `I_b`, 5 s each, run in this process (`workers=0`: no Dask cluster, so the site builds
# quickly; `workers=2` or `scheduler="tcp://…"` spread the chunks over processes or a
# cluster with the same rows).

# %%
import matplotlib.pyplot as plt
import pandas as pd
from PIL import Image

import pvfc.study
from pvfc.study.report import report_text, study_figures

study = {
    "name": "mu_vs_Ib",
    "base": "paper",
    "set": {"duration": 5.0},
    "grid": {"controller.mu": [1.0, 4.0], "robots.overrides.I_b": [0.5, 1.5]},
    "chunk_size": 4,
}
sweep = pvfc.study.sweep(study, "runs/mu_vs_Ib", workers=0)
df = pd.read_parquet("runs/mu_vs_Ib/metrics.parquet")
cols = ["controller.mu", "robots.overrides.I_b", "status", "predicted_stable",
        "contour_error_rms"]
print(df[cols].to_string(index=False))

# %% [markdown]
# MODEL.md §7 predicts each cell before it runs (`predicted_stable`, from the margins
# of `pvfc.control.margins`); the run's `status` says what happened. A stiffer robot
# (`I_b = 1.5`) with `μ = 1` is past the force loop's limit.

# %%
print(report_text("runs/mu_vs_Ib"))

# %% [markdown]
# ## The report's figures
#
# `pvfc sweep --report runs/mu_vs_Ib` prints the text above and writes the figures
# (`figures/heatmap.png` for a grid); `--html` adds the offline HTML report.

# %%
paths = study_figures("runs/mu_vs_Ib")
print([p.name for p in paths])
fig, ax = plt.subplots(figsize=(6, 4.5))
ax.imshow(Image.open(paths[0]))
ax.axis("off")
