"""Parameter sweeps: a grid of scenarios, one :func:`remnant.run.shape` per point (Dask or local)."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..io.paths import check_store_target
from ..io.record import jsonable
from ..mirror.arrayfile import ArraySpec
from ..run.parts import set_task_threads

__all__ = ["SWEEP_KEYS", "SWEEP_METRICS", "SWEEP_COLUMNS", "column_attrs",
           "load_sweep", "sweep_point", "run_sweep", "write_sweep_table",
           "plot_sweep", "sweep_figure"]


SWEEP_KEYS = {"lambda": ("controller", "lambda"), "drivers": ("drivers", "count"),
              "policy": ("controller", "policy"), "crosstalk": ("crosstalk", "neighbour"),
              "rule": ("controller", "rule"), "tol": ("controller", "tol_nm"),
              "max_pulses": ("controller", "max_pulses"), "noise": ("sensor", "noise_nm")}


SWEEP_METRICS = ("converged", "slots", "pulses", "mirror_time_s", "residual_rms_nm", "control_rms_nm",
                 "fit_rms_nm", "max_abs_error_nm", "energy_j", "reentries", "unreachable", "wall_s")


#: units ("1" when dimensionless, text included) and CF long_name of the sweep table's columns
SWEEP_COLUMNS = {
    "lambda": ("V/nm", "gain lambda of the update law"), "drivers": ("1", "drivers per segment"),
    "policy": ("1", "scheduler policy"), "crosstalk": ("1", "neighbour crosstalk coefficient"),
    "rule": ("1", "update rule"), "tol": ("nm", "convergence tolerance"),
    "max_pulses": ("1", "pulse limit per channel"), "noise": ("nm", "sensor noise"),
    "converged": ("1", "every healthy channel converged (flag)"), "slots": ("1", "number of slots used"),
    "pulses": ("1", "number of driver pulses"), "mirror_time_s": ("s", "mirror time"),
    "residual_rms_nm": ("nm", "residual surface RMS"), "control_rms_nm": ("nm", "control part of the residual RMS"),
    "fit_rms_nm": ("nm", "fitting error RMS of the bounded fit"),
    "max_abs_error_nm": ("nm", "largest absolute remnant error"), "energy_j": ("J", "total electrical energy"),
    "reentries": ("1", "crosstalk re-entries"), "unreachable": ("1", "channels at their reach limit"),
    "wall_s": ("s", "wall time of the run"),
}
_SUFFIX_UNITS = {"_nm": "nm", "_mm": "mm", "_s": "s", "_v": "V", "_nf": "nF", "_j": "J"}


def column_attrs(col: str) -> dict:
    """``units`` and ``long_name`` of a sweep-table column; a ``section.key`` parameter takes its
    units from the key's suffix (``_nm``, ``_mm``, ``_s``, ``_V``, ``_nF``; else "1")."""
    if col in SWEEP_COLUMNS:
        units, name = SWEEP_COLUMNS[col]
    else:
        key = col.rsplit(".", 1)[-1]
        units = next((u for sfx, u in _SUFFIX_UNITS.items() if key.lower().endswith(sfx)), "1")
        name = f"array parameter {col}"
    return {"units": units, "long_name": name}


def load_sweep(path) -> dict:
    """Read a sweep file: ``array``, ``target``, ``seed`` and a ``[grid]`` of parameter lists.

    Grid keys are short names (``lambda``, ``drivers``, ``policy``, ``crosstalk``, ``rule``,
    ``tol``, ``max_pulses``, ``noise``) or ``section.key`` of the array file. The points are the
    Cartesian product of the lists, in file order (the last key varies fastest).
    """
    import itertools
    import tomllib

    from ..mirror.arrayfile import load_array

    p = os.fspath(path)
    if not os.path.isfile(p):
        raise InputError(f"sweep file {p} does not exist")
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: malformed TOML: {exc}") from None
    unknown = set(data) - {"array", "target", "seed", "grid", "name"}
    if unknown:
        raise InputError(f"{p}: unknown key(s) {', '.join(sorted(unknown))}; allowed: name, array, target, seed, grid")
    if "array" not in data:
        raise InputError(f"{p}: missing required key array")
    arr = str(data["array"])
    cand = os.path.join(os.path.dirname(os.path.abspath(p)), arr)
    spec = load_array(cand if os.path.isfile(cand) else arr)
    grid = data.get("grid", {})
    if not isinstance(grid, dict) or not grid:
        raise InputError(f"{p}: [grid] must hold at least one parameter list, e.g. lambda = [0.1, 0.2]")
    keys, where = [], []
    for k, v in grid.items():
        if k in SWEEP_KEYS:
            sec_key = SWEEP_KEYS[k]
        elif "." in k:
            sec_key = tuple(k.split(".", 1))
        else:
            raise InputError(f"{p}: unknown grid key {k!r}; use one of {', '.join(SWEEP_KEYS)} or section.key")
        if not isinstance(v, list) or not v:
            raise InputError(f"{p}: grid.{k} must be a non-empty list, got {v!r}")
        keys.append(k)
        where.append(sec_key)
    points = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        changes: dict = {}
        for (sec, key), value in zip(where, combo, strict=True):
            changes.setdefault(sec, {})[key] = value
        spec.with_changes(**changes)  # validate every point before any work
        points.append(dict(zip(keys, combo, strict=True)))
    return {"name": str(data.get("name", os.path.splitext(os.path.basename(p))[0])), "spec": spec,
            "target": str(data.get("target", "Z4=100")), "seed": int(data.get("seed", 0)), "keys": keys,
            "where": where, "points": points}


def sweep_point(spec: ArraySpec, where, point: dict, target: str, seed: int, threads: int | None = None) -> dict:
    """One sweep point: ``shape`` with the point's changes; its summary metrics."""
    from ..run import shape

    set_task_threads(threads)
    changes: dict = {}
    for (sec, key), value in zip(where, point.values(), strict=True):
        changes.setdefault(sec, {})[key] = value
    res = shape(spec.with_changes(**changes), target, seed=seed)
    js = res.as_json()
    return {k: js[k] for k in SWEEP_METRICS}


def run_sweep(sweep: dict, client=None, out=None, overwrite: bool = False, plot=None) -> list[dict]:
    """Run every point of a sweep (one Dask task each, or in this process with no client).

    Writes ``out`` (a Zarr group: one array per parameter and metric along ``point``)
    and ``plot`` (PNG) when given; returns one row per point.
    """
    args = [(sweep["spec"], sweep["where"], pt, sweep["target"], sweep["seed"]) for pt in sweep["points"]]
    if out is not None:
        check_store_target(os.fspath(out), overwrite)
    if client is None:
        metrics = [sweep_point(*a) for a in args]
    else:
        futures = [client.submit(sweep_point, *a, pure=False) for a in args]
        metrics = client.gather(futures)
    rows = [{**pt, **m} for pt, m in zip(sweep["points"], metrics, strict=True)]
    if out is not None:
        write_sweep_table(out, sweep, rows)
    if plot is not None:
        plot_sweep(plot, sweep, rows)
    return rows


def write_sweep_table(path, sweep: dict, rows: list[dict]) -> None:
    """One Zarr group: per parameter and metric an array along ``point`` (strings for text values)."""
    import zarr

    g = zarr.open_group(os.fspath(path), mode="w", zarr_format=3)
    g.attrs.update(jsonable({"format": "remnant-sweep", "name": sweep["name"], "target": sweep["target"],
                              "seed": sweep["seed"], "parameters": sweep["keys"], "metrics": list(SWEEP_METRICS),
                              "array_name": sweep["spec"].name}))
    n = len(rows)
    for col in list(sweep["keys"]) + list(SWEEP_METRICS):
        vals = [r[col] for r in rows]
        if all(isinstance(v, bool) for v in vals):
            data = np.array(vals, dtype=bool)
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            data = np.array(vals, dtype=np.float64 if any(isinstance(v, float) for v in vals) else np.int64)
        else:
            data = np.array([str(v) for v in vals], dtype=str)
        arr = g.create_array(col, shape=(n,), dtype=data.dtype if data.dtype.kind != "U" else str,
                             chunks=(max(n, 1),), dimension_names=("point",), attributes=column_attrs(col))
        if n:
            arr[...] = data
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
        zarr.consolidate_metadata(os.fspath(path), zarr_format=3)


def plot_sweep(path, sweep: dict, rows: list[dict]) -> None:
    """Residual RMS and slots against the first parameter, one line per value of the others.

    Numeric values of the first parameter go on a numeric axis; a word among them (such as
    ``"auto"`` for lambda) has no place on it, so it is drawn apart: a dashed horizontal line in
    its series' colour, named in the legend, never joined to the numeric points. A parameter with
    no numeric value at all gets a categorical axis.
    """
    import matplotlib.pyplot as plt

    fig = sweep_figure(sweep, rows)
    fig.savefig(os.fspath(path), dpi=110)
    plt.close(fig)


def sweep_figure(sweep: dict, rows: list[dict]):
    """The matplotlib figure of :func:`plot_sweep` (not saved, not closed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sweep["keys"]
    first, rest = keys[0], keys[1:]

    def is_num(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    xs = list(dict.fromkeys(r[first] for r in rows))
    any_num = any(is_num(x) for x in xs)
    cats = {x: i for i, x in enumerate(xs)}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    lines: dict = {}
    for r in rows:
        lines.setdefault(tuple(r[k] for k in rest), []).append(r)
    styles = ("-", "--", ":", "-.")
    for n, (label, rs) in enumerate(lines.items()):
        name = ", ".join(f"{k}={v}" for k, v in zip(rest, label, strict=True)) or sweep["name"]
        colour = f"C{n % 10}"
        for ax, metric in zip(axes, ("residual_rms_nm", "slots"), strict=True):
            if any_num:
                num = sorted((r[first], r[metric]) for r in rs if is_num(r[first]))
                if num:
                    ax.plot(*zip(*num, strict=True), "o-", color=colour, label=name)
                for k, r in enumerate(r for r in rs if not is_num(r[first])):
                    ax.axhline(r[metric], color=colour, ls=styles[(k + 1) % len(styles)], lw=1.2,
                               label=f"{name}, {first}={r[first]}")
            else:
                ax.plot([cats[r[first]] for r in rs], [r[metric] for r in rs], "o", color=colour, label=name)
    for ax, yl in zip(axes, ("residual RMS [nm]", "slots to finish"), strict=True):
        ax.set_xlabel(first)
        ax.set_ylabel(yl)
        if not any_num:
            ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"sweep {sweep['name']}: {sweep['spec'].name}, target {sweep['target']}, {len(rows)} points")
    fig.tight_layout()
    return fig
