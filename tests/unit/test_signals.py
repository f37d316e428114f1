"""SIGTERM and SIGINT both raise Interrupted inside `interruptible`, and `finally` blocks run."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from remnant._signals import EXIT_INTERRUPTED, Interrupted, interruptible, signal_name

CHILD = textwrap.dedent("""
    import sys, time
    from remnant._signals import Interrupted, interruptible
    try:
        with interruptible():
            print("ready", flush=True)
            time.sleep(60)
    except Interrupted as exc:
        print("interrupted", exc.signum, flush=True)
    finally:
        print("cleaned", flush=True)
""")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_raises_interrupted_and_cleanup_runs(sig):
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(__file__), "..", "..", "src")
    env["PYTHONPATH"] = os.path.abspath(src) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True, env=env)
    assert p.stdout.readline().strip() == "ready"
    p.send_signal(sig)
    out = p.communicate(timeout=30)[0].split("\n")
    assert out[0] == f"interrupted {int(sig)}" and out[1] == "cleaned"
    assert p.returncode == 0


def test_handlers_are_restored_and_interrupted_is_a_keyboard_interrupt():
    before = signal.getsignal(signal.SIGTERM)
    with interruptible():
        assert signal.getsignal(signal.SIGTERM) is not before
    assert signal.getsignal(signal.SIGTERM) is before
    exc = Interrupted(signal.SIGTERM)
    assert isinstance(exc, KeyboardInterrupt) and exc.signum == signal.SIGTERM
    assert signal_name(signal.SIGTERM) == "SIGTERM" and EXIT_INTERRUPTED == 130


def test_an_interrupt_silences_the_warning_of_a_write_it_cut_short(capsys):
    """An interrupt inside zarr's asynchronous append left its coroutine unawaited, and its warning made a second
    line after the one "Interrupted" line (CI, 2026-12-22). After an interrupt that warning is ignored; others stay."""
    import gc
    import warnings

    from remnant.cli import _interrupted, _show_warning

    async def append():
        pass

    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        warnings.simplefilter("default")
        c = append()
        del c
        gc.collect()
        before = capsys.readouterr().err
        assert "coroutine" in before and "never awaited" in before  # shown before any interrupt
        exc = _interrupted(KeyboardInterrupt(), "s.zarr")
        c = append()
        del c
        gc.collect()
        warnings.warn("a real problem", RuntimeWarning, stacklevel=1)
        err = capsys.readouterr().err
    assert "never awaited" not in err and err.strip() == "Warning: a real problem"
    assert "remnant resume s.zarr" in exc.format_message()


def test_the_signal_handler_ignores_cut_writes_before_any_clean_up_runs(capsys):
    """The filter goes on in the handler itself: a store closed during the unwinding (resume, Dask) may free the
    cut-short coroutine before any ``except`` block of the CLI runs."""
    import gc
    import signal as _signal
    import warnings

    from remnant import _signals
    from remnant.cli import _show_warning

    async def append():
        pass

    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        warnings.simplefilter("default")
        try:
            _signals._raise(_signal.SIGTERM, None)
        except _signals.Interrupted as exc:
            assert exc.signum == _signal.SIGTERM
            c = append()  # collected during the handling, before any CLI code sees the interrupt
            del c
            gc.collect()
        err = capsys.readouterr().err
    assert err == ""
