"""Figures of a general PVFC run."""

from __future__ import annotations

import numpy as np

from pvfc.viz.style import new_figure, save


def plot_pvfc_result(result, path=None):
    """Configuration, energy and the convergence angle α of a :class:`PVFCResult`.

    Three panels against time: ``q``; the passivity residual ``H − H(0) − ∫F_eᵀq̇ dt``
    (J, zero by eq. 4); ``α`` on a log scale (rad, MODEL.md P4).

    Parameters
    ----------
    result : PVFCResult
        The run of :func:`pvfc.core.simulate`.
    path : str or path-like, optional
        Also save the figure there.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes = new_figure(3, 1, figsize=(7, 8), sharex=True)
    axes[0].plot(result.t, result.q)
    axes[0].set_ylabel("q")
    axes[1].plot(result.t, result.energy - result.energy[0] - result.external_work)
    axes[1].set_ylabel("H − H(0) − ∫F·q̇ (J)")
    axes[2].semilogy(result.t, np.maximum(result.alpha, 1e-16))
    axes[2].set_ylabel("α (rad)")
    axes[2].set_xlabel("t (s)")
    if path is not None:
        save(fig, path)
    return fig
