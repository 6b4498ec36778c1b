"""Matplotlib setup shared by the figure modules: headless Agg backend."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=False)

import matplotlib.pyplot as plt

from pvfc.safeio.atomic import atomic_path


def new_figure(nrows: int = 1, ncols: int = 1, **kw):
    """``plt.subplots`` with the package's defaults (6.4 × 4.0 in per panel, constrained).

    Parameters
    ----------
    nrows, ncols : int
        Grid of axes.
    **kw
        Passed to ``plt.subplots``; ``figsize`` and ``constrained_layout`` override
        the defaults.

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : matplotlib.axes.Axes or array of Axes
    """
    kw.setdefault("figsize", (6.4 * ncols, 4.0 * nrows))
    kw.setdefault("constrained_layout", True)
    return plt.subplots(nrows, ncols, **kw)


def save(fig, path) -> None:
    """Save atomically (temporary name, then rename) and close.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (closed afterwards).
    path : str or path-like
        Target file; its suffix picks the format (``.png``, ``.pdf``, ``.svg``…),
        written at 120 dpi, its texts plain (:func:`plain_text`).
    """
    plain_text(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)


def plain_text(fig) -> None:
    """Every text of ``fig`` drawn as written, never as mathtext: titles and legends
    hold user strings (a scenario named ``$x^{$`` is not a formula, and a ``$`` in a
    name must not stop the figures); pvfc's own labels use no mathtext.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure, complete.
    """
    from matplotlib.text import Text

    for t in fig.findobj(Text):
        t.set_parse_math(False)
