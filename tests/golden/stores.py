"""Golden run stores: run shipped scenarios with a given source tree, digest and compare the stores.

Behaviour must not change when the code is reorganised: the stores written before and after are
equal array by array, apart from wall times, timestamps, versions and the absolute path of the array
file. This module is both the library used by ``tests/golden/test_golden.py`` and a command line:

    # run every case with a source tree, one store per case, into OUT
    python tests/golden/stores.py make --src /path/to/src --out /tmp/stores-new [CASE ...]
    # compare two folders of stores array by array (exit 1 on any difference)
    python tests/golden/stores.py compare /tmp/stores-old /tmp/stores-new
    # regenerate the committed digests (tests/golden/digests.json) from the current code
    # (all cases, or only those named; --src picks another tree, e.g. the pristine b60b5c0)
    python tests/golden/stores.py regen [--src SRC] [CASE ...]

Runs go in subprocesses with ``PYTHONPATH=SRC`` so that two source trees can be compared in one session.

Two things are pinned or left out so that a digest is a function of the code, not of the machine:

* OpenBLAS picks its kernels by CPU, and the planning solves round differently with each (hdm-5x5's
  target remnants moved by 1e-10 nm between the Haswell, Sandybridge and Nehalem kernels on one
  machine). The runs set ``OPENBLAS_CORETYPE`` (:data:`BLAS_CORE`), which any x86-64 CPU with AVX2
  runs; elsewhere the golden test skips (:func:`blas_pinnable`).
* A stack slot above an actuator's depth holds whatever an earlier push or pop left there; no
  kernel reads it before writing it, so it is not state. ``stack`` and ``psum`` are digested with
  those slots zeroed (:func:`_live`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
#: OpenBLAS's kernel family for the golden runs (see the module docstring)
BLAS_CORE = "Haswell"
REPO = os.path.dirname(os.path.dirname(HERE))
DIGESTS = os.path.join(HERE, "digests.json")
SEG = os.path.join(REPO, "tests", "unit", "scale", "seg-2x2.toml")

#: A deterministic interruption: the progress callback raises KeyboardInterrupt after some chunks,
#: then the store is resumed. Small chunks and snapshots so that checkpoints are exercised.
_INTERRUPTED = """\
import sys
from remnant.io.record import ZarrRecorder
from remnant.mirror.arrayfile import load_array
from remnant.shaping import resume_run, shape

path, stop_after = sys.argv[1], int(sys.argv[2])
calls = [0]
def prog(run, block):
    calls[0] += 1
    if stop_after and calls[0] == stop_after:
        raise KeyboardInterrupt
rec = ZarrRecorder(path, overwrite=True, chunk_slots=8, shard_slots=32)
try:
    with rec:
        shape(load_array(sys.argv[3]), "Z4=60", seed=7, observer=rec, chunk=8, snapshot_every=40, progress=prog)
except KeyboardInterrupt:
    resume_run(path)
"""

#: name -> (kind, arguments, in the committed digests?, slow?)
#: kind "cli": ``remnant run ARGS --out STORE``; kind "interrupted": the snippet above.
CASES: dict[str, tuple[str, list[str], bool, bool]] = {
    "paper-single": ("cli", ["paper-single", "--target", "remnant=250"], True, False),
    "hdm-5x5": ("cli", ["hdm-5x5", "--target", "Z4=28.8675"], True, False),  # 100 nm PV: the membrane demonstrator
    "hdm-5x5-wavefront": ("cli", ["hdm-5x5", "--target", "Z5=20.4124", "--sensor", "wavefront"], True, False),
    "seg-2x2": ("cli", [SEG, "--target", "Z4=60", "--seed", "3"], True, False),
    "seg-2x2-dask": ("cli", [SEG, "--target", "Z4=60", "--seed", "3", "--dask", "local:2"], True, True),
    "seg-2x2-faults": ("cli", [SEG, "--target", "Z4=60", "--dead", "0.05", "--fail-driver", "1",
                               "--dropout", "0.05", "--outliers", "0.02"], True, False),
    "interrupted-resumed": ("interrupted", [SEG, "2"], True, False),
    "uninterrupted": ("interrupted", [SEG, "0"], True, False),
    "dm-32x32": ("cli", ["dm-32x32"], True, True),
    "hdm-64x64": ("cli", ["hdm-64x64"], False, True),
    "giant-1024": ("cli", ["giant-1024", "--target", "remnant=300"], False, True),
}

#: attributes that legitimately differ between two runs of the same scenario ("provenance" holds digests
#: of other attributes compared here anyway, one of them the array file's absolute path)
_VOLATILE = {"versions", "started_at", "finished_at", "wall_s", "resumed_at", "at", "task_pids", "provenance"}


def _clean(x):
    """Attributes without the volatile keys; file paths reduced to their base name."""
    if isinstance(x, dict):
        if "slot" in x and "at" in x:  # an entry of "resumes": its remnant version is a version
            x = {k: v for k, v in x.items() if k != "remnant"}
        return {k: _clean(v) for k, v in sorted(x.items()) if k not in _VOLATILE and not k.startswith("wall")}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    if isinstance(x, str) and os.path.isabs(x) and len(x) < 4096:
        return os.path.basename(x)
    return x


def blas_pinnable() -> bool:
    """Whether this machine runs OpenBLAS's :data:`BLAS_CORE` kernels (an x86-64 CPU with AVX2 and FMA)."""
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            flags = set(next((line for line in f if line.startswith("flags")), "").split())
    except OSError:
        return False
    return {"avx2", "fma"} <= flags


def _live(group, name: str, a):
    """``a`` with the slots above each actuator's depth zeroed, for ``stack`` and ``psum`` beside a ``depth``."""
    import numpy as np

    if name not in ("stack", "psum") or "depth" not in group or a.ndim != 2:
        return a
    depth = np.asarray(group["depth"][...])
    a = a.copy()
    a[np.arange(a.shape[1])[None, :] > depth[:, None]] = 0
    return a


def _walk(group, prefix=""):
    import zarr

    for name, node in sorted(group.members()):
        path = prefix + name
        if isinstance(node, zarr.Array):
            yield path, node, group
        else:
            yield path + "/", node, group
            yield from _walk(node, path + "/")


def contents(store: str) -> dict[str, tuple]:
    """Every node of a store: arrays as (dtype, shape, bytes digest, attrs), groups as attrs."""
    import numpy as np
    import zarr

    root = zarr.open_group(store, mode="r")
    out = {"/": ("group", _clean(root.attrs.asdict()))}
    for path, node, parent in _walk(root):
        attrs = _clean(node.attrs.asdict())
        if isinstance(node, zarr.Array):
            a = _live(parent, path.rsplit("/", 1)[-1], np.asarray(node[...]))
            digest = hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()
            out[path] = (str(a.dtype), list(a.shape), digest, attrs)
        else:
            out[path] = ("group", attrs)
    return out


def digest(store: str) -> dict[str, str]:
    """One sha256 per node of ``contents``: small enough to commit, and it names what differs."""
    return {k: hashlib.sha256(json.dumps(v, sort_keys=True, default=str).encode()).hexdigest()[:20]
            for k, v in contents(store).items()}


def differences(a: dict, b: dict) -> list[str]:
    """Human-readable differences between two ``digest`` (or ``contents``) dicts."""
    out = [f"only in first: {k}" for k in sorted(set(a) - set(b))]
    out += [f"only in second: {k}" for k in sorted(set(b) - set(a))]
    out += [f"differs: {k}: {str(a[k])[:200]} != {str(b[k])[:200]}" for k in sorted(set(a) & set(b)) if a[k] != b[k]]
    return out


def run_case(name: str, out: str, src: str, numba_cache: str | None = None, timeout: float = 3600) -> str:
    """Write the store of case ``name`` to ``out`` with the package at ``src``; returns ``out``."""
    kind, args, _, _ = CASES[name]
    env = dict(os.environ, PYTHONPATH=os.path.abspath(src), MPLBACKEND="Agg", OPENBLAS_CORETYPE=BLAS_CORE)
    if numba_cache:
        env["NUMBA_CACHE_DIR"] = numba_cache
    if kind == "cli":
        cmd = [sys.executable, "-m", "remnant.cli", "run", *args, "--out", out, "--overwrite", "--quiet"]
    else:
        cmd = [sys.executable, "-c", _INTERRUPTED, out, args[1], args[0]]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=os.path.dirname(out))
    if r.returncode not in (0, 1) or not os.path.exists(os.path.join(out, "zarr.json")):
        raise RuntimeError(f"case {name} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make")
    m.add_argument("--src", default=os.path.join(REPO, "src"))
    m.add_argument("--out", required=True)
    m.add_argument("cases", nargs="*")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    c.add_argument("cases", nargs="*")
    r = sub.add_parser("regen")
    r.add_argument("--src", default=os.path.join(REPO, "src"))
    r.add_argument("cases", nargs="*", help="only these cases (the others keep their digests)")
    a = p.parse_args(argv)
    if a.cmd == "make":
        os.makedirs(a.out, exist_ok=True)
        for name in a.cases or CASES:
            print(f"{name} ...", flush=True)
            run_case(name, os.path.join(os.path.abspath(a.out), name + ".zarr"), a.src)
        return 0
    if a.cmd == "compare":
        bad = 0
        for name in a.cases or CASES:
            pa, pb = (os.path.join(d, name + ".zarr") for d in (a.a, a.b))
            if not (os.path.exists(pa) and os.path.exists(pb)):
                print(f"{name}: missing")
                continue
            d = differences(contents(pa), contents(pb))
            bad += bool(d)
            print(f"{name}: {'EQUAL' if not d else 'DIFFERENT'} ({len(contents(pa))} nodes)")
            for line in d[:20]:
                print("   ", line)
        return 1 if bad else 0
    import tempfile

    out = {}
    if a.cases and os.path.exists(DIGESTS):
        with open(DIGESTS) as f:
            out = json.load(f)
    with tempfile.TemporaryDirectory() as tmp:
        for name, (_, _, golden, _) in CASES.items():
            if golden and (not a.cases or name in a.cases):
                print(f"{name} ...", flush=True)
                out[name] = digest(run_case(name, os.path.join(tmp, name + ".zarr"), a.src))
    with open(DIGESTS, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
        f.write("\n")
    print(f"wrote {DIGESTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
