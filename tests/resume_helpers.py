"""Shared by the resume tests: a small array, a driver script for subprocess runs, store comparison."""

import json
import os
import subprocess
import sys
import time

import numpy as np

#: 10 x 10 channels, 3 drivers, neighbour crosstalk, sensor noise: about 280 slots.
ARRAY_TOML = """\
name = "resume-10x10"
description = "10 x 10, 3 interleaved drivers, neighbour crosstalk 0.08, noise 0.2 nm"

[geometry]
layout = "square"
nx = 10
ny = 10
pitch_mm = 1.0

[material]
name = "paper"
gain_spread = 0.03
seed = 3

[drivers]
count = 3
wiring = "interleaved"

[pulse]
tau_s = 0.001
samples_per_pulse = 8
clamp_V = [-850.0, 1400.0]
capacitance_nF = 10.0

[crosstalk]
neighbour = 0.08

[influence]
coupling = 0.15

[sensor]
noise_nm = 0.2

[controller]
rule = "fixed"
lambda = "auto"
tol_nm = 1.0
max_pulses = 60
policy = "round-robin"
"""

TARGET, SEED = "Z4=60", 7

#: ``python drive.py run OUT DELAY`` or ``python drive.py resume STORE DELAY``: small chunks,
#: shards and snapshot interval, so a run of ~280 slots takes ~9 checkpoints; DELAY seconds of
#: sleep after every chunk stretch the run so a kill can land anywhere in it.
DRIVER = """\
import sys, time
from remnant.io.record import ZarrRecorder
from remnant.mirror.arrayfile import load_array
from remnant.shaping import resume_run, shape

mode, path, delay = sys.argv[1], sys.argv[2], float(sys.argv[3])
prog = (lambda run, block: time.sleep(delay)) if delay else None
if mode == "run":
    rec = ZarrRecorder(path, overwrite=True, chunk_slots=8, shard_slots=32)
    with rec:
        r = shape(load_array("array.toml"), %r, seed=%d, observer=rec, chunk=8, snapshot_every=40, progress=prog)
else:
    r = resume_run(path, progress=prog)
print("done", r.slots if r is not None else -1, flush=True)
""" % (TARGET, SEED)  # noqa: UP031 (a template of Python source)


def write_inputs(folder) -> None:
    with open(os.path.join(folder, "array.toml"), "w") as f:
        f.write(ARRAY_TOML)
    with open(os.path.join(folder, "drive.py"), "w") as f:
        f.write(DRIVER)


def driver(folder, mode: str, path: str, delay: float = 0.0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "drive.py", mode, path, str(delay)], cwd=folder,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def cli(folder, *args, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "remnant.cli", *args], cwd=folder, capture_output=True,
                          text=True, timeout=timeout)


def root_attrs(store) -> dict:
    with open(os.path.join(store, "zarr.json")) as f:
        return json.load(f).get("attributes", {})


def pointer(store) -> dict | None:
    """The checkpoint pointer (attributes of the group ``checkpoint``), or None."""
    try:
        with open(os.path.join(store, "checkpoint", "zarr.json")) as f:
            return json.load(f)["attributes"]
    except (FileNotFoundError, ValueError):
        return None


def wait_for(cond, proc, timeout=60.0, step=0.01) -> bool:
    """Poll ``cond()`` until true; False if ``proc`` ended first."""
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        if cond():
            return True
        if proc.poll() is not None:
            return bool(cond())
        time.sleep(step)
    raise TimeoutError("condition not met in time")


def _arrays(group, prefix=""):
    import zarr

    out = {}
    for name, node in group.members():
        if isinstance(node, zarr.Array):
            out[prefix + name] = node
        else:
            out.update(_arrays(node, prefix + name + "/"))
    return out


def assert_same_store(ref, got) -> int:
    """Every array bit for bit equal, the same summary scalars (but wall time), same key attributes."""
    import zarr

    ga, gb = zarr.open_group(ref, mode="r"), zarr.open_group(got, mode="r")
    wa, wb = _arrays(ga), _arrays(gb)
    assert sorted(wa) == sorted(wb), sorted(set(wa) ^ set(wb))
    for k in wa:
        x, y = np.asarray(wa[k][...]), np.asarray(wb[k][...])
        assert x.dtype == y.dtype and x.shape == y.shape, (k, x.dtype, y.dtype, x.shape, y.shape)
        assert x.tobytes() == y.tobytes(), f"array {k} differs"
    a, b = ga.attrs.asdict(), gb.attrs.asdict()
    sa, sb = dict(a["summary"]), dict(b["summary"])
    sa.pop("wall_s")
    sb.pop("wall_s")
    assert sa == sb
    for k in ("status", "reason", "slots_written", "snapshots", "scenario", "array_toml", "chunking", "seed"):
        assert a.get(k) == b.get(k), k
    assert not os.path.exists(os.path.join(got, "checkpoint"))
    return len(wa)
