"""What ``remnant identify`` prints and draws for an :class:`~.api.IdentificationResult`."""

from __future__ import annotations

import os

import numpy as np


def lam_units(res) -> str:
    """The units of the prior (or ridge) weight ``lam`` of a result, as ``remnant identify`` prints them."""
    if res.method == "auto" and res.prior == "baseline":
        return "dimensionless (weights in nm, residuals in nm; the authors' ridge)"
    if res.method == "auto":
        return "dimensionless (outputs in loop spans, inputs in half-ranges)"
    if res.method == "smooth":
        return "V^4 (the grad prior on the density in nm/V^2, against residuals in nm^2)"
    if res.method == "ridge":
        return "dimensionless (weights in nm, residuals in nm)"
    return ""


def _setting(res) -> str:
    s = f"{res.method}"
    lam = ""
    if res.lam is not None:
        units = lam_units(res)
        lam = f"lam {res.lam:.3g}" + (f" {units.split(' (')[0]}" if units and not units.startswith("dim") else "")
    if res.prior == "baseline":
        s += f" (the authors' ridge on relays at the cell centres, {lam})"
    elif res.prior and res.stack and (len(res.stack) > 1 or res.prior not in res.stack):
        from .api import CELL_RIDGE

        parts = [f"{a:.2g} x " + ("the authors' ridge on the cells (lam 0.1)" if m == CELL_RIDGE
                                  else f"the {m} prior fit (lam {ml:.3g})") for m, (ml, a) in res.stack.items()]
        s += " (stack: " + " + ".join(parts) + ")"
    elif res.prior and res.blend is not None and res.blend < 1.0:
        s += (f" ({res.blend:g} x the {res.prior} prior fit" + (f" ({lam})" if lam else "")
              + f" + {1.0 - res.blend:g} x the authors' ridge on the cells (lam 0.1))")
    elif res.prior:
        s += f" ({res.prior} prior" + (f", {lam})" if lam else ")")
    elif lam:
        s += f" ({lam})"
    return s


def text(res, out_path=None, plot_path=None) -> list:
    """Lines of the text report: the setting, the fit, the held-out uncertainty, every loop, notes."""
    m = res.material
    cond = f"{res.condition:.3g}" if np.isfinite(res.condition) else "inf"
    lines = [
        f"{_setting(res)}, {res.levels} levels (cells of {m.du:.4g} V) on [{m.u_min:g}, {m.u_max:g}] V; "
        f"total relay weight {m.total_weight:.4g} nm",
        f"fit of the {len(res.loops)} loop(s): RMS {res.rms:.3g} nm = {res.rms_pct:.2f} % of span {res.span:.4g} nm",
    ]
    if res.lam is not None and lam_units(res):
        lines.append(f"lam is the prior's weight against the fit residual; units: {lam_units(res)}")
    v = res.validation
    if v:
        sd = f", sd {v['sd_pct']:.2f} %" if np.isfinite(v["sd_pct"]) else ""
        lines.append(f"held-out error ({v['kind']}, {v['n_folds']} fold(s)): mean RMS {v['mean_rms_nm']:.3g} nm = "
                     f"{v['mean_pct']:.2f} % of span{sd}, range {v['min_pct']:.2f} .. {v['max_pct']:.2f} %")
        for f in v["folds"]:
            lines.append(f"  held out {os.path.basename(f['held_out'])}: RMS {f['rms_nm']:.3g} nm = "
                         f"{f['rms_pct']:.2f} % of {f['span_nm']:.4g} nm")
    lines.append(f"design: the loops fix {res.rank} combinations of the {res.unknowns} merged unknowns (groups "
                 f"of cells they cannot tell apart); the prior sets the rest; condition number {cond} "
                 f"(dimensionless)")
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
