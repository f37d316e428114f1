"""The ``remnant`` command line. Commands stay thin; only here do errors become exit codes.

Exit codes: 0 success, 1 a run that ended without converging, 2 bad usage or
input (one line on stderr, no traceback).
"""

from __future__ import annotations

import json
import sys

import click


class UserError(click.ClickException):
    """Bad input from the user: one line on stderr, exit status 2."""

    exit_code = 2

    def show(self, file=None):
        click.echo(f"Error: {self.format_message()}", err=True, file=file)


def _dump_json(obj) -> None:
    click.echo(json.dumps(obj, indent=2, default=float))


class _Group(click.Group):
    """Turns the library's ``ValueError`` (bad input) into a one-line usage error."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            raise UserError(str(exc)) from None


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="remnant")
def cli():
    """remnant: simulate hysteretic deformable mirrors and their remnant control.

    \b
    Examples:
      remnant bench engine --quick
    """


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
@click.option("--repeats", type=click.IntRange(1), default=5, show_default=True, help="Repeats of every mode.")
@click.option("--quick", is_flag=True, help="Tiny sizes, to check that it runs (numbers mean nothing).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
def bench_engine_cmd(count, levels, repeats, quick, as_json):
    """Throughput of ActuatorBank.apply/pulse on 1 and 2 threads, against a NumPy relay grid.

    \b
    Workload: triangular pulse trains of 50 samples per pulse, streamed
    through apply() in blocks of 100 samples after one warm block; the same
    pulses through pulse() (one call per pulse) and pulse_train().
    Example:
      remnant bench engine --repeats 7
    """
    from .scale.bench import bench_engine, format_engine

    if quick:
        count, levels, repeats = min(count, 256), min(levels, 16), 1
    result = bench_engine(count=count, n=levels, repeats=repeats,
                          baseline_count=min(64, count), blocks=2 if quick else 10)
    if as_json:
        _dump_json(result)
    else:
        click.echo(format_engine(result))


def main(argv=None):
    """Console entry point: user errors (``ValueError``) become one line and exit 2."""
    try:
        cli.main(args=argv, prog_name="remnant", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("Aborted.", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    sys.exit(0)


if __name__ == "__main__":  # pragma: no cover
    main()
