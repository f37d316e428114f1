import json

from click.testing import CliRunner

from remnant.cli import cli


def test_bench_engine_quick_json():
    res = CliRunner().invoke(cli, ["bench", "engine", "--quick", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert {"config", "machine", "timings", "speedup", "baseline", "ratio_vs_baseline",
            "state_bytes_per_actuator"} <= set(out)
    modes = {(t["mode"], t["threads"]) for t in out["timings"]}
    assert {("apply", 1), ("apply", 2), ("pulse", 1), ("pulse_train", 2)} <= modes
    assert all(t["best_per_s"] > 0 for t in out["timings"])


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
