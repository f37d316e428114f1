"""The paper's simulation (Sec. V): recursive remnant control of a butterfly PZT actuator.

A run is a plain function over plain data: :func:`run_paper` takes a
:class:`PaperScenario` and returns a :class:`PaperResult`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np

from .control import ControlTrace, RemnantController
from .errors import InputError
from .preisach import ActuatorBank, Interface, Material
from .preisach import materials as _materials
from .preisach.signals import triangle_phase, triangle_train
from .preisach.theory import check_conditions, lambda_bound, remnant_range, sector_bounds

#: The paper's Fig. 3, digitised pulse by pulse from the authors' published image (see
#: ``NOTES-paper.md``), index k = 0..20. ``FIG3_E[0]`` is the error of ``I0`` before any pulse;
#: ``FIG3_E[k]`` (k >= 1) is the error after pulse k - 1; ``FIG3_W[k]`` is the amplitude of pulse
#: k, ``w_{k+1} = w_k - lambda e_{k+1}``. For k = 16..20 the figure gives only the band 1132..1147 V,
#: so ``FIG3_W_LO`` and ``FIG3_W_HI`` bound it (they are equal elsewhere).
FIG3_E = np.array([-403.0, -376, -362, -341, -292, -230, -181, -132, -90, -77, -49, -42, -28, -28, -21, -21,
                   -7, -7, -7, -7, -7])
FIG3_W_LO = np.array([500.0, 605, 713, 806, 884, 946, 1008, 1039, 1070, 1085, 1101, 1116, 1116, 1132, 1132, 1132,
                      1132, 1132, 1132, 1132, 1132])
FIG3_W_HI = np.concatenate([FIG3_W_LO[:16], np.full(5, 1147.0)])
#: How close a simulated trace must come to the digitised one (issue 12): |e_k - FIG3_E[k]| <= 25 nm
#: and w_k within 30 V of ``[FIG3_W_LO[k], FIG3_W_HI[k]]``.
FIG3_E_TOL = 25.0
FIG3_W_TOL = 30.0
#: The constants the paper prints for its material (Sec. V), with the 5 % tolerance we hold them to:
#: ``Gamma_2+^Q``, ``Gamma_1-^Q`` (Prop. 3.3), ``gamma_max``, ``gamma_min`` (Lemma 4.1).
PAPER_CONSTANTS = {"gamma_2plus": 6.83, "gamma_1minus": 5.50, "gamma_max": 433.83, "gamma_min": -141.96}
PAPER_CONSTANTS_RTOL = 0.05


def fig3_amplitudes(w: np.ndarray, error: np.ndarray, lam: float) -> np.ndarray:
    """``w_0 .. w_K`` of a run with ``K`` pulses: the applied ``w`` and the next one, ``w_K = w_{K-1} - lambda e_K``."""
    w = np.asarray(w, dtype=float)
    return np.concatenate([w, [w[-1] - lam * float(error[len(w)])]])


def fig3_misfit(w: np.ndarray, error: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Signed misfits of a 20-pulse trace against :data:`FIG3_E` and the ``FIG3_W`` bands, k = 0..20.

    Returns ``(de, dw)``: ``de[k] = e_k - FIG3_E[k]`` (nm) and ``dw[k]`` the distance of ``w_k`` from
    ``[FIG3_W_LO[k], FIG3_W_HI[k]]`` (V, signed, 0 inside).
    """
    e = np.asarray(error, dtype=float)[: FIG3_E.size]
    wk = fig3_amplitudes(w, error, lam)[: FIG3_E.size]
    if e.size != FIG3_E.size or wk.size != FIG3_E.size:
        raise InputError(f"a Fig. 3 comparison needs at least {FIG3_E.size - 1} pulses")
    dw = np.where(wk < FIG3_W_LO, wk - FIG3_W_LO, np.where(wk > FIG3_W_HI, wk - FIG3_W_HI, 0.0))
    return e - FIG3_E, dw


@dataclass(frozen=True)
class PaperScenario:
    """The scenario of the paper's Fig. 3, with the values it used as defaults.

    Attributes
    ----------
    lam : float or "auto"
        Gain ``lambda`` (0.28); ``"auto"`` takes ``1 / max(Gamma2+^Q, Gamma1-^Q)``.
    target : float
        Desired remnant ``gamma_d`` in nm (250).
    w0 : float
        First amplitude ``w_0`` in V (500).
    pulses : int
        Pulses in the train (20); the input is then held at zero.
    rule : {"fixed", "secant"}
    tau : float
        Pulse length in s (1).
    samples_per_pulse : int
        Samples of each pulse in the u(t), y(t) traces (the engine itself
        needs only the turning points).
    hold : int
        Pulse lengths of zero input shown after the train.
    material : str
        ``"paper"`` (the calibrated butterfly of the paper), ``"pnzt"`` (identified
        from the measured loops; its own I0, Q and defaults, see ``SETUPS``), or the path of
        a material file (``.npz``, :meth:`Material.save`, ``remnant identify --out``), run with
        the paper's I0 and Q and lambda ``"auto"`` (``FILE_SETUP``).
    """

    lam: float | str = 0.28
    target: float = 250.0
    w0: float = 500.0
    pulses: int = 20
    rule: str = "fixed"
    tau: float = 1.0
    samples_per_pulse: int = 100
    hold: int = 4
    material: str = "paper"


@dataclass(frozen=True)
class PaperResult:
    """What the paper's simulation gives.

    Attributes
    ----------
    scenario : PaperScenario
    material : Material
    gamma_2plus, gamma_1minus : float
        ``Gamma2+^Q`` and ``Gamma1-^Q`` of the material on Q.
    gamma_min, gamma_max : float
        Reachable remnants from ``I0`` (Lemma 4.1).
    lam, lambda_bound : float
        The gain used and the bound ``2 / max(Gamma^Q)`` of Prop. 4.2.
    gamma_d : float
        The target used (clamped into the reachable range when needed).
    trace : ControlTrace
        One channel: ``trace.remnant[0, 0]`` is gamma(I0), ``trace.w[0, k]``
        produced ``trace.remnant[0, k + 1]``.
    t, u, y : ndarray, shape (samples,)
        Sampled time (s), input (V) and output (nm) of the run.
    warnings : list of str
        Unreachable target, gain at or above the bound, failed conditions.
    """

    scenario: PaperScenario
    material: Material
    gamma_2plus: float
    gamma_1minus: float
    gamma_min: float
    gamma_max: float
    lam: float
    lambda_bound: float
    gamma_d: float
    trace: ControlTrace
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    warnings: list = field(default_factory=list)

    @property
    def remnant(self) -> np.ndarray:
        """``remnant[0]`` of I0, then one per pulse, shape (pulses + 1,)."""
        return self.trace.remnant[0]

    @property
    def error(self) -> np.ndarray:
        return self.trace.error[0]

    @property
    def w(self) -> np.ndarray:
        """Amplitudes ``w_k``; ``w[k]`` produced ``remnant[k + 1]``, shape (pulses,)."""
        return self.trace.w[0]

    def pulses_to(self, tol: float) -> int:
        """Pulses until ``|e_k| <= tol`` first holds (-1 if never)."""
        return int(self.trace.pulses_to(tol)[0])

    def as_json(self) -> dict:
        return {
            "material": self.material.name,
            "gamma_2plus": self.gamma_2plus,
            "gamma_1minus": self.gamma_1minus,
            "gamma_max": self.gamma_max,
            "gamma_min": self.gamma_min,
            "lambda": self.lam,
            "lambda_bound": self.lambda_bound,
            "rule": self.scenario.rule,
            "target": self.scenario.target,
            "gamma_d": self.gamma_d,
            "w0": self.scenario.w0,
            "pulses": self.scenario.pulses,
            "pulses_to_1nm": self.pulses_to(1.0),
            "remnant": self.remnant.tolist(),
            "error": self.error.tolist(),
            "w": self.w.tolist(),
            "warnings": list(self.warnings),
        }


# per material: I0, Q's corners and the scenario values that replace the paper's when not given
SETUPS = {
    # the paper's Sec. V
    "paper": dict(I0=(1400.0, -800.0, 0.0), alpha2=1400.0, beta2=-850.0, lam=0.28, target=250.0, w0=500.0,
                  pulses=20),
    # the PNZT identified from the shared loops (examples/identify_pnzt.py): mu >= 0 only on a thin
    # Q = [0, 1600] x [-200, 0], reachable remnants about [-1104, -950] nm from I0
    "pnzt": dict(I0=(1600.0, -200.0, 0.0), alpha2=1600.0, beta2=-200.0, lam="auto", target=-1026.7, w0=800.0,
                 pulses=100),
}


#: a material file (``remnant identify ... --out m.npz``) runs the paper's I0 and Q with lambda auto
FILE_SETUP = dict(SETUPS["paper"], lam="auto")


def _setup(name: str) -> dict:
    if name in SETUPS:
        return SETUPS[name]
    if str(name).lower().endswith(".npz") or os.path.isfile(str(name)):
        return FILE_SETUP
    raise InputError(f"unknown material {name!r} for the paper scenario; choose one of {', '.join(SETUPS)} or a "
                     f"material file (.npz, from `remnant identify ... --out m.npz`)")


def paper_setup(name: str):
    """Material, I0, alpha2 and beta2 of a scenario material: ``"paper"``, ``"pnzt"``, or a material file.

    A material file (:meth:`Material.save`, e.g. from ``remnant identify``) runs with the paper's
    I0 ``[1400, -800, 0]`` and ``Q = [0, 1400] x [-850, 0]`` (:data:`FILE_SETUP`); its input range
    must hold them.
    """
    st = _setup(name)
    material = _materials.named(name, what="--material")
    if name not in SETUPS:
        need_lo, need_hi = min(st["beta2"], *st["I0"]), max(st["alpha2"], *st["I0"])
        if material.u_min > need_lo or material.u_max < need_hi:
            raise InputError(f"material file {name} covers inputs [{material.u_min:g}, {material.u_max:g}] V; the "
                             f"paper's scenario needs [{need_lo:g}, {need_hi:g}] V (its I0 and Q): identify it "
                             f"over a range that holds them")
    return material, Interface(list(st["I0"])), st["alpha2"], st["beta2"]


def scenario_for(material: str, **overrides) -> PaperScenario:
    """The scenario for a material: its defaults (the paper's for ``"paper"``; for a material file
    the paper's with lambda ``"auto"``), then ``overrides``."""
    st = _setup(material)
    base = PaperScenario(material=material, lam=st["lam"], target=st["target"], w0=st["w0"], pulses=st["pulses"])
    return with_overrides(base, **overrides)


def sampled_train(w: np.ndarray, samples_per_pulse: int, hold: int, tau: float):
    """Time and input samples of the pulse train ``sum_k w_k v_k(t)`` (paper Eq. 4), then zeros.

    Each pulse has its peak on a sample and ends exactly at zero.
    """
    per = triangle_phase(samples_per_pulse).size
    u = np.concatenate([[0.0], triangle_train(w[None, :], samples_per_pulse)[0], np.zeros(hold * per)])
    t = np.arange(u.size) * (tau / per)
    return t, u


def run_paper(scenario: PaperScenario = PaperScenario()) -> PaperResult:
    """Run the paper's recursive remnant control scenario; see :class:`PaperScenario`."""
    sc = scenario
    if int(sc.pulses) != sc.pulses or sc.pulses < 1:
        raise InputError(f"pulses must be a positive integer, got {sc.pulses}")
    for name in ("target", "w0", "tau"):
        if not np.isfinite(getattr(sc, name)):
            raise InputError(f"{name} must be finite, got {getattr(sc, name)}")
    if not sc.tau > 0:
        raise InputError(f"tau must be positive, got {sc.tau}")
    material, I0, alpha2, beta2 = paper_setup(sc.material)
    warnings = []
    report = check_conditions(material, I0, alpha2, beta2)
    if not report.ok:
        warnings.extend(f"condition of Prop. 3.3 fails: {f}" for f in report.failures)
    sign = report.sign if report.sign != 0 else 1
    bounds = sector_bounds(material, alpha2=alpha2, beta2=beta2)
    lam_bound = lambda_bound(bounds)
    slope_max = max(abs(bounds.gamma2_plus), abs(bounds.gamma1_minus))
    rr = remnant_range(material, I0, alpha2, beta2)
    gd = float(sc.target)
    if not rr.gamma_min <= gd <= rr.gamma_max:
        clamped = float(np.clip(gd, rr.gamma_min, rr.gamma_max))
        warnings.append(f"target {gd:g} nm is unreachable from I0 (range [{rr.gamma_min:.2f}, "
                        f"{rr.gamma_max:.2f}] nm): clamped to {clamped:.2f}")
        gd = clamped
    if sc.lam == "auto":
        lam = 1.0 / slope_max
    else:
        lam = float(sc.lam)
        if not (np.isfinite(lam) and lam > 0):
            raise InputError(f"lambda must be a positive number or 'auto', got {sc.lam!r}")
    # the fixed gain is the paper's law as written; the secant (ours) may overshoot, and then
    # comes back across the dead zone of Prop. 3.1 from its edge
    reversal = "paper" if sc.rule == "fixed" else "edge"
    ctrl = RemnantController(alpha2=alpha2, beta2=beta2, lam=lam, lambda_bound=lam_bound, rule=sc.rule,
                             tol=-np.inf, max_pulses=int(sc.pulses), sign=sign, slope_max=slope_max,
                             reversal=reversal)
    if ctrl.gain_warning:
        warnings.append(ctrl.gain_warning)
    bank = ActuatorBank(material, 1, initial=I0)
    trace = ctrl.run(bank, gd, sc.w0)
    # the sampled u(t), y(t) of the same run, from the same I0
    t, u = sampled_train(trace.w[0], sc.samples_per_pulse, sc.hold, sc.tau)
    y = ActuatorBank(material, 1, initial=I0).apply(u[None, :])[0]
    return PaperResult(scenario=sc, material=material, gamma_2plus=bounds.gamma2_plus,
                       gamma_1minus=bounds.gamma1_minus, gamma_min=rr.gamma_min, gamma_max=rr.gamma_max,
                       lam=lam, lambda_bound=lam_bound, gamma_d=gd, trace=trace, t=t, u=u, y=y,
                       warnings=warnings)


def is_fig3_scenario(sc: PaperScenario) -> bool:
    """True when ``sc`` is the paper's Fig. 3 run (paper material, fixed gain 0.28, w0 = 500 V, gamma_d = 250 nm)."""
    return (sc.material == "paper" and sc.rule == "fixed" and sc.lam == _materials.PAPER_LAMBDA
            and sc.w0 == _materials.PAPER_W0 and sc.target == _materials.PAPER_GAMMA_D)


def plot_paper(result: PaperResult, path) -> None:
    """Write a three-panel figure like the paper's Fig. 3 to ``path`` (PNG).

    For the Fig. 3 scenario (:func:`is_fig3_scenario`) the digitised points of the
    published figure (:data:`FIG3_E`, :data:`FIG3_W_LO`, :data:`FIG3_W_HI`) are drawn
    over the simulated ones, with the tolerances of the fidelity tests as bars.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = result.scenario
    k = np.arange(sc.pulses)
    kk = np.arange(sc.pulses + 1)
    fig3 = is_fig3_scenario(sc)
    pub = dict(fmt="s", mfc="none", mec="k", ecolor="0.55", ms=6, capsize=2, lw=0, elinewidth=1)
    fig, ax = plt.subplots(3, 1, figsize=(8, 8.5), sharex=False)
    ax[0].plot(result.t, result.u, lw=1, color="C0")
    ax[0].plot((k + 0.5) * sc.tau, result.w, "r.", ms=8, label="$w_k$ (simulated)")
    ax[1].plot(result.t, result.y, lw=1, color="C0")
    ax[1].plot(kk * sc.tau, result.remnant, "r.", ms=8, label=r"remnant $\gamma_d + e_k$ (simulated)")
    ax[1].axhline(result.gamma_d, color="k", ls="--", lw=1, label=r"$\gamma_d$")
    ax[2].stem(kk, result.error, basefmt="k-", markerfmt="r.", linefmt="r-", label="$e_k$ (simulated)")
    if fig3:
        m = min(FIG3_E.size, sc.pulses + 1)
        km = np.arange(m)
        mw = min(FIG3_E.size, sc.pulses)
        wmid = 0.5 * (FIG3_W_LO[:mw] + FIG3_W_HI[:mw])
        wbar = 0.5 * (FIG3_W_HI[:mw] - FIG3_W_LO[:mw]) + FIG3_W_TOL
        ax[0].errorbar((np.arange(mw) + 0.5) * sc.tau, wmid, yerr=wbar, label=f"Fig. 3 (digitised, ±{FIG3_W_TOL:g} V)",
                       **pub)
        ax[1].errorbar(km * sc.tau, result.gamma_d + FIG3_E[:m], yerr=FIG3_E_TOL,
                       label=f"Fig. 3 (digitised, ±{FIG3_E_TOL:g} nm)", **pub)
        ax[2].errorbar(km, FIG3_E[:m], yerr=FIG3_E_TOL, label=f"Fig. 3 (digitised, ±{FIG3_E_TOL:g} nm)", **pub)
    ax[0].set_ylabel("input u(t) [V]")
    ax[1].set_ylabel("output y(t) [nm]")
    ax[2].set_ylabel("$e_k$ [nm]")
    ax[2].set_xlabel("k  ($e_0$: error of $I_0$; $e_k$: after pulse $k-1$)")
    for a in ax[:2]:
        a.set_xlabel("t [s]  (pulse k on [k, k + 1) s)")
    for a in ax:
        a.legend(loc="lower right", fontsize=8)
        a.grid(alpha=0.3)
    title = (f"Recursive remnant control, {result.material.name}: lambda = {result.lam:.3g}, rule = {sc.rule}, "
             f"w0 = {sc.w0:g} V")
    if fig3:
        de, dw = fig3_misfit(result.w, result.error, result.lam) if sc.pulses >= FIG3_E.size - 1 else (None, None)
        if de is not None:
            title += f"\nagainst Fig. 3: max |e_k - e_k(fig)| = {np.abs(de).max():.1f} nm, " \
                     f"max w_k misfit = {np.abs(dw).max():.1f} V (k = 0..20)"
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def with_overrides(scenario: PaperScenario, **kw) -> PaperScenario:
    """The scenario with the given fields replaced (``None`` values are ignored)."""
    return replace(scenario, **{k: v for k, v in kw.items() if v is not None})


__all__ = ["PaperScenario", "PaperResult", "run_paper", "plot_paper", "sampled_train", "with_overrides",
           "is_fig3_scenario", "fig3_misfit", "fig3_amplitudes", "FIG3_E", "FIG3_W_LO", "FIG3_W_HI", "FIG3_E_TOL",
           "FIG3_W_TOL", "PAPER_CONSTANTS", "PAPER_CONSTANTS_RTOL"]
