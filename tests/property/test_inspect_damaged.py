"""`remnant inspect` (and `remnant verify`) on a store in any state: a summary, or one line and exit 2.

Hypothesis damages copies of a finished and of a killed (never finished) synthetic store: lost
array metadata or chunks, cut or bit-flipped chunks, arrays truncated in their metadata (a run
killed between two appends), removed root attributes, garbage metadata. Neither command may
end with a traceback (exit 1 or 3 under CliRunner: an exception that is not SystemExit).
"""

import json
import os
import shutil

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from remnant.cli import cli
from remnant.io.record import ZarrRecorder
from synthetic_run import play, synthetic_run

ARRAYS = ("slot", "rms_error", "converged", "driver_error", "driver_w", "remnant", "snapshot_slot", "final_remnant",
          "final_converged", "trace_u", "time", "channel", "x_mm")
ATTRS = ("channels", "drivers", "status", "summary", "chunking", "scenario", "tau_s", "manifest")


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    root = tmp_path_factory.mktemp("bases")
    run = synthetic_run(slots=120, block=16, snapshot_every=40)
    done, killed = str(root / "done.zarr"), str(root / "killed.zarr")
    play(ZarrRecorder(done, shard_slots=32, chunk_slots=8), run)
    play(ZarrRecorder(killed, shard_slots=32, chunk_slots=8), run, finish=False, close=False, stop_after_blocks=5)
    return {"done": done, "killed": killed}


def _chunks(store, array):
    out = []
    for d, _, files in os.walk(os.path.join(store, array)):
        out += [os.path.join(d, f) for f in files if f != "zarr.json"]
    return sorted(out)


def _apply(store, op, array, k):
    meta = os.path.join(store, array, "zarr.json")
    if op in ("rm-chunk", "cut-chunk", "flip-chunk"):
        files = _chunks(store, array)
        if not files:
            return
        f = files[k % len(files)]
        if op == "rm-chunk":
            os.remove(f)
            return
        b = bytearray(open(f, "rb").read())
        if op == "cut-chunk":
            b = b[: len(b) * (k % 3) // 3]
        elif b:
            b[(k * 7919) % len(b)] ^= 1 << (k % 8)
        open(f, "wb").write(bytes(b))
    elif op == "rm-meta":
        if os.path.exists(meta):
            os.remove(meta)
    elif op == "garbage-meta":
        open(meta if os.path.isdir(os.path.dirname(meta)) else os.path.join(store, "zarr.json"), "w").write("{torn")
    elif op == "shorter":  # the array's metadata says fewer rows (killed between two appends)
        try:
            doc = json.load(open(meta))
        except (OSError, ValueError):
            return
        if isinstance(doc, dict) and doc.get("shape"):
            doc["shape"][0] = doc["shape"][0] * (k % 3) // 3
            json.dump(doc, open(meta, "w"))
    elif op == "rm-attr":
        p = os.path.join(store, "zarr.json")
        try:
            doc = json.load(open(p))
        except (OSError, ValueError):
            return
        doc.get("attributes", {}).pop(ATTRS[k % len(ATTRS)], None)
        doc.pop("consolidated_metadata", None) if k % 2 else None
        json.dump(doc, open(p, "w"))


damages = st.lists(st.tuples(st.sampled_from(["rm-chunk", "cut-chunk", "flip-chunk", "rm-meta", "garbage-meta",
                                              "shorter", "rm-attr"]),
                             st.sampled_from(ARRAYS), st.integers(0, 1000)), min_size=1, max_size=3)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(base=st.sampled_from(["done", "killed"]), ops=damages)
def test_inspect_and_verify_never_trace_back(bases, tmp_path_factory, base, ops):
    store = str(tmp_path_factory.mktemp("d") / "s.zarr")
    shutil.copytree(bases[base], store)
    for op in ops:
        _apply(store, *op)
    for cmd in (["inspect", store], ["inspect", store, "--json"], ["verify", store]):
        r = CliRunner().invoke(cli, cmd)
        assert r.exit_code in (0, 2), (cmd, ops, r.output, r.exception)
        assert r.exception is None or isinstance(r.exception, SystemExit), (cmd, ops, r.exception)
        if r.exit_code == 2:
            errors = [line for line in r.output.splitlines() if line.startswith("Error:")]
            assert len(errors) == 1, (cmd, ops, r.output)
            assert "Traceback" not in r.output


def test_killed_between_appends_is_summarized(bases, tmp_path):
    """The slot arrays of unequal lengths (BoundsCheckError at rms_error[last] before): a summary."""
    store = str(tmp_path / "s.zarr")
    shutil.copytree(bases["killed"], store)
    meta = os.path.join(store, "rms_error", "zarr.json")
    doc = json.load(open(meta))
    rows = doc["shape"][0]
    doc["shape"][0] = rows - 8
    json.dump(doc, open(meta, "w"))
    r = CliRunner().invoke(cli, ["inspect", store, "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    import zarr

    slot = zarr.open_array(store, path="slot", mode="r")[...]
    assert d["status"] == "running" and d["slots"] == rows == len(slot) > 8
    assert d["last_slot"] == int(slot[rows - 8 - 1])
