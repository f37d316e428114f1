"""How the command line prints: JSON, store attributes, and the one summary of a run or a resumed run."""

from __future__ import annotations

import json
import os
import sys

import click

__all__ = ["_dump_json", "_format_value", "_print_result", "_not_converged"]


def _dump_json(obj) -> None:
    click.echo(json.dumps(obj, indent=2, default=float))


def _format_value(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return json.dumps(v, default=str)
    return "" if v is None else str(v)


def _count(n: int, one: str, many: str | None = None) -> str:
    """``1 driver``, ``8 drivers``: a count with its noun in the right number."""
    return f"{n} {one if n == 1 else (many or one + 's')}"


def _print_result(result, title: str, as_json: bool, store=None, rrd=None, store_in_json: bool = False) -> None:
    """The one printer of a run's (or a resumed run's) result: JSON or text; exit 1 unless it converged."""
    out = result.as_json()
    if as_json:
        if store_in_json:
            out["store"] = store
        _dump_json(out)
    else:
        state = "converged" if result.converged else "did NOT converge"
        click.echo(f"{title}: {_count(result.channels, 'channel')}, {_count(result.drivers, 'driver')}: {state} in "
                   f"{_count(result.slots, 'slot')} ({result.mirror_time_s:.3g} s of mirror time), "
                   f"{_count(result.pulses, 'pulse')}, "
                   f"{_count(result.reentries, 'crosstalk re-entry', 'crosstalk re-entries')}")
        click.echo(f"target RMS {result.target_rms_nm:.3f} nm; residual RMS {result.residual_rms_nm:.3f} nm "
                   f"(PV {result.residual_pv_nm:.3f}) = fitting {result.fit_rms_nm:.3f} nm (grid alone "
                   f"{result.grid_fit_rms_nm:.3f}) + control {result.control_rms_nm:.3f} nm")
        click.echo(f"max |e| {result.max_abs_error_nm:.3f} nm, {result.unreachable} channels at their reach limit, "
                   f"energy {result.energy_j:.4g} J (reset {result.energy_reset_j:.4g}, pulses "
                   f"{result.energy_pulses_j:.4g}, crosstalk {result.energy_crosstalk_j:.4g}), "
                   f"wall {result.wall_s:.2f} s")
        if result.sensor != "remnant":
            rc = result.reconstructor
            click.echo(f"{result.sensor} sensor: estimated max |e| {result.estimated_max_abs_error_nm:.3f} nm (true "
                       f"{result.max_abs_error_nm:.3f}); surface max {result.surface_max_nm:.3f} nm against "
                       f"{result.surface_tol_nm:.3f} ({'within' if result.surface_converged else 'NOT within'}); "
                       f"reconstructor {rc.get('nnz', 0)} entries, leak {rc.get('leak', 0.0):.3f}, "
                       f"built in {rc.get('build_s', 0.0):.2f} s")
        for note in result.notes:
            click.echo(f"note: {note}")
        f = result.faults
        if f.get("dead") or f.get("orphaned"):
            click.echo(f"faulty channels: dead {f['dead']}, unpulsed {f['orphaned']}")
        if store:
            click.echo(f"store: {store}  (remnant inspect {store})")
        if rrd:
            from ..io.viewer import PARTIAL_SUFFIX

            if os.path.exists(rrd + PARTIAL_SUFFIX):
                click.echo(f"recording: incomplete, left as {rrd}{PARTIAL_SUFFIX}", err=True)
            else:
                click.echo(f"recording: {rrd}  (rerun {rrd})")
    if not result.converged:
        _not_converged(result)


def _not_converged(result) -> None:
    """The summary of a run that ended without converging (stderr), then exit status 1."""
    import numpy as np

    bad = np.flatnonzero((result.status == 0) | (result.status == 2))
    if not bad.size and not result.surface_converged:
        click.echo(f"every channel's estimate is within tol, but the surface is not: max {result.surface_max_nm:.3f} "
                   f"nm over the pupil against controller.surface_tol x target PV = {result.surface_tol_nm:.3f} nm "
                   f"(max |e| {result.max_abs_error_nm:.3f} nm)", err=True)
        sys.exit(1)
    names = ", ".join(str(int(c)) for c in bad[:20]) + (", ..." if bad.size > 20 else "")
    click.echo(f"{bad.size} of {result.channels} channels did not reach |e| <= tol within their pulse limit "
               f"(channels {names}; max |e| {result.max_abs_error_nm:.3f} nm)", err=True)
    sys.exit(1)
