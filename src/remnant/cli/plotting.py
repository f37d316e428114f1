"""Figures the command line writes (matplotlib, Agg): the identification fit."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_identification"]


def plot_identification(res, method: str, levels: int, plot_path) -> None:
    """Measured loops and their fits (``remnant identify --plot``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for k, lf in enumerate(res.loops):
        c = f"C{k}"
        ax.plot(lf.u, lf.y, ".", ms=2.5, color=c, label=f"{os.path.basename(lf.name)} measured")
        ax.plot(np.append(lf.u, lf.u[:1]), np.append(lf.fitted, lf.fitted[:1]), "-", lw=1, color=c,
                label=f"fit, RMS {lf.rms_pct:.2f}% of span")
    ax.set_xlabel("input (V)")
    ax.set_ylabel("output (nm)")
    ax.set_title(f"{method}, {levels} levels: RMS {res.rms_pct:.2f}% of span")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(plot_path, dpi=110)
    plt.close(fig)
