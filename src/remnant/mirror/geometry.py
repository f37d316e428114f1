"""Actuator layouts: square or hex grids, circular apertures, segments and neighbours."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError


@dataclass(frozen=True)
class Layout:
    """Where the actuators of a mirror are.

    Attributes
    ----------
    kind : {"square", "hex"}
    pitch_mm : float
        Distance between neighbouring actuators.
    positions_mm : ndarray, shape (N, 2)
        Actuator centres (x, y), the mirror centre at the origin.
    grid : ndarray of int, shape (N, 2)
        (row, column) of each actuator on its grid.
    segment_of : ndarray of int, shape (N,)
        Segment of each actuator (0 for a monolithic mirror).
    segment_centres_mm : ndarray, shape (segments, 2)
    aperture_radius_mm : float
        Radius of the circular aperture of each segment (actuators inside it).
    """

    kind: str
    pitch_mm: float
    positions_mm: np.ndarray
    grid: np.ndarray
    segment_of: np.ndarray
    segment_centres_mm: np.ndarray
    aperture_radius_mm: float

    @property
    def count(self) -> int:
        return self.positions_mm.shape[0]

    @property
    def segments(self) -> int:
        return self.segment_centres_mm.shape[0]

    def neighbours(self, radius_pitches: float = 1.01):
        """Pairs ``(i, j)``, ``i != j``, closer than ``radius_pitches`` pitches (same segment only).

        Returns
        -------
        rows, cols : ndarray of int
            Both directions of each pair.
        """
        return same_segment_pairs(self.positions_mm, self.segment_of, radius_pitches * self.pitch_mm)


def same_segment_pairs(positions_mm: np.ndarray, segment_of: np.ndarray, radius_mm: float):
    """Pairs ``(i, j)``, ``i != j``, of one segment closer than ``radius_mm``: ``rows, cols`` (int64),
    both directions of each pair (``i < j`` first, then the reversed ones)."""
    pairs = cKDTree(positions_mm).query_pairs(radius_mm, output_type="ndarray")
    if pairs.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pairs = pairs[segment_of[pairs[:, 0]] == segment_of[pairs[:, 1]]]
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
    return rows, cols


def _grid_points(kind: str, nx: int, ny: int, pitch: float):
    r, c = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    r, c = r.ravel(), c.ravel()
    if kind == "square":
        x = (c - (nx - 1) / 2) * pitch
        y = (r - (ny - 1) / 2) * pitch
    elif kind == "hex":
        dy = pitch * np.sqrt(3) / 2
        x = (c - (nx - 1) / 2 + 0.5 * (r % 2) - 0.25) * pitch
        y = (r - (ny - 1) / 2) * dy
    else:
        raise InputError(f"geometry.layout must be 'square' or 'hex', got {kind!r}")
    return np.stack([x, y], axis=1), np.stack([r, c], axis=1)


def make_layout(kind: str, nx: int, ny: int, pitch_mm: float, aperture_radius_mm: float | None = None,
                segments: tuple[int, int] = (1, 1)) -> Layout:
    """Build a layout: ``segments`` tiles of an ``nx`` by ``ny`` grid, each cut by its circular aperture.

    Parameters
    ----------
    kind : {"square", "hex"}
    nx, ny : int
        Grid size of one segment.
    pitch_mm : float
    aperture_radius_mm : float, optional
        Keep actuators within this radius of the segment centre (default: no
        cut, i.e. the whole grid).
    segments : (sx, sy)
        Segments along x and y; segment ``s`` has its own actuators.

    Raises
    ------
    ValueError
        On non-positive sizes or pitch, or an aperture that holds no actuator.
    """
    for name, v in (("nx", nx), ("ny", ny), ("segments[0]", segments[0]), ("segments[1]", segments[1])):
        if int(v) != v or v < 1:
            raise InputError(f"geometry.{name} must be a positive integer, got {v!r}")
    if not (np.isfinite(pitch_mm) and pitch_mm > 0):
        raise InputError(f"geometry.pitch_mm must be a positive number, got {pitch_mm!r}")
    pts, grid = _grid_points(kind, int(nx), int(ny), float(pitch_mm))
    if aperture_radius_mm is not None:
        if not (np.isfinite(aperture_radius_mm) and aperture_radius_mm > 0):
            raise InputError(f"geometry.aperture_radius_mm must be a positive number, got {aperture_radius_mm!r}")
        keep = np.hypot(pts[:, 0], pts[:, 1]) <= aperture_radius_mm * (1 + 1e-12)
        if not keep.any():
            raise InputError(f"geometry: the aperture of radius {aperture_radius_mm} mm holds no actuator "
                             f"(pitch {pitch_mm} mm); enlarge aperture_radius_mm")
        pts, grid = pts[keep], grid[keep]
        radius = float(aperture_radius_mm)
    else:
        radius = float(np.hypot(pts[:, 0], pts[:, 1]).max() + pitch_mm / 2)
    sx, sy = int(segments[0]), int(segments[1])
    width = (pts[:, 0].max() - pts[:, 0].min()) + pitch_mm
    height = (pts[:, 1].max() - pts[:, 1].min()) + pitch_mm
    width = max(width, 2 * radius)
    height = max(height, 2 * radius)
    centres = []
    allp, allg, seg = [], [], []
    for s in range(sx * sy):
        cx = (s % sx - (sx - 1) / 2) * width
        cy = (s // sx - (sy - 1) / 2) * height
        centres.append((cx, cy))
        allp.append(pts + [cx, cy])
        allg.append(grid)
        seg.append(np.full(len(pts), s))
    return Layout(kind=kind, pitch_mm=float(pitch_mm), positions_mm=np.concatenate(allp),
                  grid=np.concatenate(allg).astype(np.int64), segment_of=np.concatenate(seg).astype(np.int64),
                  segment_centres_mm=np.array(centres, dtype=float), aperture_radius_mm=radius)
