"""The stores written by the current code equal, node by node, those written by b60b5c0.

``digests.json`` holds one digest per array and group of each case's store (see ``stores.py``;
wall times, timestamps, versions and absolute paths are left out). A refactoring must not change a
single one. A change of behaviour that is meant (a recalibrated material, a fixed bug) regenerates
them with ``python tests/golden/stores.py regen`` and says so in its commit.
"""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
import stores  # noqa: E402

with open(stores.DIGESTS) as _f:
    GOLDEN = json.load(_f)


def _marks(name):
    _, args, _, slow = stores.CASES[name]
    marks = [pytest.mark.slow] if slow else []
    if "--dask" in args:
        marks.append(pytest.mark.dask)
    return marks


@pytest.mark.skipif(not stores.blas_pinnable(), reason="the digests need OpenBLAS's Haswell kernels "
                    "(an x86-64 CPU with AVX2): other kernels round the planning solves differently")
@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in sorted(GOLDEN)])
def test_store_equals_golden(name, tmp_path):
    path = stores.run_case(name, str(tmp_path / f"{name}.zarr"), os.path.join(stores.REPO, "src"))
    diff = stores.differences(GOLDEN[name], stores.digest(path))
    assert not diff, f"{name}: the store changed (regenerate only if meant):\n" + "\n".join(diff)


def test_digest_sees_a_changed_array(tmp_path):
    """The comparison can fail: one flipped value in a store changes its digest."""
    import numpy as np
    import zarr

    path = stores.run_case("paper-single", str(tmp_path / "p.zarr"), os.path.join(stores.REPO, "src"))
    before = stores.digest(path)
    a = zarr.open_array(os.path.join(path, "final_remnant"), mode="r+")
    v = np.asarray(a[...])
    v.flat[0] += 1e-9
    a[...] = v
    diff = stores.differences(before, stores.digest(path))
    assert diff == [f"differs: final_remnant: {before['final_remnant']} != {stores.digest(path)['final_remnant']}"]


def test_segmented_store_state_equals_threaded():
    """The Dask run's engine and controller state arrays equal the threaded run's, dtype included
    (both layouts derive from the declarations; the segmented store once wrote kicks as float64)."""
    thr, seg = GOLDEN["seg-2x2"], GOLDEN["seg-2x2-dask"]
    state = [k for k in thr if k.startswith(("engine_state/", "controller_state/")) and not k.endswith("/")]
    assert len(state) == 14
    assert {k: seg[k] for k in state} == {k: thr[k] for k in state}


def test_digest_sees_live_stack_slots_only(tmp_path):
    """A stack slot above an actuator's depth is left out of the digest; one at or below it is not."""
    import numpy as np
    import zarr

    path = stores.run_case("paper-single", str(tmp_path / "p.zarr"), os.path.join(stores.REPO, "src"))
    before = stores.digest(path)
    depth = np.asarray(zarr.open_array(os.path.join(path, "engine_state", "depth"), mode="r")[...])
    a = zarr.open_array(os.path.join(path, "engine_state", "stack"), mode="r+")
    v = np.asarray(a[...])
    assert depth[0] + 1 < v.shape[1]
    v[0, depth[0] + 1] += 123.0  # dead: no kernel reads it before writing it
    a[...] = v
    assert stores.digest(path) == before
    v[0, depth[0]] += 1e-9  # the stack top
    a[...] = v
    assert stores.differences(before, stores.digest(path)) == [
        f"differs: engine_state/stack: {before['engine_state/stack']} != {stores.digest(path)['engine_state/stack']}"]
