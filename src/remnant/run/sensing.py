"""The sensor kinds of a run: the kernel's :class:`~remnant.control.scheduler.Wavefront` pack.

``[sensor] kind = "remnant"`` reads every touched channel's remnant (plus noise): the pack is off and
empty. ``"wavefront"`` reads the surface on the pupil pixels through the local reconstructor of
:mod:`remnant.mirror.reconstructor`, built once per run from the mirror's influence matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..control.scheduler import Wavefront, _surface_rows
from ..errors import InputError
from ..mirror.model import Mirror
from ..mirror.reconstructor import Reconstructor, build_reconstructor

__all__ = ["sensor_kind", "wavefront_pack", "sync_wavefront", "reconstructor_of"]

_EMPTY_I = np.zeros(1, dtype=np.int64)
_EMPTY_F = np.zeros(1, dtype=np.float64)


def sensor_kind(mirror: Mirror) -> str:
    """The mirror's ``[sensor] kind``."""
    return mirror.spec.sensor["kind"]


def reconstructor_of(mirror: Mirror) -> Reconstructor:
    """The mirror's reconstructor, from ``[sensor] reach_pitches`` and ``regularisation``."""
    se = mirror.spec.sensor
    if mirror.grid is None or mirror.influence is None:
        raise InputError("sensor.kind = 'wavefront' needs a mirror with a pixel grid and an influence matrix, and "
                         "this one has none (a part of a segmented run); use sensor.kind = 'remnant'")
    return build_reconstructor(mirror.influence, mirror.layout.positions_mm, mirror.layout.segment_of,
                               mirror.grid.segment, mirror.layout.pitch_mm, float(se["reach_pitches"]),
                               float(se["regularisation"]))


def wavefront_pack(mirror: Mirror, remnant_target: np.ndarray, remnant: np.ndarray,
                   rec: Reconstructor | None) -> Wavefront:
    """The kernel's wavefront pack: off (``rec`` None), or the reconstructor with the goal surface
    ``A r_d`` and the caches (surface, per-channel remnant) of the engine state whose output is ``remnant``."""
    if rec is None:
        return Wavefront(np.int64(0), _EMPTY_I, _EMPTY_I, _EMPTY_F, _EMPTY_F, _EMPTY_I, _EMPTY_I, _EMPTY_F,
                         _EMPTY_I, _EMPTY_F, _EMPTY_F.copy(), _EMPTY_F.copy(), _EMPTY_F,
                         _EMPTY_I, _EMPTY_I.copy(), _EMPTY_I.copy(), _EMPTY_I.copy(), _EMPTY_I.copy(), _EMPTY_F.copy())
    N = mirror.channels
    P = rec.row_ptr.shape[0] - 1
    A = sp.csc_matrix((rec.a_val, rec.pix, rec.ptr), shape=(P, N))
    goal = np.ascontiguousarray(A @ np.asarray(remnant_target, dtype=np.float64))
    seg_of = np.ascontiguousarray(mirror.layout.segment_of, dtype=np.int64)
    # the slot loop lists the pixels a segment's pulses move in that segment's part of ``moved``:
    # a pixel that some channel sees belongs to that channel's segment (segments share no influence)
    seen = np.flatnonzero(np.diff(rec.row_ptr) > 0)
    per_seg = np.bincount(seg_of[rec.row_ch[rec.row_ptr[seen]]], minlength=mirror.segments)
    px_ptr = np.concatenate([[0], np.cumsum(per_seg)]).astype(np.int64)
    wf = Wavefront(np.int64(1), rec.ptr, rec.pix, rec.a_val, rec.r_val, rec.row_ptr, rec.row_ch, rec.row_val,
                   seg_of, goal, np.zeros(P), np.zeros(N), np.ascontiguousarray(rec.noise_gain, dtype=np.float64),
                   px_ptr, np.full(P, -1, dtype=np.int64), np.zeros(max(int(px_ptr[-1]), 1), dtype=np.int64),
                   np.full(P, -1, dtype=np.int64), np.zeros(P, dtype=np.int64), np.zeros(P))
    sync_wavefront(wf, remnant)
    return wf


def sync_wavefront(wf: Wavefront, remnant: np.ndarray) -> None:
    """Rebuild the pack's caches from the channels' remnants (at the start, and after a resume), in place."""
    if not wf.on:
        return
    wf.px_stamp[:] = -1  # the slot loop's per-pixel scratch starts afresh with the caches
    wf.h_stamp[:] = -1
    wf.g_now[:] = remnant
    _surface_rows(wf.row_ptr, wf.row_ch, wf.row_val, wf.g_now, wf.surf)
