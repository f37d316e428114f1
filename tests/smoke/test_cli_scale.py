"""Smoke tests of `remnant run --dask`, `remnant sweep` and the new benchmarks (--quick: format only)."""

import json
import os

import pytest
from click.testing import CliRunner

from remnant.cli import cli

SPEC = os.path.join(os.path.dirname(__file__), "..", "unit", "scale", "seg-2x2.toml")


@pytest.mark.dask
def test_run_dask_cli(tmp_path):
    out = str(tmp_path / "r.zarr")
    res = CliRunner().invoke(cli, ["run", SPEC, "--target", "Z4=60", "--dask", "local:2", "--out", out, "--json"])
    assert res.exit_code in (0, 1), res.output
    js = json.loads(res.output)
    assert js["channels"] == 144 and any("dask" in n for n in js["notes"])
    # the stages as a threaded run reports them (planning ran as tasks, the loop as the part tasks)
    assert js["build_s"] > 0 and js["plan_s"] > 0 and js["loop_s"] > 0
    assert js["build_s"] + js["plan_s"] + js["loop_s"] <= js["wall_s"]


def test_run_dask_bad_address():
    res = CliRunner().invoke(cli, ["run", SPEC, "--dask", "nowhere", "--no-store"])
    assert res.exit_code == 2


def test_bench_scaling_quick(tmp_path):
    png = str(tmp_path / "s.png")
    res = CliRunner().invoke(cli, ["bench", "scaling", "--quick", "--json", "--plot", png])
    assert res.exit_code == 0, res.output
    js = json.loads(res.output)
    modes = {r["mode"] for r in js["rows"]}
    assert {"sampled", "pulse", "shaping", "baseline-pulse"} <= modes
    assert {e["mode"] for e in js["efficiency"]} >= {"sampled", "pulse", "shaping"}
    assert os.path.getsize(png) > 0


def test_bench_shaping_quick():
    res = CliRunner().invoke(cli, ["bench", "shaping", "--quick", "--json"])
    assert res.exit_code == 0, res.output
    js = json.loads(res.stdout)  # warnings, if any, go to stderr
    assert {"shaping_s", "engine_only_s", "ratio", "actuator_pulses", "machine", "stats", "warnings",
            "engine_only_1thread_s", "replay_speedup", "engine_slot_order_s", "loop_ratio_slot_order"} <= set(js)
    # medians of the repeats, which --json carries
    for k in ("shaping_s", "engine_only_s", "ratio", "engine_slot_order_s"):
        st = js["stats"][k]
        assert len(st["repeats"]) == 5 and st["min"] <= js[k] == st["median"] <= st["max"]
    table = CliRunner().invoke(cli, ["bench", "shaping", "--quick"])
    assert "shaping / engine-only" in table.output and "slot by slot" in table.output


@pytest.mark.dask
def test_bench_dask_quick():
    res = CliRunner().invoke(cli, ["bench", "dask", "--quick", "--repeats", "2", "--json"])
    assert res.exit_code == 0, res.output
    js = json.loads(res.stdout)  # warnings (here: fewer than 5 repeats) go to stderr
    assert {"threaded_s", "dask_s", "ratio", "bit_equal", "stats", "machine", "warnings", "dask_phases"} <= set(js)
    assert js["bit_equal"] and js["bit_equal_repeats"] == [True, True]
    assert js["config"]["first"] == ["threaded", "dask"]  # the two alternate
    for k in ("threaded_s", "dask_s", "ratio", "dask_plan_s", "threaded_loop_s"):  # medians of the repeats
        st = js["stats"][k]
        assert len(st["repeats"]) == 2 and st["min"] <= st["median"] <= st["max"]
    assert js["ratio"] == js["stats"]["ratio"]["median"]
    assert any("fewer than 5" in w for w in js["warnings"]) and "fewer than 5" in res.stderr
