"""Matplotlib setup shared by the figure modules: headless Agg backend."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=False)

import matplotlib.pyplot as plt

from pvfc.io.atomic import atomic_path


def new_figure(nrows: int = 1, ncols: int = 1, **kw):
    kw.setdefault("figsize", (6.4 * ncols, 4.0 * nrows))
    kw.setdefault("constrained_layout", True)
    return plt.subplots(nrows, ncols, **kw)


def save(fig, path) -> None:
    """Save atomically (temporary name, then rename) and close."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)
