"""The run state, declared once: what a run aims at, its scenario, and the arrays it advances.

* :class:`Plan`: the per-channel targets and the control law's constants, decided before the
  first pulse (one per run; a part of a segmented run gets :meth:`Plan.part`).
* :class:`Scenario`: what the store keeps to rebuild a run (:meth:`Scenario.as_dict`).
* :class:`~remnant.preisach.bank.BankState` (engine state, exported here as ``EngineState``) and
  :class:`~remnant.control.scheduler.SchedulerState`: struct-of-arrays state whose fields declare
  dtype, dims and units (:mod:`remnant.declare`). The store layout (threaded and segmented),
  checkpoints and resume, and the slot kernel's argument packs derive from those declarations.
* :class:`ShapingResult`: the outcome.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from ..control.scheduler import CHANNEL_FIELDS, SchedulerPack, SchedulerState
from ..mirror.arrayfile import WAVEFRONT_KEYS, ArraySpec
from ..mirror.targets import RemnantSolution, Target
from ..preisach.bank import BankPack, BankState

EngineState = BankState

__all__ = ["Plan", "Scenario", "ShapingResult", "EngineState", "BankState", "SchedulerState", "CHANNEL_FIELDS",
           "BankPack", "SchedulerPack", "CONTROLLER_KEYS"]


@dataclass(frozen=True)
class Plan:
    """What the run aims at, decided before the first pulse.

    Attributes
    ----------
    target : Target
    target_surface : ndarray (P,) or None
        Desired surface over the aperture pixels (nm), piston included.
    remnant_target : ndarray, shape (N,)
        Per-channel remnant targets ``gamma_d`` (nm).
    reachable : ndarray, shape (N, 2)
        Per-channel ``[gamma_min, gamma_max]`` from the reset state, each end
        brought in by ``REACH_MARGIN`` of the range (the curve is flat there).
    solution : RemnantSolution or None
        The bounded least-squares fit (for surface targets).
    unreachable : ndarray of bool, shape (N,)
        Channels whose target was clamped to the reachable range.
    curve_w, curve_gamma : ndarray
        The controller's model of the remnant curve ``gamma(w)`` from the initial state, for first guesses.
    lam, slope_max : float
        Gain and the largest sector bound ``max(Gamma2+^Q, Gamma1-^Q)``.
    sign : int
        Sign of mu on Q.
    """

    target: Target
    target_surface: np.ndarray | None
    remnant_target: np.ndarray
    reachable: np.ndarray
    solution: RemnantSolution | None
    unreachable: np.ndarray
    curve_w: np.ndarray
    curve_gamma: np.ndarray
    lam: float
    slope_max: float
    sign: int

    #: the fields indexed by channel (a part of the mirror takes its slice of them)
    PER_CHANNEL = ("remnant_target", "reachable", "unreachable")

    def part(self, c0: int, c1: int) -> Plan:
        """The plan of channels ``c0 .. c1-1`` (a part of a segmented run): per-channel fields sliced,
        the law's constants and the nominal curve shared; no target surface or solution."""
        sl = {k: getattr(self, k)[c0:c1].copy() for k in self.PER_CHANNEL}
        sl["remnant_target"] = np.ascontiguousarray(sl["remnant_target"], dtype=np.float64)
        return Plan(target=None, target_surface=None, solution=None, curve_w=self.curve_w,
                    curve_gamma=self.curve_gamma, lam=float(self.lam), slope_max=float(self.slope_max),
                    sign=int(self.sign), **sl)


#: the scenario keys that override the array's ``[controller]`` table
CONTROLLER_KEYS = ("rule", "policy", "lambda", "tol_nm", "max_pulses", "reversal")


@dataclass(frozen=True)
class Scenario:
    """What a run store keeps to rebuild its run: the target, the seed, the controller, sensor and faults.

    ``as_dict()`` is the JSON-able form stored in the run store's ``scenario`` attribute (the key
    ``lambda`` for :attr:`lam`).
    """

    target: str
    seed: int
    rule: str
    policy: str
    lam: object
    tol_nm: float
    max_pulses: int
    reversal: str
    noise_nm: float
    sensor: dict = field(default_factory=dict)
    faults: dict = field(default_factory=dict)
    array_file: str | None = None

    @classmethod
    def of(cls, spec: ArraySpec, target: str, seed: int) -> Scenario:
        c = spec.controller
        sensor = dict(spec.sensor)
        if sensor["kind"] == "remnant":  # the remnant sensor's scenario stays what it was before the kinds
            for k in WAVEFRONT_KEYS:
                sensor.pop(k)
        return cls(target=target, seed=int(seed), rule=c["rule"], policy=c["policy"], lam=c["lambda"],
                   tol_nm=c["tol_nm"], max_pulses=c["max_pulses"], reversal=c["reversal"],
                   noise_nm=spec.sensor["noise_nm"], sensor=sensor, faults=dict(spec.faults),
                   array_file=str(spec.source.resolve()) if spec.source is not None else None)

    def as_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["lambda"] = d.pop("lam")
        order = ("target", "seed", "rule", "policy", "lambda", "tol_nm", "max_pulses", "reversal", "noise_nm",
                 "sensor", "faults", "array_file")
        return {k: d[k] for k in order}


@dataclass(frozen=True)
class ShapingResult:
    """The outcome of a shaping run.

    Attributes
    ----------
    converged : bool
        Every channel ended within tolerance.
    channels, drivers, slots, pulses : int
        ``pulses`` counts driver pulses (crosstalk pulses are not counted).
    mirror_time_s : float
        ``slots * tau``.
    surface : ndarray, shape (H, W)
        Final surface on the pixel grid (nm, NaN outside the aperture).
    target_surface : ndarray, shape (H, W) or None
    target_rms_nm, residual_rms_nm, residual_pv_nm : float
        Piston-free RMS of the target, and RMS/PV of final minus target surface.
    fit_rms_nm : float
        Fitting error: RMS of the best reachable surface (bounded least squares)
        against the target. No control can do better.
    grid_fit_rms_nm : float
        The actuator grid's fitting error with no bounds on the remnants.
    control_rms_nm : float
        RMS of the final surface against the surface of the remnant targets:
        the part of the residual the control leaves.
    remnant_target, remnant, error : ndarray, shape (N,)
        ``error`` is the true final remnant minus its target.
    pulse_count : ndarray of int, shape (N,)
    status : ndarray of int, shape (N,)
        0 active, 1 converged, 2 out of pulses.
    max_abs_error_nm : float
        Over the healthy channels.
    unreachable : int
        Channels whose targets were clamped into reach.
    energy_j : float
        Total electrical energy (J): ``energy_reset_j + energy_pulses_j + energy_crosstalk_j``.
    energy_reset_j, energy_pulses_j, energy_crosstalk_j : float
        Its breakdown, with ``C`` the electrode capacitance (``pulse.capacitance_nF``): the initial
        state (``C v_k^2`` per turning point ``v_k`` of ``controller.initial`` per channel: the reset
        pulse, or the history I0), the driver pulses (``C w^2`` per pulse), and the charge put on
        electrodes a pulse reached only through crosstalk (``C a^2`` per slot, ``a`` the amplitude
        the electrode felt).
    energy_by_driver : dict
        The same three per driver: ``{"energy_reset_j": (D,), "energy_pulses_j": (D,),
        "energy_crosstalk_j": (D,)}`` (a channel's reset and crosstalk go to its own driver).
    reentries : int
        Times crosstalk pushed a converged channel out of tolerance.
    wall_s : float
    faults : dict
        ``dead`` and ``orphaned`` channel lists, ``failed_drivers``, and how
        many channels were ``rewired``. ``converged`` counts healthy channels only.
    sensor : str
        ``[sensor] kind``. With ``"wavefront"`` the channels' status comes from the reconstructor's
        estimates, and ``converged`` also needs ``surface_converged``.
    surface_max_nm : float
        Max ``|surface - A r_d|`` over the pupil pixels, piston removed: the largest surface error the
        control leaves against the surface its remnant targets give (``control_rms_nm`` is its RMS).
    surface_tol_nm : float
        ``controller.surface_tol`` times the PV of the target surface (of ``A r_d`` for remnant targets).
    surface_converged : bool
        ``surface_max_nm <= surface_tol_nm``.
    estimated_max_abs_error_nm : float
        Max ``|e|`` over the healthy channels as the sensor last reported it (with the wavefront
        sensor: the reconstructor's estimates); ``max_abs_error_nm`` is the true one.
    reconstructor : dict
        The wavefront sensor's reconstructor: ``build_s``, ``nnz``, ``megabytes``, ``leak``,
        ``noise_gain_max`` (empty for the remnant sensor).
    """

    converged: bool
    channels: int
    drivers: int
    slots: int
    pulses: int
    mirror_time_s: float
    surface: np.ndarray
    target_surface: np.ndarray | None
    target_rms_nm: float
    residual_rms_nm: float
    residual_pv_nm: float
    fit_rms_nm: float
    grid_fit_rms_nm: float
    control_rms_nm: float
    remnant_target: np.ndarray
    remnant: np.ndarray
    error: np.ndarray
    pulse_count: np.ndarray
    status: np.ndarray
    max_abs_error_nm: float
    unreachable: int
    energy_j: float
    reentries: int
    wall_s: float
    faults: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    build_s: float = 0.0
    plan_s: float = 0.0
    loop_s: float = 0.0
    energy_reset_j: float = 0.0
    energy_pulses_j: float = 0.0
    energy_crosstalk_j: float = 0.0
    energy_by_driver: dict = field(default_factory=dict)
    sensor: str = "remnant"
    surface_max_nm: float = 0.0
    surface_tol_nm: float = 0.0
    surface_converged: bool = True
    estimated_max_abs_error_nm: float | None = None
    reconstructor: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        return {
            "converged": bool(self.converged), "channels": self.channels, "drivers": self.drivers,
            "slots": self.slots, "pulses": self.pulses, "mirror_time_s": self.mirror_time_s,
            "target_rms_nm": self.target_rms_nm, "residual_rms_nm": self.residual_rms_nm,
            "residual_pv_nm": self.residual_pv_nm, "fit_rms_nm": self.fit_rms_nm,
            "grid_fit_rms_nm": self.grid_fit_rms_nm, "control_rms_nm": self.control_rms_nm,
            "max_abs_error_nm": self.max_abs_error_nm, "unreachable": self.unreachable,
            "energy_j": self.energy_j, "energy_reset_j": self.energy_reset_j,
            "energy_pulses_j": self.energy_pulses_j, "energy_crosstalk_j": self.energy_crosstalk_j,
            "reentries": self.reentries, "wall_s": self.wall_s,
            "build_s": self.build_s, "plan_s": self.plan_s, "loop_s": self.loop_s,
            "faulty_channels": len(self.faults.get("dead", [])) + len(self.faults.get("orphaned", [])),
            "faults": self.faults,
            "notes": list(self.notes),
            "sensor": self.sensor, "surface_max_nm": self.surface_max_nm, "surface_tol_nm": self.surface_tol_nm,
            "surface_converged": bool(self.surface_converged),
            "estimated_max_abs_error_nm": self.estimated_max_abs_error_nm,
            "reconstructor": dict(self.reconstructor),
        }
