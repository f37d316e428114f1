"""Planning a run: reset the mirror, solve the per-channel remnant targets, fix the law's constants."""

from __future__ import annotations

import numpy as np

from ..control.laws import APPROACH
from ..errors import InputError
from ..mirror.arrayfile import ArraySpec
from ..mirror.model import Mirror, controller_model, initial_bank, initial_interface, remnant_curve
from ..mirror.targets import parse_target, rms, solve_remnants
from ..preisach import ActuatorBank
from ..preisach.theory import check_conditions, sector_bounds
from .state import Plan

__all__ = ["REACH_MARGIN", "REACH_LOSS_LIMIT", "first_amplitudes", "plan_run", "sensor_params", "reach_loss",
           "largest_reachable_scale"]

REACH_MARGIN = 0.02  # targets stay this fraction of the remnant range inside [gamma_min, gamma_max]
#: the controller trusts slopes up to this fraction steeper than its model's sector bound (the plant's
#: per-actuator gain spread is unknown to it)
SPREAD_ALLOWANCE = 0.1
#: a channel enters the fit over the pupil if at least this share of its influence's energy falls on it
PUPIL_SHARE = 1e-3
#: a surface target is refused up front (unless clamped on purpose) when the reach bounds take away more
#: than this share of the shape the actuator grid can make (:func:`reach_loss`)
REACH_LOSS_LIMIT = 0.5


def reach_loss(target_rms: float, fit_rms: float, bounded_rms: float) -> float:
    """The share of the grid-reachable shape that the channels' reach bounds take away (0 .. 1).

    With ``F`` the unbounded least-squares surface (free piston), ``B`` the bounded one and ``T``
    the target, ``T - F`` is orthogonal to every surface the grid can make, so
    ``|T - B|^2 = |T - F|^2 + |F - B|^2`` and the loss is ``|F - B| / |F - mean F|`` =
    ``sqrt(bounded^2 - fit^2) / sqrt(target^2 - fit^2)`` in RMS over the pixels (``target`` piston-free).
    0: every channel follows the target; 1: nothing of it is left.
    """
    shape = target_rms ** 2 - fit_rms ** 2
    if not shape > 0.0:
        return 0.0
    return float(min(1.0, np.sqrt(max(bounded_rms ** 2 - fit_rms ** 2, 0.0) / shape)))


def _loss_at(A, surface, lo, hi, labels, scale: float) -> float:
    sol = solve_remnants(A, scale * surface, lo, hi, labels=labels)
    t = scale * surface
    return reach_loss(rms(t - t.mean()), sol.fit_rms_nm, sol.bounded_rms_nm)


def largest_reachable_scale(A, surface, lo, hi, labels=None, limit: float = REACH_LOSS_LIMIT,
                            rel: float = 0.01) -> float:
    """The largest factor ``s`` with ``reach_loss`` of ``s * surface`` at most ``limit`` (to ``rel``).

    The loss grows with ``s`` (the reachable surfaces scaled by ``1/s`` shrink about the flat
    surface when every channel can hold a common remnant): the answer is bracketed by halving
    from 1, then bisected in ``log s``, a bounded least-squares solve per step.
    """
    hi_s = 1.0
    lo_s = 0.5
    while _loss_at(A, surface, lo, hi, labels, lo_s) > limit:
        hi_s, lo_s = lo_s, lo_s / 16.0
        if lo_s < 1e-30:
            return 0.0
    while hi_s / lo_s > 1.0 + rel:
        mid = float(np.sqrt(lo_s * hi_s))
        if _loss_at(A, surface, lo, hi, labels, mid) > limit:
            hi_s = mid
        else:
            lo_s = mid
    return lo_s


def _scaled_spec(spec: str, scale: float) -> str:
    """``Z4=100,Z7=-30`` scaled (``Z4=42,Z7=-12.6``); other targets as ``scale x (spec)``."""
    terms = [t.strip() for t in spec.split(",") if t.strip()]
    try:
        parts = [(k.strip(), float(v)) for k, v in (t.split("=", 1) for t in terms)]
    except ValueError:
        parts = None
    if parts and all(k.upper().startswith("Z") for k, _ in parts):
        return ",".join(f"{k}={scale * v:.3g}" for k, v in parts)
    return f"{scale:.3g} x ({spec})"


def plan_run(mirror: Mirror, target_spec: str, clamp_target: bool = True,
             progress=None, blocks_solver=None) -> tuple[Plan, ActuatorBank]:
    """Reset the mirror and decide the per-channel remnant targets.

    The reset is one saturating pulse to ``alpha2`` on every channel at once:
    whatever came before, every relay of ``Q = [0, alpha2] x [beta2, 0]`` is
    then +1 and the interface meets the conditions of Prop. 3.3 (the paper's
    remark), so the remnant starts at ``gamma_max`` and pulses in
    ``[beta2, alpha2]`` reach every value down to ``gamma_min``. Returns the
    plan and the bank in its reset state. ``blocks_solver`` replaces the threaded
    block least squares (see :func:`remnant.mirror.targets.solve_remnants`; a Dask
    run passes its tasks' version).
    """
    lo, hi = mirror.clamp
    N = mirror.channels
    bank = initial_bank(mirror)  # controller.initial: the reset pulse, or the array's I0
    if mirror.dead.any():  # a stuck actuator keeps its reset remnant whatever it is sent
        stuck = bank.output
        bank.gain[mirror.dead] = 0.0
        bank.offset[mirror.dead] = stuck[mirror.dead]
    # the plant's nominal remnant curve from the initial state (gain 1); after the reset: flat for w >= 0.
    # Each channel's reachable range is a calibration (its two end pulses), so it is the plant's.
    _, plant_g = remnant_curve(mirror)
    g_lo, g_hi = float(plant_g.min()), float(plant_g.max())
    # the remnant curve flattens at its ends (near beta2 almost nothing is left to switch),
    # where a fixed gain crawls: aim a small margin inside them
    margin = REACH_MARGIN * (g_hi - g_lo)
    reachable = np.stack([mirror.gain * (g_lo + margin), mirror.gain * (g_hi - margin)], axis=1)
    # the controller's model (controller.model, model_gain): its curve gives the first guesses, its
    # sector bounds the slopes; the plant's gain spread is unknown to it (SPREAD_ALLOWANCE)
    model, model_gain = controller_model(mirror)
    curve_w, curve_g = remnant_curve(mirror, model)
    curve_g = curve_g * model_gain
    report = check_conditions(model, initial_interface(mirror), hi, lo)
    sign = report.sign if report.sign else (1 if curve_g[-1] >= curve_g[0] else -1)
    bounds = sector_bounds(model, alpha2=hi, beta2=lo)
    slope_max = max(abs(bounds.gamma2_plus), abs(bounds.gamma1_minus), abs(bounds.gamma1_plus),
                    abs(bounds.gamma2_minus)) * model_gain * (1.0 + SPREAD_ALLOWANCE)
    lam_spec = mirror.spec.controller["lambda"]
    lam = 1.0 / slope_max if lam_spec == "auto" else float(lam_spec)
    target = parse_target(target_spec, mirror.grid, N)
    solution = None
    excluded = mirror.excluded
    if target.surface is not None:
        # channels the controller cannot set keep their reset remnant: re-solve without them
        fixed = bank.output
        pupil = mirror.grid.in_pupil  # the fit is over the optical pupil only
        A = mirror.influence if mirror.grid.pupil is None else mirror.influence[pupil]
        # a channel that hardly reaches the pupil (less than PUPIL_SHARE of its influence's energy) does
        # not enter the fit, which it would only make ill-conditioned: it aims just inside its reset end
        # (and its surface on the pupil is accounted for)
        full = np.asarray(mirror.influence.multiply(mirror.influence).sum(axis=0)).ravel()
        sq = full if mirror.grid.pupil is None else np.asarray(A.multiply(A).sum(axis=0)).ravel()
        seen = sq > PUPIL_SHARE * full
        outside = ~seen & ~excluded
        fixed = np.where(outside, reachable[:, 1], fixed)
        excluded = excluded | outside
        ok = ~excluded
        rest = target.surface[pupil] - (A[:, excluded] @ fixed[excluded] if excluded.any() else 0.0)
        solution = solve_remnants(A[:, ok] if excluded.any() else A, rest, reachable[ok, 0], reachable[ok, 1],
                                  labels=mirror.layout.segment_of[ok], progress=progress,
                                  blocks_solver=blocks_solver)
        gd = fixed.copy()
        gd[ok] = solution.remnant
        unreachable = np.zeros(N, dtype=bool)
        unreachable[ok] = solution.at_bound
        tsurf = target.surface
        t_pupil = target.surface[pupil]
        t_rms = rms(t_pupil - t_pupil.mean())
        loss = reach_loss(t_rms, solution.fit_rms_nm, solution.bounded_rms_nm)
        if loss > REACH_LOSS_LIMIT and not clamp_target:
            s = largest_reachable_scale(A[:, ok] if excluded.any() else A, rest, reachable[ok, 0], reachable[ok, 1],
                                        labels=mirror.layout.segment_of[ok])
            raise InputError(f"target {target.spec} is beyond the mirror's reach: the channels' reach bounds take "
                             f"{100 * loss:.1f} % of its shape away ({int(unreachable.sum())} of {N} channels "
                             f"clamped); the largest target of this shape within the {100 * REACH_LOSS_LIMIT:.0f} % "
                             f"rule is about {_scaled_spec(target.spec, s)} (pass --clamp to run it anyway)")
    else:
        gd = target.remnant.copy()
        unreachable = ((gd < reachable[:, 0]) | (gd > reachable[:, 1])) & ~excluded
        if unreachable.any() and not clamp_target:
            c = int(np.flatnonzero(unreachable)[0])
            raise InputError(f"target remnant of channel {c} ({gd[c]:.2f} nm) is outside its reachable range "
                             f"[{reachable[c, 0]:.2f}, {reachable[c, 1]:.2f}] nm; pass --clamp to clamp "
                             f"({int(unreachable.sum())} channels out of reach)")
        gd = np.clip(gd, reachable[:, 0], reachable[:, 1])
        tsurf = None
    return Plan(target=target, target_surface=tsurf, remnant_target=np.ascontiguousarray(gd, dtype=np.float64),
                reachable=reachable, solution=solution, unreachable=unreachable, curve_w=curve_w,
                curve_gamma=curve_g, lam=lam, slope_max=slope_max, sign=int(sign)), bank


def sensor_params(spec: ArraySpec) -> np.ndarray:
    """The sensor as the kernel takes it: ``[noise_nm, dropout, outliers, outlier_nm, readings]``."""
    se = spec.sensor
    return np.array([se["noise_nm"], se["dropout"], se["outliers"], se["outlier_nm"], se["readings"]], dtype=float)


def first_amplitudes(mirror: Mirror, remnant_target: np.ndarray, curve_w: np.ndarray,
                     curve_gamma: np.ndarray) -> np.ndarray:
    """The first pulse amplitude ``w_0`` of every channel: the controller's choice ``controller.first``.

    ``"w0"``: ``controller.w0`` volts on every channel, as in the paper (500 V).
    ``"model"``: invert the controller's model of the remnant curve,
    ``w_0 = gamma^{-1}(gamma_d)`` on ``(curve_w, curve_gamma)`` (:func:`remnant_curve`).
    That model is :func:`~remnant.mirror.model.controller_model`: ``controller.model`` (default the
    plant's nominal material) times ``controller.model_gain``, without the plant's per-actuator
    gains, sensor noise and crosstalk. With
    ``controller.reversal = "reset"`` (approach from the reset side only) the
    first pulse stops short by ``APPROACH`` (10 %) of its travel from the reset
    remnant, ``gamma^{-1}(gamma_d + APPROACH (gamma(0) - gamma_d))``: a channel whose
    gain is off by less than that stays on the reset side of its target, where
    the next, deeper pulse corrects it, instead of overshooting into a reset.
    """
    c = mirror.spec.controller
    target = np.asarray(remnant_target, dtype=np.float64)
    if c["first"] == "w0":
        return np.full(target.shape, float(c["w0"]))
    if c["reversal"] in ("reset", "rise"):  # one-sided: stop short, from above or from below
        target = target + APPROACH * (np.interp(0.0, curve_w, curve_gamma) - target)
    order = np.argsort(curve_gamma)
    return np.interp(target, curve_gamma[order], curve_w[order])
