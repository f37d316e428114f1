"""Segments as units of work: a subset run, and Dask runs, equal the single-process run bit for bit."""

import os

import numpy as np
import pytest

from remnant.io.record import ZarrRecorder, open_run
from remnant.mirror.arrayfile import load_array
from remnant.mirror.model import build_mirror
from remnant.run.parts import part_of
from remnant.scale.distributed import _assemble, noise_seed, parse_dask, segment_groups, shape_segments, sub_mirror
from remnant.shaping import plan_run, shape

HERE = os.path.dirname(__file__)
SPEC = os.path.join(HERE, "seg-2x2.toml")
TARGET = "Z4=60,Z7=-20"


def test_noise_seed_shifts_the_channel_key():
    M1 = 0x9E3779B97F4A7C15
    for seed, c0 in ((0, 0), (5, 36), (2**40, 10**7)):
        s = noise_seed(seed, c0) % 2**64
        assert (s * M1) % 2**64 == (seed * M1 + c0) % 2**64


def test_segment_groups_and_parse():
    assert segment_groups(5, 2) == [(0, 2), (2, 4), (4, 5)]
    assert parse_dask("local:3") == ("local", 3)
    assert parse_dask("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    with pytest.raises(ValueError):
        parse_dask("nonsense")


def test_sub_mirror_is_the_restriction():
    spec = load_array(SPEC)
    full = build_mirror(spec)
    part, c0, d0 = sub_mirror(spec, 1, 3)
    n = part.channels
    assert (c0, d0, n) == (36, 4, 72)
    np.testing.assert_array_equal(part.gain, full.gain[c0:c0 + n])
    np.testing.assert_array_equal(part.driver_of + d0, full.driver_of[c0:c0 + n])
    a, b = full.xt_ptr[c0], full.xt_ptr[c0 + n]
    np.testing.assert_array_equal(part.xt_idx + c0, full.xt_idx[a:b])
    np.testing.assert_array_equal(part.xt_val, full.xt_val[a:b])


@pytest.mark.parametrize("faults", [{}, {"dead_fraction": 0.1, "failed_drivers": [5], "rewire": False, "seed": 2}])
def test_part_cut_from_the_mirror_equals_sub_mirror(faults):
    from dataclasses import replace

    spec = load_array(SPEC)
    spec = replace(spec, faults={**spec.faults, **faults})
    full = build_mirror(spec)
    for g0, g1 in ((0, 1), (1, 3), (3, 4)):
        part, c0, d0 = sub_mirror(spec, g0, g1)
        cut, c0_cut, d0_cut = part_of(full, g0, g1)  # the same part cut from the whole mirror, array for array
        assert (c0_cut, d0_cut) == (c0, d0) and (cut.c_all, cut.clamp, cut.failed_drivers, cut.rewired) == \
            (part.c_all, part.clamp, part.failed_drivers, part.rewired)
        for f in ("gain", "driver_of", "seg_ch_ptr", "seg_ch", "seg_drv_ptr", "drv_ch_ptr", "drv_ch", "xt_ptr",
                  "xt_idx", "xt_val", "dead", "orphaned"):
            x, y = getattr(cut, f), getattr(part, f)
            assert x.dtype == y.dtype and np.array_equal(x, y), f
        for f in ("positions_mm", "grid", "segment_of", "segment_centres_mm"):
            x, y = getattr(cut.layout, f), getattr(part.layout, f)
            assert x.dtype == y.dtype and np.array_equal(x, y), f
    if faults:
        assert full.dead.any() and full.orphaned.any()
        # rewired around the failed driver: the part's rewired count needs the original wiring
        rewired = build_mirror(replace(spec, faults={**spec.faults, "rewire": True}))
        assert rewired.rewired and part_of(rewired, 0, 1) is None


@pytest.mark.parametrize("target", [TARGET, "remnant=200"])
def test_segment_runs_equal_the_whole_run(target):
    from remnant.io.observers import CollectingObserver

    spec = load_array(SPEC)
    obs = CollectingObserver()
    ref = shape(spec, target, seed=5, observer=obs, chunk=16)
    mirror = build_mirror(spec)
    plan, _ = plan_run(mirror, target)
    parts = [shape_segments(spec, target, 5, (g, g + 1), mirror=mirror, plan=plan, chunk=7) for g in range(4)]
    res, totals = _assemble(mirror, plan, parts, 0.0)
    for f in ("remnant", "error", "pulse_count", "status", "surface"):
        np.testing.assert_array_equal(getattr(res, f), getattr(ref, f))
    for f in ("slots", "pulses", "energy_j", "reentries", "residual_rms_nm", "converged"):
        assert getattr(res, f) == getattr(ref, f)
    np.testing.assert_array_equal(totals["rms_error"], np.concatenate([b.rms_error for b in obs.blocks]))
    np.testing.assert_array_equal(totals["converged"], np.concatenate([b.converged for b in obs.blocks]))
    np.testing.assert_array_equal(totals["max_abs_error"], np.concatenate([b.max_abs_error for b in obs.blocks]))


@pytest.fixture(scope="module")
def client():
    from remnant.scale.distributed import dask_client

    with dask_client("local:2") as c:
        yield c


@pytest.mark.dask
def test_dask_run_and_store_equal_single_process(client, tmp_path):
    from remnant.scale.distributed import shape_dask

    spec = load_array(SPEC)
    ref_path, dsk_path = str(tmp_path / "ref.zarr"), str(tmp_path / "dask.zarr")
    with ZarrRecorder(ref_path) as rec:
        ref = shape(spec, TARGET, seed=5, observer=rec)
    tm = {}
    # 2 segments per task; small shards so that every task writes several whole shards
    res = shape_dask(spec, TARGET, 5, client=client, store=dsk_path, group_segments=2, timings=tm,
                     chunk_slots=4, shard_slots=8)
    assert tm["tasks"] == 2 and len(tm["task_pids"]) == 2 and tm["threads_per_task"] == [1]
    for f in ("remnant", "error", "pulse_count", "status", "surface"):
        np.testing.assert_array_equal(getattr(res, f), getattr(ref, f))
    a, b = open_run(ref_path), open_run(dsk_path)
    assert b.status == "complete" and a.n_slots == b.n_slots == ref.slots
    w = b.group["driver_w"]
    assert w.shards == (8, 8) and w.chunks == (4, 8)  # shards = the drivers of one task
    for k, v in a.slot_arrays().items():
        np.testing.assert_array_equal(v, b.slot_arrays()[k], err_msg=k)
    for getter in ("final", "engine_state", "controller_state"):
        ra, rb = getattr(a, getter)(), getattr(b, getter)()
        for k, v in ra.items():
            np.testing.assert_array_equal(v, rb[k], err_msg=k)
    assert b.summary["pulses"] == ref.pulses and b.summary["slots"] == ref.slots


@pytest.mark.dask
def test_dask_sweep_table_and_plot(client, tmp_path):
    import zarr

    from remnant.scale.distributed import load_sweep, run_sweep

    f = tmp_path / "sweep.toml"
    f.write_text(f'array = "{SPEC}"\ntarget = "remnant=200"\n[grid]\nlambda = [0.2, "auto"]\n'
                 'policy = ["round-robin", "worst-first"]\n')
    sweep = load_sweep(f)
    assert len(sweep["points"]) == 4
    rows = run_sweep(sweep, client=client, out=tmp_path / "t.zarr", plot=tmp_path / "t.png")
    alone = run_sweep(load_sweep(f))
    assert [r["slots"] for r in rows] == [r["slots"] for r in alone]
    g = zarr.open_group(str(tmp_path / "t.zarr"), mode="r")
    assert g["slots"].shape == (4,) and list(g["policy"][:]) == ["round-robin", "worst-first"] * 2
    assert (tmp_path / "t.png").stat().st_size > 0


def test_sweep_file_errors(tmp_path):
    from remnant.scale.distributed import load_sweep

    f = tmp_path / "bad.toml"
    f.write_text('array = "dm-32x32"\n[grid]\nlamda = [0.1]\n')
    with pytest.raises(ValueError, match="unknown grid key"):
        load_sweep(f)
    f.write_text('array = "dm-32x32"\n[grid]\ndrivers = [0]\n')
    with pytest.raises(ValueError):
        load_sweep(f)


@pytest.mark.dask
@pytest.mark.parametrize("ppp, half, segs", [(1.0, 1e4, (3, 2)), (2.0, 40.0, (3, 2)), (1.0, 40.0, (1, 1))])
def test_dask_block_solve_equals_the_threads_bit_for_bit(client, ppp, half, segs):
    from remnant.mirror.geometry import make_layout
    from remnant.mirror.influence import gaussian_influence
    from remnant.mirror.lsq import solve_blocks, solve_blocks_dask
    from remnant.mirror.targets import parse_target, pixel_grid

    lay = make_layout("square", 6, 6, 1.0, None, segs)  # (1, 1): one block, no template shared by blocks
    grid = pixel_grid(lay, ppp)
    A = gaussian_influence(lay.positions_mm, grid.x_mm, grid.y_mm, 1.0, 0.15, 2.5, grid.index)
    s = parse_target("Z4=60,Z8=30", grid, lay.count).surface
    rng = np.random.default_rng(2)
    lo, hi = -half * rng.uniform(0.8, 1.2, lay.count), half * rng.uniform(0.8, 1.2, lay.count)
    ref = solve_blocks(A, s, lo, hi, labels=lay.segment_of, workers=2)
    got = solve_blocks_dask(client, A, s, lo, hi, labels=lay.segment_of, parts=4)
    assert got[4] == ref[4] and (ref[4].passes > 0) == (half < 1e3)
    for a, b in zip(got[:4], ref[:4], strict=True):
        np.testing.assert_array_equal(a, b)
