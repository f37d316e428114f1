"""The ``remnant`` command line. Commands stay thin; only here do errors become exit codes.

Exit codes: 0 success, 1 a run that ended without converging, 2 bad usage or
input (one line on stderr, no traceback), 3 a bug in remnant (its traceback, and a request to report it),
130 interrupted by SIGINT (Ctrl-C) or SIGTERM (every command; a run's store is marked failed and can be resumed).
"""

from __future__ import annotations

import os
import sys

import click

from .._signals import EXIT_INTERRUPTED, ignore_cut_writes, interruptible
from ..errors import RemnantError
from ..preisach.identify.api import DEFAULT_RULES as _ID_DEFAULT_RULES
from ..preisach.identify.api import ROUNDS as _ID_ROUNDS
from ..preisach.identify.solvers import E_PRIORS as _ID_E_PRIORS
from ..preisach.identify.solvers import PRIORS as _ID_D_PRIORS
from .formatting import _dump_json, _format_value, _print_result

_ID_PRIORS = _ID_D_PRIORS + _ID_E_PRIORS


class UserError(click.ClickException):
    """Bad input from the user: one line on stderr, exit status 2."""

    exit_code = 2

    def show(self, file=None):
        click.echo(f"Error: {self.format_message()}", err=True, file=file)




class _Group(click.Group):
    """Turns the library's own errors (:mod:`remnant.errors`) and ``OSError`` into a one-line usage error.

    Any other exception is a bug and propagates with its traceback (see :func:`main`).
    """

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (RemnantError, OSError) as exc:
            raise UserError(str(exc)) from None


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="remnant")
def cli():
    """remnant: simulate hysteretic deformable mirrors and their remnant control.

    \b
    Examples:
      remnant paper --plot paper.png
      remnant bench engine --quick
    """
    import warnings

    warnings.showwarning = _show_warning  # one 'Warning: ...' line, not Python's file:line and source


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    click.echo(f"Warning: {message}", err=True)


@cli.group()
def bench():
    """Benchmarks. Speed is measured and reported, never asserted.

    \b
    Example:
      remnant bench engine --json
    """


@bench.command("engine")
@click.option("--count", type=click.IntRange(1), default=16384, show_default=True, help="Actuators.")
@click.option("--levels", type=click.IntRange(2), default=128, show_default=True, help="Preisach levels n.")
@click.option("--repeats", type=click.IntRange(1), default=5, show_default=True,
              help="Repeats of every mode (figures are their medians).")
@click.option("--quick", is_flag=True, help="Tiny sizes, to check that it runs (numbers mean nothing).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
def bench_engine_cmd(count, levels, repeats, quick, as_json):
    """Throughput of ActuatorBank.apply/pulse on 1 and 2 threads, against the b60b5c0 engine and a NumPy relay grid.

    \b
    Workload: triangular pulse trains of 50 samples per pulse, streamed
    through apply() in blocks of 100 samples after one warm block; the same
    pulses through pulse() (one call per pulse) and pulse_train().
    Figures are medians (min-max) of the repeats; a warning goes to stderr
    when they spread over 20 % or the host is busy.
    Example:
      remnant bench engine --repeats 7
    """
    from ..scale.bench import bench_engine, format_engine

    if quick:
        count, levels = min(count, 1024), min(levels, 16)
    result = bench_engine(count=count, n=levels, repeats=repeats, baseline_count=min(64, count),
                          blocks=2 if quick else 10, min_seconds=0.005 if quick else 0.05)
    _dump_json(result) if as_json else click.echo(format_engine(result))
    _bench_warnings(result)


def _bench_warnings(result: dict) -> None:
    for w in result.get("warnings", ()):
        click.echo(f"warning: {w}", err=True)


@bench.command("shaping")
@click.option("--array", default="giant-1024", show_default=True, help="Array file or shipped array.")
@click.option("--target", default="remnant=300", show_default=True, help="Target of the run.")
@click.option("--repeats", type=click.IntRange(1), default=5, show_default=True, help="Shaping runs (and replays).")
@click.option("--quick", is_flag=True, help="A tiny array, to check that it runs (numbers mean nothing).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
def bench_shaping_cmd(array, target, repeats, quick, as_json):
    """A shaping run's wall time against the engine alone on the same pulses (target: 3x or less).

    \b
    Every pulse of the run (driver pulses and the crosstalk pulses they cause)
    is replayed through the pulse kernel from a copy of the run's reset bank,
    warm and with nothing allocated in the timing. Medians (min-max) of the repeats.
    Example:
      remnant bench shaping --json
    """
    from ..scale.bench import bench_shaping, format_shaping

    result = bench_shaping(array="dm-32x32" if quick else array, target=target, repeats=repeats)
    _dump_json(result) if as_json else click.echo(format_shaping(result))
    _bench_warnings(result)


@bench.command("scaling")
@click.option("--max-actuators", type=click.IntRange(100), default=1_000_000, show_default=True,
              help="Largest size (sizes are powers of ten from 100).")
@click.option("--quick", is_flag=True, help="Sizes 100 and 1000 only (numbers mean nothing).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="PNG of throughput against actuators (log axes), one line per mode and threads.")
def bench_scaling_cmd(max_actuators, quick, as_json, plot_path):
    """Throughput of the sampled, pulse and shaping modes, 10^2..10^6 actuators, 1 and 2 threads.

    \b
    The NumPy relay-grid baseline runs up to 1000 actuators. Parallel
    efficiency = rate(2 threads) / (2 x rate(1 thread)).
    Example:
      remnant bench scaling --plot scaling.png
    """
    from ..scale.bench import bench_scaling, format_scaling, plot_scaling

    if plot_path:
        _check_writable(plot_path)
    top = 1000 if quick else max_actuators
    sizes = [10 ** k for k in range(2, 8) if 10 ** k <= top]
    result = bench_scaling(sizes=sizes, n=16 if quick else 128, pulses=4 if quick else 20)
    if plot_path:
        plot_scaling(result, plot_path)
        result["plot"] = plot_path
    _dump_json(result) if as_json else click.echo(format_scaling(result))


@bench.command("dask")
@click.option("--array", default="giant-1024", show_default=True, help="A segmented array.")
@click.option("--target", default="Z4=60", show_default=True,
              help="Target of the run (the default plans; remnant=NM skips the planning).")
@click.option("--workers", type=click.IntRange(1), default=2, show_default=True, help="Local worker processes.")
@click.option("--repeats", type=click.IntRange(1), default=5, show_default=True,
              help="Pairs of runs (threaded and Dask, alternating which goes first).")
@click.option("--quick", is_flag=True, help="A tiny array, to check that it runs (numbers mean nothing).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
def bench_dask_cmd(array, target, workers, repeats, quick, as_json):
    """The same segmented shaping run threaded against --dask local:N, as a ratio (target: 1.3x or less).

    \b
    Both include the mirror build and the planning; the cluster start and a
    warm-up are not counted. Every repeat checks the results are bit-equal.
    Medians (min-max) of the repeats.
    Example:
      remnant bench dask --json
    """
    from ..scale.bench import bench_dask, format_dask

    result = bench_dask(array="dm-32x32" if quick else array, target=target, workers=workers, repeats=repeats)
    _dump_json(result) if as_json else click.echo(format_dask(result))
    _bench_warnings(result)


@cli.command("sweep")
@click.argument("sweep_file", type=click.Path(dir_okay=False))
@click.option("--dask", "dask_address", default=None, metavar="local:N|tcp://HOST:PORT",
              help="Run the points as Dask tasks  [default: in this process]")
@click.option("--out", "out_path", type=click.Path(), default=None,
              help="Zarr group of the summary table  [default: SWEEP.zarr next to the file's name]")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="PNG of residual and slots per point  [default: SWEEP.png]")
@click.option("--overwrite", is_flag=True, help="Replace an existing table.")
@click.option("--json", "as_json", is_flag=True, help="Print the rows as JSON.")
def sweep_cmd(sweep_file, dask_address, out_path, plot_path, overwrite, as_json):
    """Run a grid of scenarios (lambda, drivers, policy, crosstalk, ...) and tabulate their metrics.

    \b
    SWEEP.toml: array = "...", target = "...", seed = 0, and [grid] with lists,
    e.g. lambda = [0.1, "auto"], policy = ["round-robin", "worst-first"].
    Example:
      remnant sweep examples/sweep-lambda.toml --dask local:2
    """
    import os

    from ..scale.distributed import dask_client, load_sweep, parse_dask, run_sweep

    sweep = load_sweep(sweep_file)
    stem = os.path.splitext(os.path.basename(sweep_file))[0]
    out_path = out_path or f"{stem}.zarr"
    plot_path = plot_path or f"{stem}.png"
    _check_writable(plot_path)
    if dask_address:
        parse_dask(dask_address)
        with dask_client(dask_address) as client:
            rows = run_sweep(sweep, client=client, out=out_path, overwrite=overwrite, plot=plot_path)
    else:
        rows = run_sweep(sweep, out=out_path, overwrite=overwrite, plot=plot_path)
    if as_json:
        _dump_json({"rows": rows, "table": out_path, "plot": plot_path})
        return
    cols = list(sweep["keys"]) + ["converged", "slots", "residual_rms_nm", "control_rms_nm", "energy_j"]
    click.echo("  ".join(f"{c:>14}" for c in cols))
    for r in rows:
        click.echo("  ".join(f"{r[c]:>14.4g}" if isinstance(r[c], float) else f"{str(r[c]):>14}" for c in cols))
    click.echo(f"{len(rows)} points; table {out_path}, plot {plot_path}")


def _number_or(value, word: str, option: str):
    """``value`` as a float, or ``word`` itself (or None); a one-line usage error otherwise."""
    if value is None or value == word:
        return value
    try:
        return float(value)
    except ValueError:
        raise UserError(f"{option} must be a number or '{word}', got {value!r}") from None


@cli.command("paper")
@click.option("--material", default="paper", show_default=True, metavar="paper|pnzt|M.npz",
              help="paper: the calibrated PZT of the paper; pnzt: identified from the measured loops; "
                   "M.npz: a material file (from `remnant identify --out M.npz`), run with the paper's I0 "
                   "and Q and lambda auto.")
@click.option("--rule", type=click.Choice(["fixed", "secant"]), default="fixed", show_default=True,
              help="Update law: the paper's fixed gain, or the safeguarded secant.")
@click.option("--lambda", "lam", default=None, help="Gain lambda, or 'auto' = 1/max(Gamma^Q)  [paper: 0.28]")
@click.option("--target", type=float, default=None, help="Desired remnant gamma_d in nm  [paper: 250]")
@click.option("--pulses", type=click.IntRange(1, 100000), default=None, help="Pulses in the train  [paper: 20]")
@click.option("--w0", type=float, default=None, help="First amplitude w_0 in V  [paper: 500]")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, writable=True), default=None,
              help="Write a Fig. 3-like PNG here.")
@click.option("--tol", type=click.FloatRange(min=0, min_open=True), default=1.0, show_default=True,
              help="Success: |e_k| <= tol nm at some pulse; otherwise the command exits 1.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def paper_cmd(material, rule, lam, target, pulses, w0, plot_path, tol, as_json):
    """Run the paper's simulation: recursive remnant control of a butterfly PZT actuator.

    \b
    Paper material and its I0, lambda = 0.28, gamma_d = 250 nm, w0 = 500 V,
    tau = 1 s, 20 pulses, then the input is held at zero.
    With --material pnzt the material identified from the measured PNZT loops
    runs with its own I0, Q and defaults (target -1026.7 nm, lambda auto,
    w0 800 V, 100 pulses).

    It exits 1 when |e_k| never reaches --tol (1 nm): so does the paper's own
    20-pulse run of Fig. 3, which ends near -7 nm; --pulses 40 reaches 1 nm.

    \b
    Examples:
      remnant paper --plot paper.png
      remnant paper --rule secant --json
      remnant paper --material pnzt
      remnant paper --material m.npz --pulses 40
    """
    from ..paper import plot_paper, run_paper, scenario_for

    sc = scenario_for(material, rule=rule, lam=_number_or(lam, "auto", "--lambda"), target=target, pulses=pulses,
                      w0=w0)
    if plot_path:
        _check_writable(plot_path)
    result = run_paper(sc)
    for w in result.warnings:
        click.echo(f"warning: {w}", err=True)
    if plot_path:
        plot_paper(result, plot_path)
    n_tol = 0 if abs(result.error[0]) <= tol else result.pulses_to(tol)
    if as_json:
        _dump_json(result.as_json())
        if n_tol < 0:
            sys.exit(1)
        return
    click.echo(f"material {result.material.name}: Gamma2+^Q = {result.gamma_2plus:.3f}, "
               f"Gamma1-^Q = {result.gamma_1minus:.3f}, gamma in [{result.gamma_min:.2f}, {result.gamma_max:.2f}] nm")
    click.echo(f"lambda = {result.lam:.4g} (bound {result.lambda_bound:.4g}), rule {sc.rule}, "
               f"gamma_d = {result.gamma_d:g} nm")
    click.echo(f"{'k':>3} {'w_k [V]':>10} {'remnant [nm]':>13} {'e_k [nm]':>10}")
    for k in range(sc.pulses + 1):
        wk = f"{result.w[k]:10.2f}" if k < sc.pulses else " " * 10
        click.echo(f"{k:>3} {wk} {result.remnant[k]:13.3f} {result.error[k]:10.3f}")
    if plot_path:
        click.echo(f"figure written to {plot_path}")
    if n_tol >= 0:
        click.echo(f"|e| <= {tol:g} nm after {n_tol} pulses")
    else:
        click.echo(f"|e| never reached {tol:g} nm in {sc.pulses} pulses (|e_{sc.pulses}| = "
                   f"{abs(result.error[-1]):.3g} nm)")
        sys.exit(1)


class _Progress:
    """One status line on stderr, rewritten after every chunk (only on a terminal)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.t0 = None
        self.planned = False

    def __call__(self, run, block):
        import time

        if not self.enabled or block.slot.size == 0:
            return
        self.t0 = self.t0 or time.perf_counter()
        n = run.mirror.channels
        conv = int(block.converged[-1])
        bar_w = 24
        fill = int(bar_w * conv / max(n, 1))
        click.echo(f"\r[{'#' * fill}{'.' * (bar_w - fill)}] slot {int(block.slot[-1]):>7}  converged {conv:>7}/{n}"
                   f"  rms {float(block.rms_error[-1]):8.3f} nm  {time.perf_counter() - self.t0:6.1f} s",
                   err=True, nl=False)

    def planning(self, done, total, stage):
        """The plan's bounded least squares: blocks (segments) solved in this pass."""
        if self.enabled:
            click.echo(f"\rplanning: {stage} {done:>5}/{total} segments", err=True, nl=False)
            self.planned = True

    def close(self):
        if self.enabled and (self.t0 is not None or self.planned):
            click.echo("", err=True)


def _run_local(spec, target, seed, clamp, traced, out_path, no_store, overwrite, rrd_path, spawn, connect, quiet,
               as_json, checkpoint_every=None):
    """`remnant run` in this process, with the store and viewer as observers."""
    from ..io.observers import Broadcast
    from ..shaping import shape

    store = out_path if out_path and not no_store else None
    if store and rrd_path and os.path.abspath(rrd_path) == os.path.abspath(store):
        raise UserError(f"--rrd and --out name the same path {store}: give the recording another name, "
                        f"e.g. --rrd {os.path.splitext(store)[0]}.rrd")
    with _store_lock(store):  # one writer per store, held for the whole run (before --overwrite empties it)
        observers = []
        if store:
            from ..io.record import ZarrRecorder

            observers.append(ZarrRecorder(store, overwrite=overwrite, checkpoint_seconds=checkpoint_every))
        if rrd_path or spawn or connect:
            if rrd_path:
                _check_writable(rrd_path)
            from ..io.viewer import RerunViewer

            observers.append(RerunViewer(rrd=rrd_path, spawn=spawn, connect=connect))
        progress = _Progress(enabled=not quiet and not as_json and sys.stderr.isatty())
        with Broadcast(observers) as obs:
            try:
                return shape(spec, target, seed=seed, observer=obs, progress=progress, clamp_target=clamp,
                             traced=traced)
            except KeyboardInterrupt as exc:
                progress.close()
                raise _interrupted(exc, store) from None
            except OSError as exc:  # a full disk, an I/O error: one line, the store marked failed
                raise _os_error(exc, store) from None
            finally:
                progress.close()


def _store_lock(store):
    """The store's one-writer lock (:mod:`remnant.io.lock`), or nothing when there is no store."""
    import contextlib

    if not store:
        return contextlib.nullcontext()
    from ..io.lock import StoreLock

    return StoreLock(store)


class Interrupted(click.ClickException):
    """A run ended by SIGINT or SIGTERM: one line, the resume hint, exit status 130 for every command."""

    exit_code = EXIT_INTERRUPTED

    def show(self, file=None):
        click.echo(f"Interrupted: {self.format_message()}", err=True, file=file)


def _interrupted(exc: KeyboardInterrupt, store) -> Interrupted:
    """The one-line :class:`Interrupted` for ``exc``; the warnings of writes it cut short are ignored from now on.

    (:func:`remnant._signals.ignore_cut_writes`: the signal handler did so already; an interrupt that did not
    come through it, such as a test's ``KeyboardInterrupt``, is handled alike.)
    """
    from .._signals import signal_name

    ignore_cut_writes()
    sig = signal_name(getattr(exc, "signum", 2))
    if store:
        return Interrupted(f"{sig}; the store {store} is marked failed; continue it with `remnant resume {store}`")
    return Interrupted(sig)


def _os_error(exc: OSError, store) -> UserError:
    """An environment error during a run (ENOSPC, EIO, ...): what happened, the store's state, what to do."""
    if not store:
        return UserError(str(exc))
    from ..io.checkpoints import read_checkpoint_pointer

    try:
        resumable = read_checkpoint_pointer(store) is not None
    except (OSError, ValueError):
        resumable = False
    then = (f"once that is mended (space freed, device back) continue it with `remnant resume {store}`" if resumable
            else "it stopped before its first checkpoint: run it again once that is mended")
    return UserError(f"the run stopped: {exc}; the store {store} is marked failed; {then}")


def _run_dask(spec, target, seed, clamp, address, segments_per_task, out_path, overwrite):
    """`remnant run --dask`: one Dask task per group of segments (remnant.scale.distributed)."""
    from ..scale.distributed import dask_client, parse_dask, shape_dask

    parse_dask(address)  # bad address: exit 2 before any cluster starts
    with _store_lock(out_path):
        if out_path:
            from ..io.paths import check_store_target

            check_store_target(out_path, overwrite)
        try:
            with dask_client(address) as client:
                return shape_dask(spec, target, seed, client=client, store=out_path, overwrite=overwrite,
                                  group_segments=segments_per_task, clamp_target=clamp)
        except OSError as exc:
            raise UserError(f"cannot use the Dask scheduler {address}: {exc}") from None
        except KeyboardInterrupt as exc:
            raise _interrupted(exc, out_path) from None


#: CPU seconds a cold default ``remnant run`` (dm-32x32, fresh ``NUMBA_CACHE_DIR``) spent compiling each
#: group of kernels, timed with numba's compile events on the 2-core host, 2026-12-22 (12.9 CPU s of
#: compiling in all): the slot loop with its law and sensor (``_run_segment``: with ``_approach``,
#: ``_reading``, ``_sense_many``), the engine's serial pulse body with its output and general moves
#: (``_pulse_py``: ``_move_py``, ``_pulse_general``, ``_push_cell``, ``_output_py``), its sampled kernel
#: (``_apply_py``, the serial body: the trace replay runs on one thread, so a default run never compiles
#: the parallel one). The slot loop's prefetch passes added 0.1-0.3 s to its group (later on 2026-12-22).
#: About the wall time on a quiet host, more on a busy one. The cold-cache line adds up the cold groups
#: (named by their Python function).
COLD_COMPILE_S = {"_run_segment": 6.8, "_pulse_py": 4.9, "_apply_py": 1.1}


def _cold_cache_note() -> None:
    """One line on stderr when numba's cache cannot serve a run's kernels yet (the first run compiles them)."""
    from .._jit import uncached
    from ..control.scheduler import _run_segment
    from ..preisach import kernels as K

    cold = uncached(_run_segment, K._pulse_rows, K._apply_rows)
    if cold:
        secs = sum(COLD_COMPILE_S.get(name, 0.0) for name in cold)
        click.echo(f"compiling kernels (first run only, about {secs:.0f} s)", err=True)


@cli.command("run")
@click.argument("array", required=False)
@click.option("--target", default=None, help="Zernike terms like Z4=100,Z7=-30 (nm RMS over the optical "
              "pupil, Noll normalisation), remnant=NM, a height map (.npy/.csv/.png@PV) "
              "or a channel CSV  [default: the array's surface.target, else Z4=100]")
@click.option("--out", "out_path", type=click.Path(), default=None,
              help="Zarr run store to write  [default: run.zarr]")
@click.option("--no-store", is_flag=True, help="Write no run store.")
@click.option("--overwrite", is_flag=True, help="Replace an existing run store.")
@click.option("--rrd", "rrd_path", type=click.Path(dir_okay=False), default=None,
              help="Save a Rerun recording here  [default with no ARRAY: run.rrd]")
@click.option("--view", "spawn", is_flag=True, help="Spawn the Rerun viewer (needs a display).")
@click.option("--connect", default=None, metavar="URL", help="Stream to a running Rerun viewer.")
@click.option("--rule", type=click.Choice(["fixed", "secant"]), default=None, help="Override the array's rule.")
@click.option("--policy", type=click.Choice(["round-robin", "worst-first"]), default=None,
              help="Override the array's scheduler policy.")
@click.option("--tol", type=click.FloatRange(min=0, min_open=True), default=None, metavar="NM",
              help="Override the array's tolerance controller.tol_nm: a channel converges at |e| <= NM.")
@click.option("--max-pulses", "max_pulses", type=click.IntRange(1), default=None,
              help="Override the array's controller.max_pulses (pulses a channel may take).")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True, help="Sensor noise seed.")
@click.option("--clamp", is_flag=True,
              help="Run a target beyond reach anyway: clamp per-channel targets into reach, and run a surface "
                   "target whose reach loss exceeds 50 % (without it such a target exits 2 and names the "
                   "largest amplitude within that rule).")
@click.option("--dead", type=click.FloatRange(0, 0.5), default=None, metavar="FRACTION",
              help="Fault injection: this fraction of stuck actuators (seeded by faults.seed).")
@click.option("--fail-driver", "fail_driver", type=click.IntRange(0), multiple=True,
              help="Fault injection: this driver fails (repeatable); its channels are rewired if allowed.")
@click.option("--dropout", type=click.FloatRange(0, 1, max_open=True), default=None,
              help="Fault injection: probability that a sensor reading is missing.")
@click.option("--outliers", type=click.FloatRange(0, 1, max_open=True), default=None,
              help="Fault injection: probability that a reading is off by sensor.outlier_nm.")
@click.option("--noise", type=click.FloatRange(0), default=None, help="Sensor noise in nm (overrides the array).")
@click.option("--sensor", "sensor_kind", default=None, metavar="KIND",
              help="Override the array's sensor.kind: remnant (each channel's remnant), wavefront (the surface "
                   "on the pupil pixels through a sparse reconstructor); slopes is not implemented.")
@click.option("--trace", "trace", default=None, metavar="CH,CH,...",
              help="Channels whose u(t), y(t) are sampled  [default: centre and a few towards the edge]")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with the result.")
@click.option("--quiet", is_flag=True, help="No progress line.")
@click.option("--dask", "dask_address", default=None, metavar="local:N|tcp://HOST:PORT",
              help="Run the segments as Dask tasks: a LocalCluster of N worker processes, or an existing "
                   "scheduler. The result equals the single-process run bit for bit.")
@click.option("--checkpoint-every", "checkpoint_every", type=click.FloatRange(min=0, min_open=True), default=2.0,
              show_default=True, metavar="SECONDS",
              help="Checkpoint the store at the first chunk boundary after this much wall time (and after "
                   "every written shard), so `remnant resume` continues from there.")
@click.option("--segments-per-task", type=click.IntRange(1), default=None,
              help="With --dask: segments per task  [default: about two tasks per worker]")
def run_cmd(array, target, out_path, no_store, overwrite, rrd_path, spawn, connect, rule, policy, tol, max_pulses,
            seed, clamp, dead, fail_driver, dropout, outliers, noise, trace, as_json, quiet, dask_address=None,
            segments_per_task=None, sensor_kind=None, checkpoint_every=2.0):
    """Shape a mirror: reset, solve remnant targets, multiplexed recursive control.

    With no ARRAY it runs the embedded default, dm-32x32 with a defocus
    target (Z4=100), and writes run.zarr and run.rrd. ARRAY is a TOML file or
    the name of a shipped array (see `remnant arrays`).

    A surface target is fitted within each channel's reach (bounded least
    squares); the channels held at a bound are reported ("at their reach
    limit", `unreachable` in --json). A target whose reach loss, the share
    of the shape the actuator grid could make that the bounds take away
    (RMS), exceeds 50 % is refused up front (exit 2) with the largest
    amplitude of the same shape within that rule; --clamp runs it anyway.

    \b
    Exit status: 0 converged, 1 ended without converging, 2 bad input.
    Examples:
      remnant run
      remnant run hdm-64x64 --target Z4=80,Z7=-20 --policy worst-first --json
      remnant run giant-1024 --target remnant=300 --dask local:2 --out giant.zarr
    """
    from ..mirror.arrayfile import load_array

    traced = None
    if trace:
        try:
            traced = [int(x) for x in trace.split(",") if x.strip()]
        except ValueError:
            raise UserError(f"--trace takes channel numbers like 0,12,40, got {trace!r}") from None
    default = array is None
    spec = load_array(array or "dm-32x32")
    target = target or spec.surface.get("target") or "Z4=100"
    changes = {k: v for k, v in (("rule", rule), ("policy", policy), ("tol_nm", tol), ("max_pulses", max_pulses))
               if v is not None}
    faults = {k: v for k, v in (("dead_fraction", dead), ("failed_drivers", list(fail_driver) or None))
              if v is not None}
    sensor = {k: v for k, v in (("dropout", dropout), ("outliers", outliers), ("noise_nm", noise),
                                ("kind", sensor_kind)) if v is not None}
    if changes or faults or sensor:
        spec = spec.with_changes(controller=changes, faults=faults, sensor=sensor)
    if out_path is None and not no_store:
        out_path = "run.zarr"
    _cold_cache_note()
    if dask_address is not None:
        if spec.sensor["kind"] != "remnant":
            raise UserError(f"sensor.kind = {spec.sensor['kind']!r} runs in one process only; drop --dask")
        if rrd_path or spawn or connect or trace:
            raise UserError("--dask writes the run store only: drop --rrd/--view/--connect/--trace "
                            "(replay the store with `remnant view`)")
        result = _run_dask(spec, target, seed, clamp, dask_address, segments_per_task,
                           None if no_store else out_path, overwrite)
    else:
        if rrd_path is None and default:
            rrd_path = "run.rrd"
        result = _run_local(spec, target, seed, clamp, traced, out_path, no_store, overwrite, rrd_path, spawn,
                            connect, quiet, as_json, checkpoint_every)
    _print_result(result, spec.name, as_json, store=None if no_store else out_path, rrd=rrd_path)


@cli.command("arrays")
def arrays_cmd():
    """List the shipped actuator arrays and what they are.

    \b
    Example:
      remnant arrays
    """
    from ..mirror.arrayfile import shipped_arrays

    rows = shipped_arrays()
    width = max(len(n) for n, _ in rows)
    for name, desc in rows:
        click.echo(f"{name:<{width}}  {desc}")


def _check_writable(path) -> None:
    """Fail early, before any work, when an output file cannot be written."""
    from ..io.paths import check_writable

    check_writable(path)


# -- run stores: inspect and view ------------------------------------------------------------




@cli.command("inspect")
@click.argument("store", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
@click.option("--no-read", "no_read", is_flag=True,
              help="Check only that every committed chunk file is there, without reading the store back "
                   "(for a big store; `remnant verify` reads it all).")
def inspect_cmd(store, as_json, no_read=False):
    """Summarize a run store (RUN.zarr): status, array, sizes, convergence, residual.

    \b
    Status is 'running' for a run that is going on or died without finishing,
    'complete' or 'failed' (with the reason) once it ended. The store is
    verified first (as `remnant verify` does): a damaged one is refused with
    exit 2, naming the damaged arrays.
    Examples:
      remnant inspect run.zarr
      remnant inspect run.zarr --json
    """
    from ..io.integrity import StoreDamagedError, verify_run_store
    from ..io.lock import active_writer
    from ..io.record import open_run

    st = open_run(store)
    writer = active_writer(st.path)  # a run writing it now: its files change under a check, so none is made
    damage = [] if writer else verify_run_store(st.path, read=not no_read)
    if damage:
        raise StoreDamagedError(st.path, damage, f"`remnant verify {store}` lists every damaged array")
    info = st.describe()
    if writer:
        info["verified"] = f"no: being written by pid {writer.get('pid')} on {writer.get('host')}"
    if as_json:
        _dump_json(info)
        return
    rows = [("status", info["status"] + (f" ({info['reason']})" if info.get("reason") else "")),
            ("array", info["array"]), ("channels", info["channels"]), ("drivers", info["drivers"]),
            ("tau [s]", info["tau_s"]), ("seed", info["seed"]), ("slots", info["slots"]),
            ("snapshots", info["snapshots"]), ("traced channels", info["traced_channels"])]
    optional = [("pulses", "pulses"), ("converged", "converged"), ("channels converged", "channels_converged"),
                ("target RMS [nm]", "target_rms_nm"), ("residual RMS [nm]", "residual_rms_nm"),
                ("residual PV [nm]", "residual_pv_nm"), ("max |e| [nm]", "max_abs_error_nm"),
                ("mirror time [s]", "mirror_time_s"), ("energy [J]", "energy_j"), ("  reset [J]", "energy_reset_j"),
                ("  pulses [J]", "energy_pulses_j"), ("  crosstalk [J]", "energy_crosstalk_j"), ("wall [s]", "wall_s"),
                ("re-entries", "reentries"), ("unreachable", "unreachable"),
                ("last slot", "last_slot"), ("RMS after last slot [nm]", "last_rms_error_nm"),
                ("converged after last slot", "last_converged"), ("checkpoint at slot", "checkpoint_slot"),
                ("started", "started_at"), ("finished", "finished_at"), ("verified", "verified")]
    rows += [(label, info[key]) for label, key in optional if info.get(key) is not None]
    rows += [("scenario", info["scenario"]), ("versions", info["versions"])]
    width = max(len(label) for label, _ in rows)
    click.echo(f"run store {info['path']}")
    for label, value in rows:
        click.echo(f"  {label:<{width}}  {_format_value(value)}")


@cli.command("view")
@click.argument("store", type=click.Path())
@click.option("--rrd", type=click.Path(dir_okay=False), default=None,
              help="Save a Rerun recording here (no viewer needed); open it with `rerun FILE.rrd`.")
@click.option("--view", "spawn", is_flag=True, help="Spawn the Rerun viewer (needs a display).")
@click.option("--connect", default=None, metavar="URL",
              help="Stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.")
def view_cmd(store, rrd, spawn, connect):
    """Replay a run store (RUN.zarr) into Rerun: a .rrd file, a new viewer, or a running one.

    \b
    With no option it spawns the viewer (when there is a display).
    Examples:
      remnant view run.zarr --rrd run.rrd && rerun run.rrd
      remnant view run.zarr --view
      remnant view run.zarr --connect rerun+http://127.0.0.1:9876/proxy
    """
    import warnings

    from ..io.record import open_run
    from ..io.viewer import RerunViewer, display_available, replay

    run = open_run(store)  # missing or not a run store: exit 2 before any viewer starts
    if not (rrd or spawn or connect):
        spawn = True
    if spawn and not (rrd or connect) and not display_available():
        raise UserError("no display (DISPLAY and WAYLAND_DISPLAY are unset): pass --rrd FILE.rrd and open it "
                        "with `rerun FILE.rrd`, or --connect URL")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        viewer = RerunViewer(rrd=rrd, spawn=spawn, connect=connect)
        try:
            if not viewer.enabled:
                raise UserError("nothing to show the run in: " + ("; ".join(viewer.messages) or "no output"))
            n = replay(store, viewer)
        finally:
            viewer.close()
    for w in caught:
        click.echo(f"Warning: {w.message}", err=True)
    click.echo(f"replayed {n} slots and {run.n_snapshots} snapshots of {store} (status {run.status})")
    if rrd and viewer.complete:
        click.echo(f"recording saved to {rrd}; open it with `rerun {rrd}`")
    elif rrd:
        raise UserError(f"the recording is incomplete: it was left as {viewer.partial}; check the free space and "
                        f"run `remnant view` again")


# -- identify: Preisach weights from measured loops --------------------------------------------


@cli.command("identify")
@click.argument("loops", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--levels", type=click.IntRange(2, 512), default=64, show_default=True, help="Preisach levels n.")
@click.option("--method", type=click.Choice(["auto", "smooth", "ridge", "lstsq", "nnls", "bounded"]), default="auto",
              show_default=True, help="Solver (see remnant.preisach.identify).")
@click.option("--prior", type=click.Choice(list(_ID_PRIORS)), default=None,
              help="auto only: fix the prior on the density (grad, curv, ridge) or on the Everett function "
                   "(egrad, ecurv); its lam is still chosen by cross-validation  [default: chosen too]")
@click.option("--rules", type=click.Choice(list(_ID_ROUNDS)), default=None,
              help=f"auto only: the selection rules of an evaluation round (README, Identification)  "
                   f"[default: {_ID_DEFAULT_RULES}]")
@click.option("--lam", default=None,
              help="Prior weight (auto, smooth: 'cv', from the loops) or ridge weight (ridge: 0.1), or 'cv'.")
@click.option("--design", type=click.Choice(["cell", "relay"]), default="cell", show_default=True,
              help="Engine cells, or relays at the cell centres (Groningen).")
@click.option("--umin", type=float, default=None, help="Grid lower end in V  [default: min V of the loops]")
@click.option("--umax", type=float, default=None, help="Grid upper end in V  [default: max V of the loops]")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="Material file (.npz).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Write a PNG of measured vs fitted loops.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def identify_cmd(loops, levels, method, prior, rules, lam, design, umin, umax, out_path, plot_path, as_json):
    """Identify Preisach weights from measured periodic loops and save the material.

    \b
    Each LOOP.csv holds one period: '#' comments, the header
    'voltage_V,displacement_nm', one sample per line. Every loop gets its
    own output offset; the unknown initial state is handled by running the
    period twice and fitting the second (see remnant.preisach.identify).
    Every setting of the default 'auto' method is chosen from the given
    loops by cross-validation, and the held-out error of the whole
    procedure (nested cross-validation; nm and % of span, per fold, mean,
    spread) is printed as the fit's uncertainty.
    Example:
      remnant identify pnzt-loop-1300V.csv pnzt-loop-1400V.csv pnzt-loop-1600V.csv \\
          --out pnzt.npz --plot fit.png --json
    """
    from ..preisach.identify import identify
    from ..preisach.identify.report import plot, text

    for p in [out_path] + ([plot_path] if plot_path else []):
        _check_writable(p)
    if (umin is None) != (umax is None):
        raise UserError("give both --umin and --umax, or neither")
    if rules is not None and method != "auto":
        raise UserError(f"--rules applies to --method auto only, not {method}")
    grid = None if umin is None else (umin, umax)
    res = identify(list(loops), levels=levels, method=method, lam=_number_or(lam, "cv", "--lam"), grid=grid,
                   design=design, prior=prior, rules=rules,
                   progress=lambda line: click.echo(f"identify: {line}", err=True))
    res.material.save(out_path)
    if plot_path:
        plot(res, plot_path)
    if as_json:
        out = res.to_dict()
        out["out"] = str(out_path)
        if plot_path:
            out["plot"] = str(plot_path)
        _dump_json(out)
    else:
        for line in text(res, out_path, plot_path):
            click.echo(line)


# -- verify: is a run store whole? ---------------------------------------------------------------


@cli.command("verify")
@click.argument("store", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def verify_cmd(store, as_json):
    """Check a run store (RUN.zarr): every committed chunk present and its CRC-32C intact.

    \b
    A finished store is checked against the list of chunks written at its end,
    a running, failed or interrupted one against its last checkpoint's; every
    array is read back. One line per damaged array.
    Exit status: 0 intact, 2 damaged (or not a run store).
    Example:
      remnant verify run.zarr
    """
    import time

    from ..io.integrity import verify_run_store
    from ..io.lock import active_writer
    from ..io.record import open_run

    st = open_run(store)
    writer = active_writer(st.path)
    if writer:
        raise UserError(f"run store {store} is being written by pid {writer.get('pid')} on {writer.get('host')} "
                        f"(since {writer.get('started_at')}): verify it once that run has ended")
    t0 = time.perf_counter()
    damage = verify_run_store(st.path)
    wall = time.perf_counter() - t0
    if as_json:
        _dump_json({"store": store, "status": st.status, "ok": not damage, "seconds": round(wall, 3),
                    "damage": [{"array": d.array, "problem": d.problem} for d in damage]})
    else:
        for d in damage:
            click.echo(f"damaged: {d}")
        if not damage:
            click.echo(f"{store}: intact (status {st.status}; checked in {wall:.2f} s)")
    if damage:
        raise UserError(f"run store {store} is damaged ({len(damage)} array(s)); "
                        + ("`remnant resume --force` may continue it from an intact checkpoint"
                           if st.status != "complete" or st.has("checkpoint") else "run it again"))


# -- resume: continue a run store from its last checkpoint -------------------------------------


@cli.command("resume")
@click.argument("store", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with the result.")
@click.option("--quiet", is_flag=True, help="No progress line.")
@click.option("--force", is_flag=True,
              help="Resume a store that reads complete but still holds a checkpoint, or pass over a damaged "
                   "last checkpoint for the previous one.")
@click.option("--checkpoint-every", "checkpoint_every", type=click.FloatRange(min=0, min_open=True), default=None,
              metavar="SECONDS", help="Wall-time checkpoint interval  [default: the run's]")
def resume_cmd(store, as_json, quiet, force, checkpoint_every):
    """Continue a run store (RUN.zarr) that died or was interrupted, from its last checkpoint.

    \b
    The mirror is rebuilt from the array text and scenario kept in the store;
    the run goes on with the same chunks and snapshots, so the finished store
    equals the one an uninterrupted run with the same seed writes.
    The checkpoint, and the rows it committed, are verified first: a lost, cut
    or altered chunk is refused (exit 2, naming the array); --force then
    resumes from the previous checkpoint when that one is intact.
    Exit status: 0 converged, 1 ended without converging, 2 a complete store,
    no checkpoint, a damaged store, or not a run store.
    Examples:
      remnant resume run.zarr
      remnant resume run.zarr --force
    """
    from ..io.record import open_run
    from ..shaping import resume_run

    open_run(store)  # missing or not a run store: exit 2
    progress = _Progress(enabled=not quiet and not as_json and sys.stderr.isatty())
    try:
        with _store_lock(store):  # no other run or resume may write it meanwhile
            kw = {} if checkpoint_every is None else {"checkpoint_seconds": checkpoint_every}
            result = resume_run(store, progress=progress, force=force, **kw)
    except KeyboardInterrupt as exc:
        progress.close()
        raise _interrupted(exc, store) from None
    except OSError as exc:
        raise _os_error(exc, store) from None
    finally:
        progress.close()
    if result is None:
        status = open_run(store).status
        if as_json:
            _dump_json({"store": store, "status": status, "finalized": True})
        else:
            click.echo(f"{store}: the run had ended; its store is now marked {status}")
        return
    _print_result(result, f"resumed {store}", as_json, store=store, store_in_json=True)


BUG_REPORT = ("This is a bug in remnant, not a problem with your input: please report it with the command "
              "line and the traceback above.")


def main(argv=None):
    """Console entry point: user errors (:mod:`remnant.errors`, ``OSError``) become one line and exit 2.

    Anything else is a bug: its traceback, a line asking to report it, exit 3.
    """
    try:
        with interruptible():  # SIGTERM (a batch scheduler's stop) ends a run like Ctrl-C
            cli.main(args=argv, prog_name="remnant", standalone_mode=False)
    except (click.exceptions.Abort, KeyboardInterrupt):  # (a signal's handler has ignored its cut writes already)
        click.echo("Interrupted.", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except Exception:
        import traceback

        traceback.print_exc()
        click.echo(BUG_REPORT, err=True)
        sys.exit(3)
    sys.exit(0)
