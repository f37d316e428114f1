"""What ``remnant identify`` prints and draws for an :class:`~.api.IdentificationResult`."""

from __future__ import annotations

import os

import numpy as np


def _setting(res) -> str:
    s = f"{res.method}"
    if res.prior:
        s += f" ({res.prior} prior"
        s += f", lam {res.lam:.3g})" if res.lam is not None else ")"
    elif res.lam is not None:
        s += f" (lam {res.lam:.3g})"
    return s


def text(res, out_path=None, plot_path=None) -> list:
    """Lines of the text report: the setting, the fit, the held-out uncertainty, every loop, notes."""
    m = res.material
    cond = f"{res.condition:.3g}" if np.isfinite(res.condition) else "inf"
    lines = [
        f"{_setting(res)}, {res.levels} levels on [{m.u_min:g}, {m.u_max:g}] V",
        f"fit of the {len(res.loops)} loop(s): RMS {res.rms:.3g} nm = {res.rms_pct:.2f} % of span {res.span:.4g} nm",
    ]
    v = res.validation
    if v:
        sd = f", sd {v['sd_pct']:.2f} %" if np.isfinite(v["sd_pct"]) else ""
        lines.append(f"held-out error ({v['kind']}, {v['n_folds']} fold(s)): mean RMS {v['mean_rms_nm']:.3g} nm = "
                     f"{v['mean_pct']:.2f} % of span{sd}, range {v['min_pct']:.2f} .. {v['max_pct']:.2f} %")
        for f in v["folds"]:
            lines.append(f"  held out {os.path.basename(f['held_out'])}: RMS {f['rms_nm']:.3g} nm = "
                         f"{f['rms_pct']:.2f} % of {f['span_nm']:.4g} nm")
    lines.append(f"design: rank {res.rank} of {res.unknowns} merged unknowns (the prior sets the rest), "
                 f"condition {cond}")
    for lf in res.loops:
        lines.append(f"  fit {lf.name}: RMS {lf.rms:.3g} nm = {lf.rms_pct:.2f} % of {lf.span:.4g} nm, "
                     f"offset {lf.offset:.4g} nm")
    for note in res.notes:
        lines.append(f"note: {note}")
    if out_path:
        lines.append(f"material written to {out_path}" + (f", figure to {plot_path}" if plot_path else ""))
    return lines


def plot(res, path) -> None:
    """PNG of measured vs fitted loops."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for k, lf in enumerate(res.loops):
        c = f"C{k}"
        ax.plot(lf.u, lf.y, ".", ms=2.5, color=c, label=f"{os.path.basename(lf.name)} measured")
        ax.plot(np.append(lf.u, lf.u[:1]), np.append(lf.fitted, lf.fitted[:1]), "-", lw=1, color=c,
                label=f"fit, RMS {lf.rms_pct:.2f} % of span")
    ax.set_xlabel("input (V)")
    ax.set_ylabel("output (nm)")
    title = f"{_setting(res)}, {res.levels} levels: fit RMS {res.rms_pct:.2f} % of span"
    if res.validation:
        title += f"\nheld out: {res.validation['mean_pct']:.2f} % (mean of {res.validation['n_folds']})"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
