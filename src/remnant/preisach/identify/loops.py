"""Loop files: one measured period of a periodic sweep (``voltage_V,displacement_nm``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import InputError

COLUMNS = ("voltage_V", "displacement_nm")
MIN_SAMPLES = 20
# The loop must close: the voltage gap between the last and first sample at most
# this many median steps, the displacement gap at most this fraction of the span
# (or that many median displacement steps, if larger).
_PERIODIC_STEPS = 3.0
_PERIODIC_SPAN = 0.05


# ---------------------------------------------------------------------------
# Loop files
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Loop:
    """One measured period: input ``u`` (V) and output ``y`` (nm), named for messages."""

    u: np.ndarray
    y: np.ndarray
    name: str = "loop"
    lines: np.ndarray | None = field(default=None, repr=False)  # 1-based file line of each sample

    @property
    def span(self) -> float:
        return float(np.ptp(self.y))

    def line_of(self, k: int) -> str:
        return f"line {int(self.lines[k])}" if self.lines is not None else f"sample {k}"


def _check_loop(loop: Loop) -> Loop:
    name = loop.name
    u, y = loop.u, loop.y
    if u.shape != y.shape or u.ndim != 1:
        raise InputError(f"{name}: voltage and displacement must be 1-D of equal length, got {u.shape}, {y.shape}")
    if u.size < MIN_SAMPLES:
        raise InputError(f"{name}: only {u.size} samples; a loop needs at least {MIN_SAMPLES} "
                         "(give one full period of the sweep)")
    for arr, col in ((u, COLUMNS[0]), (y, COLUMNS[1])):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            k = int(bad[0])
            raise InputError(f"{name} {loop.line_of(k)}, column {col}: {arr[k]} is not a finite number; "
                             "remove or fill in that sample")
    step = float(np.median(np.abs(np.diff(u))))
    if not step > 0:
        raise InputError(f"{name}: the voltage does not move; a loop needs a periodic sweep")
    span = float(np.ptp(y))
    gap_u = abs(float(u[-1] - u[0]))
    gap_y = abs(float(y[-1] - y[0]))
    step_y = float(np.median(np.abs(np.diff(y))))
    tol_y = max(_PERIODIC_SPAN * span, _PERIODIC_STEPS * step_y)
    if gap_u > _PERIODIC_STEPS * step or gap_y > tol_y:
        raise InputError(
            f"{name}: not a periodic loop: it starts at ({u[0]:g} V, {y[0]:g}) and ends at ({u[-1]:g} V, "
            f"{y[-1]:g}); the gaps must be within {_PERIODIC_STEPS:g} voltage steps ({_PERIODIC_STEPS * step:g} V) "
            f"and {tol_y:g} in displacement. Trim the file to exactly one period")
    return loop


def load_loop(path) -> Loop:
    """Read one loop CSV (see the module doc) and check it.

    Raises
    ------
    ValueError
        Naming the file (and line and column where it applies) and the fix:
        missing file, wrong header, a non-number, NaN/inf, fewer than
        ``MIN_SAMPLES`` samples, or a loop that does not close.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such loop file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the loop file ({exc})") from None
    header = None
    u, y, lines = [], [], []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in s.split(",")]
        if header is None:
            if [c.lower() for c in cells] != [c.lower() for c in COLUMNS]:
                raise InputError(f"{path} line {lineno}: expected the header '{','.join(COLUMNS)}', got {s!r}; "
                                 "the file needs exactly these two columns (voltage in V, displacement in nm)")
            header = cells
            continue
        if len(cells) != 2:
            raise InputError(f"{path} line {lineno}: expected 2 columns ({','.join(COLUMNS)}), got {len(cells)}")
        vals = []
        for c, col in zip(cells, COLUMNS, strict=False):
            try:
                vals.append(float(c))
            except ValueError:
                raise InputError(f"{path} line {lineno}, column {col}: {c!r} is not a number") from None
        u.append(vals[0])
        y.append(vals[1])
        lines.append(lineno)
    if header is None:
        raise InputError(f"{path}: no header line; expected '{','.join(COLUMNS)}' before the samples")
    return _check_loop(Loop(u=np.array(u, dtype=np.float64), y=np.array(y, dtype=np.float64),
                            name=str(path), lines=np.array(lines)))


def _as_loop(obj, k: int) -> Loop:
    if isinstance(obj, Loop):
        return _check_loop(obj)
    if isinstance(obj, (str, Path)):
        return load_loop(obj)
    try:
        u, y = obj
        return _check_loop(Loop(u=np.asarray(u, dtype=np.float64).ravel(),
                                y=np.asarray(y, dtype=np.float64).ravel(), name=f"loop {k}"))
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith("loop "):
            raise
        raise InputError(f"loop {k}: give a file path, a Loop or a (voltage, displacement) pair") from None


