"""Target surfaces on the pixel grid, and per-channel remnant targets by bounded least squares."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from .._blas import one_blas_thread
from ..errors import InputError
from . import zernike
from .geometry import Layout


@dataclass(frozen=True)
class PixelGrid:
    """A grid of surface pixels over the mirror: regular inside each segment (:func:`segment_pixel_axes`).

    Attributes
    ----------
    x_mm : ndarray, shape (W,)
        Pixel centres along x, increasing; on a segmented mirror the step jumps between
        columns of segments.
    y_mm : ndarray, shape (H,)
    mask : ndarray of bool, shape (H, W)
        Pixels inside an aperture.
    index : ndarray of int, shape (H, W)
        Row of each masked pixel in influence matrices, -1 outside.
    segment : ndarray of int, shape (P,)
        Segment of each masked pixel.
    radius_mm : float
        Radius of the disk the Zernike modes are defined on: the optical pupil's.
    pupil : ndarray of bool, shape (P,), optional
        Masked pixels inside the optical pupil (``surface.pupil_radius_mm``); targets, residuals
        and the target RMS are taken over them. None: the whole aperture.
    """

    x_mm: np.ndarray
    y_mm: np.ndarray
    mask: np.ndarray
    index: np.ndarray
    segment: np.ndarray
    radius_mm: float
    pupil: np.ndarray | None = None

    @property
    def pixels(self) -> int:
        return int(self.mask.sum())

    @property
    def in_pupil(self) -> np.ndarray:
        """Masked pixels inside the optical pupil, shape (P,) bool (all of them without a pupil)."""
        return np.ones(self.pixels, dtype=bool) if self.pupil is None else self.pupil

    def image(self, values: np.ndarray) -> np.ndarray:
        """Masked pixel values (P,) as an (H, W) image, NaN outside the aperture."""
        img = np.full(self.mask.shape, np.nan)
        img[self.mask] = values
        return img


def segment_pixel_axes(layout: Layout, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centre coordinates ``(x, y)``: one regular run of pixels per column (row) of segments.

    Every segment gets the grid a one-segment mirror of its actuators would get, centred on
    the segment: pixels at ``step`` from ``lo + step / 2`` over the segment's extent
    ``[lo, hi]`` (its actuators plus half a pitch, and its aperture). Every segment then
    meets its pixels at the same offset, so their influence blocks are the same up to rounding
    (one global grid would meet each segment at another offset: giant-1024's segments sit
    45.05 mm apart on a 0.5 mm grid, and near half a pixel off a segment's block loses its
    checkerboard mode). Between two columns of segments the step jumps (the gap holds no
    aperture pixel). A one-segment mirror keeps exactly its grid of before.

    Parameters
    ----------
    layout : Layout
    step : float
        Pixel spacing inside a segment (mm).

    Returns
    -------
    x, y : ndarray
        Strictly increasing pixel centres (mm), shapes (W,) and (H,).
    """
    pos = layout.positions_mm
    cen = layout.segment_centres_mm
    local = pos - cen[layout.segment_of]
    lo = np.minimum(local.min(axis=0) - layout.pitch_mm / 2, -layout.aperture_radius_mm)
    hi = np.maximum(local.max(axis=0) + layout.pitch_mm / 2, layout.aperture_radius_mm)
    axes = []
    for k in (0, 1):  # x, then y
        run = np.arange(lo[k] + step / 2, hi[k], step)
        axis = np.concatenate([c + run for c in np.unique(cen[:, k])])
        if axis.size > 1 and not np.all(np.diff(axis) > 0):  # segments closer than their extent
            axis = np.arange(cen[:, k].min() + lo[k] + step / 2, cen[:, k].max() + hi[k], step)
        axes.append(axis)
    return axes[0], axes[1]


def pixel_grid(layout: Layout, pixels_per_pitch: float = 2.0, pupil_radius_mm: float | None = None) -> PixelGrid:
    """Pixels at ``pitch / pixels_per_pitch`` over every segment's aperture, a grid per segment.

    The axes are those of :func:`segment_pixel_axes`: regular inside a segment, and on a
    segmented mirror with a jump between segments. ``pupil_radius_mm``: the optical pupil, a disk
    about each segment's centre that must lie inside the pixels of the actuator grid (else
    :class:`InputError`); None: the whole aperture.
    """
    if not pixels_per_pitch > 0:
        raise InputError(f"surface.pixels_per_pitch must be positive, got {pixels_per_pitch}")
    step = layout.pitch_mm / pixels_per_pitch
    pos = layout.positions_mm
    cen = layout.segment_centres_mm
    x, y = segment_pixel_axes(layout, step)
    X, Y = np.meshgrid(x, y)
    # each pixel belongs to its nearest segment centre; the centres tile a regular grid, so the
    # nearest one is the nearest column of centres and the nearest row (no (H, W, G) distances)
    cxs, cys = np.unique(cen[:, 0]), np.unique(cen[:, 1])

    def nearest(values, grid):
        if grid.size == 1:
            return np.zeros(values.shape, dtype=np.int64)
        return np.searchsorted(0.5 * (grid[1:] + grid[:-1]), values)

    seg = nearest(Y, cys) * cxs.size + nearest(X, cxs)
    r = np.hypot(X - cen[seg, 0], Y - cen[seg, 1])
    mask = r <= layout.aperture_radius_mm
    # for square segments with no aperture cut, keep the segment's square instead
    if np.isclose(layout.aperture_radius_mm, _enclosing_radius(layout)):
        half = layout.pitch_mm / 2
        G = cen.shape[0]
        pmin = np.full((G, 2), np.inf)
        pmax = np.full((G, 2), -np.inf)
        np.minimum.at(pmin, layout.segment_of, pos)  # every segment's extent at once
        np.maximum.at(pmax, layout.segment_of, pos)
        box = np.stack([pmin[:, 0] - half, pmax[:, 0] + half, pmin[:, 1] - half, pmax[:, 1] + half], axis=1)
        b = box[seg]
        mask = (X >= b[..., 0]) & (X <= b[..., 1]) & (Y >= b[..., 2]) & (Y <= b[..., 3])
    index = np.full(mask.shape, -1, dtype=np.int64)
    index[mask] = np.arange(int(mask.sum()))
    radius = float(np.hypot(X[mask], Y[mask]).max()) if mask.any() else layout.aperture_radius_mm
    pupil = None
    if pupil_radius_mm is not None:
        # the largest pupil the grid holds: up to the nearest pixel outside the aperture or the grid's edge
        lo = (x[0] - step / 2, y[0] - step / 2)
        hi = (x[-1] + step / 2, y[-1] + step / 2)
        edge = min(np.min(cen[:, 0]) - lo[0], hi[0] - np.max(cen[:, 0]), np.min(cen[:, 1]) - lo[1],
                   hi[1] - np.max(cen[:, 1]))
        outside = r[~mask]
        largest = float(min(edge, outside.min() if outside.size else np.inf))
        if pupil_radius_mm > largest + 1e-9:
            raise InputError(f"surface.pupil_radius_mm = {pupil_radius_mm:g} is larger than the actuator grid "
                             f"(largest pupil {largest:.3g} mm); give a pupil inside the grid")
        pupil = r[mask] <= pupil_radius_mm
        if not pupil.any():
            raise InputError(f"surface.pupil_radius_mm = {pupil_radius_mm:g} holds no pixel; give a larger pupil "
                             f"or more surface.pixels_per_pitch")
        radius = float(pupil_radius_mm) if cen.shape[0] == 1 else float(np.hypot(X[mask], Y[mask])[pupil].max())
    return PixelGrid(x_mm=x, y_mm=y, mask=mask, index=index, segment=seg[mask], radius_mm=radius, pupil=pupil)


def _enclosing_radius(layout: Layout) -> float:
    p = layout.positions_mm[layout.segment_of == 0] - layout.segment_centres_mm[0]
    return float(np.hypot(p[:, 0], p[:, 1]).max() + layout.pitch_mm / 2)


@dataclass(frozen=True)
class Target:
    """What the mirror should become: a surface on the pixels, or remnants per channel.

    Exactly one of ``surface`` (P,) nm and ``remnant`` (N,) nm is set; ``spec`` is the
    text the user gave.
    """

    spec: str
    surface: np.ndarray | None = None
    remnant: np.ndarray | None = None


def parse_target(spec: str, grid: PixelGrid, channels: int) -> Target:
    """Read a target: Zernike modes ``"Z4=120,Z7=-30"`` (nm RMS over the optical pupil, Noll
    normalisation), a height map, or channel remnants.

    ``remnant=NM`` asks every channel for the same remnant.
    Height maps: ``.npy`` or ``.csv`` 2-D arrays in nm, or a grayscale ``.png`` given as
    ``FILE.png@PV`` (PV in nm, default 200); they are resampled onto the pixel grid.
    Per-channel remnants: a ``.csv`` with header ``channel,remnant_nm``.
    """
    spec = spec.strip()
    low = spec.lower()
    if low.startswith("remnant="):
        try:
            value = float(spec.split("=", 1)[1])
        except ValueError:
            raise InputError(f"cannot read target {spec!r}; write remnant=NM, e.g. remnant=250") from None
        if not np.isfinite(value):
            raise InputError(f"target remnant must be finite, got {value}")
        return Target(spec=spec, remnant=np.full(channels, value))
    path_part = spec.split("@")[0]
    if low.startswith("z") and ("=" in spec or not Path(path_part).suffix) and not Path(path_part).is_file():
        modes = zernike.parse_modes(spec)
        X, Y = np.meshgrid(grid.x_mm, grid.y_mm)
        # Noll modes on the pupil's disk: an amplitude is nm RMS over the pupil
        surf = zernike.surface(modes, X[grid.mask], Y[grid.mask], grid.radius_mm)
        return Target(spec=spec, surface=surf)
    path = Path(path_part)
    if not path.is_file():
        raise InputError(f"target {spec!r} is neither Zernike terms (like Z4=120) nor an existing file")
    if path.suffix == ".csv" and _is_channel_csv(path):
        return Target(spec=spec, remnant=_read_channel_csv(path, channels))
    img = _read_height_map(path, spec)
    return Target(spec=spec, surface=_resample(img, grid))


def _is_channel_csv(path: Path) -> bool:
    with open(path, newline="") as fh:
        head = fh.readline().strip().lower().replace(" ", "")
    return head.startswith("channel,")


def _read_channel_csv(path: Path, channels: int) -> np.ndarray:
    out = np.full(channels, np.nan)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    for ln, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        try:
            c, v = int(row[0]), float(row[1])
        except (ValueError, IndexError):
            raise InputError(f"{path}:{ln}: expected 'channel,remnant_nm', got {','.join(row)!r}") from None
        if not 0 <= c < channels:
            raise InputError(f"{path}:{ln}: channel {c} is out of range 0..{channels - 1}")
        if not np.isfinite(v):
            raise InputError(f"{path}:{ln}: remnant of channel {c} is {v}; give a finite value in nm")
        out[c] = v
    missing = np.flatnonzero(np.isnan(out))
    if missing.size:
        raise InputError(f"{path}: no remnant for channel {missing[0]} ({missing.size} channels missing)")
    return out


def _read_height_map(path: Path, spec: str) -> np.ndarray:
    try:
        if path.suffix == ".npy":
            img = np.load(path, allow_pickle=False)
        elif path.suffix == ".csv":
            img = np.loadtxt(path, delimiter=",", ndmin=2)
        elif path.suffix == ".png":
            import matplotlib.image as mpimg

            raw = mpimg.imread(path)
            gray = raw[..., :3].mean(axis=-1) if raw.ndim == 3 else raw
            pv = float(spec.split("@")[1]) if "@" in spec else 200.0
            img = (gray - 0.5 * (gray.max() + gray.min())) * (pv / max(np.ptp(gray), 1e-12))
        else:
            raise InputError(f"height map {path} must be .npy, .csv or .png")
    except ValueError:
        raise
    except Exception as exc:
        raise InputError(f"cannot read height map {path}: {exc}") from None
    img = np.asarray(img, dtype=float)
    if img.ndim != 2 or min(img.shape) < 2:
        raise InputError(f"height map {path} must be a 2-D array of at least 2x2, got shape {img.shape}")
    if not np.all(np.isfinite(img)):
        raise InputError(f"height map {path} holds NaN or inf")
    return img


def _resample(img: np.ndarray, grid: PixelGrid) -> np.ndarray:
    from scipy.ndimage import map_coordinates

    H, W = grid.mask.shape
    rows, cols = np.nonzero(grid.mask)

    def frac(k, axis, n):  # the image spans the grid's extent: by pixel index on a regular axis, else by position
        if axis.size > 2 and not np.allclose(np.diff(axis), axis[1] - axis[0]):
            return (axis[k] - axis[0]) * (n - 1) / (axis[-1] - axis[0])
        return k * (n - 1) / max(axis.size - 1, 1)

    r = frac(rows, grid.y_mm, img.shape[0])
    c = frac(cols, grid.x_mm, img.shape[1])
    return map_coordinates(img, [r, c], order=1)


@dataclass(frozen=True)
class RemnantSolution:
    """Per-channel remnant targets for a target surface.

    Attributes
    ----------
    remnant : ndarray, shape (N,)
        Bounded least-squares remnants ``gamma_d`` (nm).
    piston : float
        Free piston added to the surface (nm); optics ignore it.
    at_bound : ndarray of bool, shape (N,)
        Channels whose remnant sits on its reachable bound (the target asks for more).
    fit_rms_nm : float
        Residual RMS of the unconstrained least-squares fit: the fitting error of
        the actuator grid alone.
    bounded_rms_nm : float
        Residual RMS of the bounded fit (adds what the reachable range costs).
    """

    remnant: np.ndarray
    piston: float
    at_bound: np.ndarray
    fit_rms_nm: float
    bounded_rms_nm: float


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else 0.0


def _solution(A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray, r_free: np.ndarray,
              p_free: float, r: np.ndarray, p: float) -> RemnantSolution:
    span = np.maximum(hi - lo, 1e-12)
    at_bound = (r - lo <= 1e-6 * span) | (hi - r <= 1e-6 * span)
    return RemnantSolution(remnant=r, piston=float(p), at_bound=at_bound,
                           fit_rms_nm=rms(A @ r_free + p_free - surface), bounded_rms_nm=rms(A @ r + p - surface))


def _check_shapes(A, surface, lo, hi) -> None:
    P, N = A.shape
    if surface.shape != (P,):
        raise InputError(f"target surface has {surface.shape} pixels, expected ({P},)")
    if lo.shape != (N,) or hi.shape != (N,):
        raise InputError(f"bounds have shapes {lo.shape} and {hi.shape}, expected ({N},)")


@one_blas_thread
def solve_remnants(A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   labels: np.ndarray | None = None, workers: int | None = None,
                   progress=None, blocks_solver=None) -> RemnantSolution:
    """Remnant targets ``r`` in ``[lo, hi]`` minimising ``||A r + p - surface||`` (piston ``p`` free).

    The channels split into blocks that no pixel couples (the segments of a segmented
    mirror), solved on ``workers`` threads; one free piston for the whole mirror
    couples them (:mod:`remnant.mirror.lsq`). The answer is that of
    :func:`solve_remnants_lsq` (the global ``lsq_linear``) to its tolerance.

    Parameters
    ----------
    A : scipy.sparse matrix, shape (P, N)
    surface : ndarray, shape (P,)
    lo, hi : ndarray, shape (N,)
    labels : ndarray of int, shape (N,), optional
        The segment of each channel: a first guess of the blocks (checked against ``A``,
        merged where a pixel couples two). Without it the blocks are ``A``'s connected
        components, which costs seconds on 10^6 channels.
    workers : int, optional
        Threads (default: the cores this process may use).
    progress : callable, optional
        ``progress(done, total, stage)`` in the calling thread, after every block of a
        pass (``stage`` is ``"fit"`` for the unbounded pass, ``"bounds (pass k)"`` after).
    blocks_solver : callable, optional
        ``blocks_solver(A, surface, lo, hi, labels=, progress=)`` in place of the threaded
        :func:`remnant.mirror.lsq.solve_blocks`, with its returns: e.g.
        ``functools.partial(remnant.mirror.lsq.solve_blocks_dask, client)`` (the same answer
        bit for bit, the blocks as Dask tasks).
    """
    from .lsq import solve_blocks

    _check_shapes(A, surface, lo, hi)
    if blocks_solver is None:
        r_free, p_free, r, p, _ = solve_blocks(A, surface, lo, hi, labels=labels, workers=workers,
                                               progress=progress)
    else:
        r_free, p_free, r, p, _ = blocks_solver(A, surface, lo, hi, labels=labels, progress=progress)
    return _solution(A, surface, lo, hi, r_free, p_free, r, p)


@one_blas_thread
def solve_remnants_lsq(A: sp.csr_matrix, surface: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       tol: float = 1e-10) -> RemnantSolution:
    """The reference for :func:`solve_remnants`: one global ``scipy.optimize.lsq_linear``.

    Trust-region reflective with LSMR over every channel and the piston at once; minutes on
    10^6 channels, so the run uses the block solve.
    """
    _check_shapes(A, surface, lo, hi)
    P, N = A.shape
    ones = sp.csr_matrix(np.ones((P, 1)))
    Aug = sp.hstack([A, ones]).tocsr()
    free = lsq_linear(Aug, surface, method="trf", lsq_solver="lsmr", tol=tol, max_iter=2000)
    lb = np.concatenate([lo, [-np.inf]])
    ub = np.concatenate([hi, [np.inf]])
    if np.all((free.x[:N] >= lo) & (free.x[:N] <= hi)):
        x = free.x
    else:
        res = lsq_linear(Aug, surface, bounds=(lb, ub), method="trf", lsq_solver="lsmr", tol=tol, max_iter=2000)
        x = np.clip(res.x, lb, ub)
    return _solution(A, surface, lo, hi, free.x[:N], free.x[N], x[:N], x[N])
