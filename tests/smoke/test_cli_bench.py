import json

from click.testing import CliRunner

from remnant.cli import cli


def test_bench_engine_quick_json():
    res = CliRunner().invoke(cli, ["bench", "engine", "--quick", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)  # warnings, if any, go to stderr
    assert {"config", "machine", "timings", "speedup", "baseline", "ratio_vs_baseline",
            "state_bytes_per_actuator", "new_over_old", "targets", "warnings"} <= set(out)
    modes = {(t["mode"], t["engine"], t["threads"]) for t in out["timings"]}
    assert {("apply", "new", 1), ("apply", "b60b5c0", 2), ("pulse", "new", 1), ("pulse_train", "new", 2)} <= modes
    for t in out["timings"]:  # every figure: the median of >= 5 repeats, with min, max and the repeats
        assert t["repeats"] >= 5 and len(t["seconds"]) == t["repeats"]
        assert 0 < t["min_per_s"] <= t["median_per_s"] <= t["max_per_s"]
    assert all(r["min"] > 0 for r in out["new_over_old"])
    targets = {(t["target"], t["threads"]): t for t in out["targets"]}  # the bars, judged on medians
    pulse = targets[("pulse actuator-pulses/s", 2)]
    assert pulse["bar"] == 1e8 and pulse["met"] == (pulse["median"] >= 1e8)
    assert {("apply new / b60b5c0", 1), ("apply new / b60b5c0", 2)} <= set(targets)


def test_bench_engine_table_and_bad_option():
    runner = CliRunner()
    res = runner.invoke(cli, ["bench", "engine", "--quick"])
    assert res.exit_code == 0 and "actuator-samples" in res.output
    bad = runner.invoke(cli, ["bench", "engine", "--count", "0"])
    assert bad.exit_code == 2


def test_help_everywhere():
    runner = CliRunner()
    for args in (["--help"], ["bench", "--help"], ["bench", "engine", "--help"]):
        res = runner.invoke(cli, args)
        assert res.exit_code == 0 and "Example" in res.output


def test_parallel_warning_flags_a_serial_figure_only():
    from remnant.scale.bench import PARALLEL_WARN, parallel_warning

    assert parallel_warning("pulse", 1.05, 2) is not None  # as when the cache served the serial kernel
    assert "not running in parallel" in parallel_warning("pulse", 1.05, 2)
    assert parallel_warning("pulse", PARALLEL_WARN, 2) is None
    assert parallel_warning("pulse", 1.8, 2) is None
    assert parallel_warning("pulse", 1.0, 1) is None  # one thread: nothing to compare
    assert parallel_warning("pulse", float("nan"), 2) is None
