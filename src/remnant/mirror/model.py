"""The mirror model built from an array file: actuators, drivers, crosstalk, influence, pixels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..preisach import ActuatorBank, Interface, Material
from ..preisach import materials as _materials
from .arrayfile import ArraySpec
from .geometry import Layout, make_layout
from .influence import gaussian_influence, load_influence, read_matrix
from .membrane import membrane_influence
from .targets import PixelGrid, pixel_grid


@dataclass(frozen=True)
class Mirror:
    """Everything physical about a mirror, as plain arrays.

    Attributes
    ----------
    spec : ArraySpec
    layout : Layout
    material : Material
    gain : ndarray, shape (N,)
        Per-actuator output gain (actuator-to-actuator spread).
    driver_of : ndarray of int, shape (N,)
        Global driver of each channel.
    seg_ch_ptr, seg_ch : ndarray of int
        CSR: the channels of segment ``g`` are ``seg_ch[seg_ch_ptr[g]:seg_ch_ptr[g+1]]``.
    seg_drv_ptr : ndarray of int, shape (G + 1,)
        Drivers of segment ``g`` are ``seg_drv_ptr[g] .. seg_drv_ptr[g+1]-1``.
    drv_ch_ptr, drv_ch : ndarray of int
        CSR: the channels wired to driver ``d``.
    xt_ptr, xt_idx, xt_val : ndarray
        CSR by source: a pulse ``w`` on channel ``j`` puts ``xt_val[k] * w`` on
        channel ``xt_idx[k]`` for ``k`` in ``xt_ptr[j]:xt_ptr[j+1]``.
    c_all : float
        All-to-all crosstalk coefficient within a segment.
    grid : PixelGrid
    influence : scipy.sparse.csr_matrix, shape (P, N)
    clamp : (beta2, alpha2)
        Pulse amplitude limits (V).
    dead : ndarray of bool, shape (N,)
        Stuck actuators (fault injection): they do not respond to pulses.
    orphaned : ndarray of bool, shape (N,)
        Healthy actuators left on a failed driver that could not be rewired.
    failed_drivers : tuple of int
    rewired : int
        Channels moved from failed drivers to the healthy drivers of their segment.
    """

    spec: ArraySpec
    layout: Layout
    material: Material
    gain: np.ndarray
    driver_of: np.ndarray
    seg_ch_ptr: np.ndarray
    seg_ch: np.ndarray
    seg_drv_ptr: np.ndarray
    drv_ch_ptr: np.ndarray
    drv_ch: np.ndarray
    xt_ptr: np.ndarray
    xt_idx: np.ndarray
    xt_val: np.ndarray
    c_all: float
    grid: PixelGrid
    influence: sp.csr_matrix
    clamp: tuple
    dead: np.ndarray
    orphaned: np.ndarray
    failed_drivers: tuple = ()
    rewired: int = 0

    @property
    def excluded(self) -> np.ndarray:
        """Channels the controller cannot set: dead or orphaned, shape (N,)."""
        return self.dead | self.orphaned

    @property
    def channels(self) -> int:
        return self.layout.count

    @property
    def drivers(self) -> int:
        return self.drv_ch_ptr.shape[0] - 1

    @property
    def segments(self) -> int:
        return self.seg_ch_ptr.shape[0] - 1

    def surface(self, remnant: np.ndarray) -> np.ndarray:
        """Surface (P,) in nm over the aperture pixels for per-channel remnants (N,)."""
        return self.influence @ remnant


def material_of(spec: ArraySpec) -> Material:
    """The material an array file names (a library name or a ``.npz`` file)."""
    m = spec.material
    return _materials.named(spec.resolve(m["file"]) if m["file"] else m["name"], what="[material]")


def material_and_gain(spec: ArraySpec, count: int):
    """The array's material (checked against the pulse clamps) and the per-actuator gains (count,)."""
    material = material_of(spec)
    lo, hi = spec.pulse["clamp_V"]
    if lo < material.u_min or hi > material.u_max:
        raise InputError(f"pulse.clamp_V = {[lo, hi]} leaves the material's input range "
                         f"[{material.u_min:g}, {material.u_max:g}] V")
    rng = np.random.default_rng(int(spec.material["seed"]))
    spread = float(spec.material["gain_spread"])
    gain = np.clip(1.0 + spread * rng.standard_normal(count), 0.05, None) if spread else np.ones(count)
    return material, gain


def driver_table(driver_of: np.ndarray, drivers: int) -> tuple[np.ndarray, np.ndarray]:
    """``(drv_ch_ptr, drv_ch)``: the channels of each of ``drivers`` drivers (CSR, channels in order)."""
    counts = np.bincount(driver_of, minlength=drivers)
    drv_ch_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return drv_ch_ptr, np.argsort(driver_of, kind="stable").astype(np.int64)


def wiring_of(layout: Layout, drivers: int, wiring: str):
    """``(driver_of, seg_ch_ptr, seg_ch, seg_drv_ptr, drv_ch_ptr, drv_ch)``: ``drivers`` drivers per segment,
    wired ``"interleaved"`` or in blocks."""
    N = layout.count
    driver_of = np.empty(N, dtype=np.int64)
    seg_ch_ptr = np.zeros(layout.segments + 1, dtype=np.int64)
    for g in range(layout.segments):
        ch = np.flatnonzero(layout.segment_of == g)
        if ch.size < drivers:
            raise InputError(f"drivers.count = {drivers} exceeds the {ch.size} channels of a segment; "
                             "use fewer drivers")
        if wiring == "interleaved":
            local = np.arange(ch.size) % drivers
        else:
            local = (np.arange(ch.size) * drivers) // ch.size
        driver_of[ch] = g * drivers + local
        seg_ch_ptr[g + 1] = seg_ch_ptr[g] + ch.size
    drv_ch_ptr, drv_ch = driver_table(driver_of, layout.segments * drivers)
    seg_ch = np.argsort(layout.segment_of, kind="stable").astype(np.int64)
    seg_drv_ptr = np.arange(layout.segments + 1, dtype=np.int64) * drivers
    return driver_of, seg_ch_ptr, seg_ch, seg_drv_ptr, drv_ch_ptr, drv_ch


def faults_of(spec: ArraySpec, layout: Layout, driver_of: np.ndarray, drivers: int):
    """Dead channels and failed drivers; rewire a failed driver's channels if allowed."""
    f = spec.faults
    N = layout.count
    dead = np.zeros(N, dtype=bool)
    listed = np.asarray(f["dead_channels"], dtype=np.int64)
    if listed.size and listed.max() >= N:
        raise InputError(f"faults.dead_channels: channel {int(listed.max())} is out of range 0..{N - 1}")
    dead[listed] = True
    if f["dead_fraction"]:
        rng = np.random.default_rng(int(f["seed"]))
        k = int(round(f["dead_fraction"] * N))
        dead[rng.choice(N, size=k, replace=False)] = True
    total = layout.segments * drivers
    failed = sorted(set(int(d) for d in f["failed_drivers"]))
    if failed and failed[-1] >= total:
        raise InputError(f"faults.failed_drivers: driver {failed[-1]} is out of range 0..{total - 1}")
    orphaned = np.zeros(N, dtype=bool)
    driver_of = driver_of.copy()
    rewired = 0
    for d in failed:
        g = d // drivers
        healthy = [x for x in range(g * drivers, (g + 1) * drivers) if x not in failed]
        ch = np.flatnonzero(driver_of == d)
        if f["rewire"] and healthy:
            driver_of[ch] = np.asarray(healthy)[np.arange(ch.size) % len(healthy)]
            rewired += ch.size
        else:
            orphaned[ch] = True
    orphaned &= ~dead
    return dead, orphaned, tuple(failed), rewired, driver_of


def crosstalk_of(spec: ArraySpec, layout: Layout):
    """``(xt_ptr, xt_idx, xt_val)``: the crosstalk ``c_ij`` as CSR rows by source channel ``j``."""
    xt = spec.crosstalk
    N = layout.count
    if xt["matrix"]:
        path = spec.resolve(xt["matrix"])
        C = read_matrix(path, "crosstalk.matrix")
        if C.shape != (N, N):
            raise InputError(f"crosstalk.matrix {path} has shape {C.shape}, expected ({N}, {N})")
        C = C.tocsr()
        C.setdiag(0.0)
        C.eliminate_zeros()
        if C.nnz and (not np.all(np.isfinite(C.data)) or np.abs(C.data).max() >= 1):
            raise InputError(f"crosstalk.matrix {path}: coefficients must be finite with |c| < 1")
        C = C.tocoo()
        # segments run in parallel and share nothing: a coupling across them would race
        across = layout.segment_of[C.row] != layout.segment_of[C.col]
        if across.any():
            k = int(np.flatnonzero(across)[0])
            raise InputError(f"crosstalk.matrix {path}: c[{C.row[k]}, {C.col[k]}] couples channels of segments "
                             f"{layout.segment_of[C.row[k]]} and {layout.segment_of[C.col[k]]}; crosstalk must "
                             f"stay inside a segment ({int(across.sum())} such entries)")
    else:
        C = sp.coo_matrix((N, N))
    if xt["neighbour"]:
        rows, cols = layout.neighbours()
        C = (C + sp.coo_matrix((np.full(rows.size, float(xt["neighbour"])), (rows, cols)), shape=(N, N))).tocoo()
    # CSR by source channel j (column of c_ij)
    src = sp.csr_matrix((C.data, (C.col, C.row)), shape=(N, N))
    src.sum_duplicates()
    return src.indptr.astype(np.int64), src.indices.astype(np.int64), src.data.astype(np.float64)


#: the clamped edge's radius over the electrodes' extent by default (the authors' HDM: electrodes
#: within 0.55 of the membrane radius)
CLAMP_OVER_EXTENT = 1.0 / 0.55


def membrane_clamp_radius(positions_mm: np.ndarray, pitch_mm: float, inf: dict) -> float:
    """``influence.clamp_radius_mm``, by default :data:`CLAMP_OVER_EXTENT` times the electrodes' extent."""
    if inf["clamp_radius_mm"] is not None:
        return float(inf["clamp_radius_mm"])
    half = float(inf["fill"]) * pitch_mm / 2
    extent = float(np.max(np.hypot(np.abs(positions_mm[:, 0]) + half, np.abs(positions_mm[:, 1]) + half)))
    return CLAMP_OVER_EXTENT * extent


def build_mirror(spec: ArraySpec) -> Mirror:
    """Build the :class:`Mirror` an array file describes (validated spec in, arrays out)."""
    geo = spec.geometry
    layout = make_layout(geo["layout"], geo["nx"], geo["ny"], geo["pitch_mm"], geo["aperture_radius_mm"],
                         tuple(geo["segments"]))
    material, gain = material_and_gain(spec, layout.count)
    lo, hi = spec.pulse["clamp_V"]
    drivers = int(spec.drivers["count"])
    driver_of, seg_ch_ptr, seg_ch, seg_drv_ptr, drv_ch_ptr, drv_ch = wiring_of(layout, drivers,
                                                                               spec.drivers["wiring"])
    dead, orphaned, failed, rewired, driver_of = faults_of(spec, layout, driver_of, drivers)
    if rewired:
        drv_ch_ptr, drv_ch = driver_table(driver_of, layout.segments * drivers)
    xt_ptr, xt_idx, xt_val = crosstalk_of(spec, layout)
    grid = pixel_grid(layout, float(spec.surface["pixels_per_pitch"]), spec.surface["pupil_radius_mm"])
    inf = spec.influence
    if inf["kind"] == "matrix":
        A = load_influence(spec.resolve(inf["matrix"]), grid.pixels, layout.count)
    elif inf["kind"] == "membrane":
        A = membrane_influence(layout.positions_mm, layout.pitch_mm, grid.x_mm, grid.y_mm, grid.index,
                               float(inf["spring"]), float(inf["drive"]), float(inf["fill"]),
                               membrane_clamp_radius(layout.positions_mm, layout.pitch_mm, inf),
                               inf["window_pitches"])
    else:
        A = gaussian_influence(layout.positions_mm, grid.x_mm, grid.y_mm, layout.pitch_mm, float(inf["coupling"]),
                               float(inf["cutoff_pitches"]), grid.index)
    return Mirror(spec=spec, layout=layout, material=material, gain=gain, driver_of=driver_of,
                  seg_ch_ptr=seg_ch_ptr, seg_ch=seg_ch, seg_drv_ptr=seg_drv_ptr, drv_ch_ptr=drv_ch_ptr,
                  drv_ch=drv_ch, xt_ptr=xt_ptr, xt_idx=xt_idx, xt_val=xt_val, c_all=float(spec.crosstalk["all_to_all"]),
                  grid=grid, influence=A, clamp=(float(lo), float(hi)), dead=dead, orphaned=orphaned,
                  failed_drivers=failed, rewired=rewired)


# ---------------------------------------------------------------------------
# the controller's starting point: initial state and first amplitudes
# ---------------------------------------------------------------------------
CURVE_POINTS = 513


def initial_interface(mirror: Mirror) -> Interface:
    """The interface every channel starts from (``controller.initial``).

    ``"reset"``: one saturating pulse to ``alpha2`` (the top clamp) from negative
    saturation, ``Interface([alpha2, 0])``: every relay of ``Q`` is then +1 and
    the conditions of Prop. 3.3 hold (the paper's remark). A list: that input
    history from negative saturation, e.g. the paper's ``I0 = [1400, -800, 0]``.
    """
    init = mirror.spec.controller["initial"]
    return Interface([mirror.clamp[1], 0.0] if init == "reset" else list(init))


def initial_bank(mirror: Mirror) -> ActuatorBank:
    """All channels in their initial state (:func:`initial_interface`), with the mirror's gains."""
    N = mirror.channels
    if mirror.spec.controller["initial"] == "reset":
        bank = ActuatorBank(mirror.material, N, initial="negative", gain=mirror.gain)
        bank.pulse(np.full(N, mirror.clamp[1]))
        return bank
    return ActuatorBank(mirror.material, N, initial=initial_interface(mirror), gain=mirror.gain)


def remnant_curve(mirror: Mirror, material: Material | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The nominal remnant curve ``gamma(w)`` of one pulse from the initial state (gain 1).

    After the reset it is flat for ``w >= 0``, so only ``[beta2, 0]`` is sampled;
    from another initial state the whole clamp range ``[beta2, alpha2]`` is.
    ``material``: whose curve (default the plant's, ``mirror.material``; the controller's
    model is :func:`controller_model`).
    """
    lo, hi = mirror.clamp
    mat = mirror.material if material is None else material
    if mirror.spec.controller["initial"] == "reset":
        w = np.linspace(lo, 0.0, CURVE_POINTS)
        probe = ActuatorBank(mat, w.size, initial="negative")
        probe.pulse(np.full(w.size, hi))
    else:
        w = np.linspace(lo, hi, 2 * CURVE_POINTS - 1)
        probe = ActuatorBank(mat, w.size, initial=initial_interface(mirror))
    return w, probe.pulse(w)


def controller_model(mirror: Mirror) -> tuple[Material, float]:
    """The controller's model of the material, ``(material, gain)``: ``controller.model`` and ``controller.model_gain``.

    The model gives the first guesses and the slopes of the control law; the plant (``mirror.material``
    with its per-actuator gains) is what the pulses act on. ``controller.model`` unset: the plant's
    nominal material (gain ``controller.model_gain``, default 1); a library name or a ``.npz`` file
    (``Material.save``) models another material. The plant's gain spread is never known to it.
    """
    c = mirror.spec.controller
    name = c["model"]
    if name is None:
        mat = mirror.material
    else:
        mat = _materials.named(name if name in _materials.LIBRARY else mirror.spec.resolve(name),
                               what="controller.model")
    lo, hi = mirror.clamp
    if lo < mat.u_min or hi > mat.u_max:
        raise InputError(f"controller.model {name!r}: its input range [{mat.u_min:g}, {mat.u_max:g}] V does not "
                         f"cover pulse.clamp_V = [{lo:g}, {hi:g}]; model a material with that range")
    return mat, float(c["model_gain"])
