"""Every script in examples/ runs from a clean folder (as a user would run it)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def run(script, *args, cwd):
    env = dict(os.environ, MPLBACKEND="Agg")
    res = subprocess.run([sys.executable, str(EXAMPLES / script), *map(str, args)], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


def test_paper_loop(tmp_path):
    out = run("paper_loop.py", cwd=tmp_path)
    from remnant.paper import FIG3_E, FIG3_E_TOL, run_paper

    rows = [ln.split() for ln in out.splitlines() if ln.startswith("k=")]
    assert len(rows) == 21
    e = np.array([float(r[-2]) for r in rows])
    assert np.abs(e - FIG3_E).max() <= FIG3_E_TOL
    assert np.allclose(e, run_paper().error, atol=5e-3)      # the same run as `remnant paper`


def test_calibrate_paper_reports_every_point_within_tolerance(tmp_path):
    out = run("calibrate_paper.py", cwd=tmp_path)
    assert "result: all within tolerance" in out and "MISSED" not in out
    assert sum(1 for ln in out.splitlines() if ln.strip().split(" ")[0].isdigit()) >= 21


def test_custom_array_and_read_store(tmp_path):
    out = run("custom_array.py", tmp_path / "hex.zarr", cwd=tmp_path)
    assert "converged=True" in out
    out = run("read_store.py", tmp_path / "hex.zarr", tmp_path / "surface.png", cwd=tmp_path)
    assert "complete" in out and (tmp_path / "surface.png").stat().st_size > 5000


def test_rerun_logging(tmp_path):
    run("rerun_logging.py", tmp_path / "demo.rrd", cwd=tmp_path)
    assert (tmp_path / "demo.rrd").stat().st_size > 0 and (tmp_path / "demo-loop.rrd").stat().st_size > 0
    from rerun.chunk import RrdReader

    store = RrdReader(str(tmp_path / "demo-loop.rrd")).stream().collect()
    assert any("loop/strain_nm" in str(p) for p in store.schema().entity_paths()) or "loop" in str(store.schema())


@pytest.mark.slow
def test_identify_and_calibrate_examples_exist():
    for name in ("identify_pnzt.py", "calibrate_paper.py"):
        assert (EXAMPLES / name).is_file()


def test_validate_identify_one_case(tmp_path):
    """examples/validate_identify.py on one synthetic case, one seed, two methods (the heavy run is the README's)."""
    import json

    out = run("validate_identify.py", "--only", "sample E", "--seeds", "1", "--methods", "default,baseline",
              "--skip-shared", "--json", tmp_path / "v.json", cwd=tmp_path)
    rows = json.loads((tmp_path / "v.json").read_text())["rows"]
    assert {(r["method"], r["held_out"]) for r in rows} == {
        (m, f"sample-e {a} V") for m in ("default", "baseline") for a in (900, 650)}
    # the held-out error cannot beat the noise (0.63 % of span) by much, nor be wild
    assert all(0.3 < r["rms_pct"] < 20 and r["seed"] == 15 for r in rows), rows
    assert "| sample E [-600, 1200] V | default |" in out and "| sample E [-600, 1200] V | baseline |" in out


def test_validate_identify_compare_prints_the_readme_table_from_saved_rows(tmp_path):
    """``--compare`` rebuilds the README's comparison table from the rows of earlier ``--json`` files."""
    import json

    vals = {"new": (1.0, 2.0, 3.0, 4.0), "old": (2.0, 1.0, 4.0, 5.0), "base": (0.5, 3.0, 3.5, 3.5)}
    rows = [{"case": "shared PNZT", "method": "new", "held_out": "x.csv", "rms_pct": 9.0}]
    for meth, v in vals.items():
        for i, (seed, held) in enumerate([(1, "c 10 V"), (1, "c 20 V"), (2, "c 10 V"), (2, "c 20 V")]):
            rows.append({"case": "case C", "method": meth, "seed": seed, "held_out": held, "rms_pct": v[i],
                         "everett_pct": 0.1 * v[i]})
    (tmp_path / "a.json").write_text(json.dumps({"rows": rows[:5]}))  # the rows may come in several files
    (tmp_path / "b.json").write_text(json.dumps({"rows": rows[5:]}))
    out = run("validate_identify.py", "--compare", "a.json", "b.json", "--methods", "new,old,base",
              "--plot", "c.png", cwd=tmp_path)
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = out.splitlines()
    assert lines[0].startswith("| case | held out | new | old | base | new < base | new < old |")
    assert lines[2] == ("| case C | all | 2.50 (1.29) [1.00 .. 4.00] | 3.00 (1.83) [1.00 .. 5.00] "
                        "| 2.62 (1.44) [0.50 .. 3.50] | 2/4 | 3/4 | 0.25 / 0.30 / 0.26 |")
    assert lines[3].startswith("|  | 10 V | 2.00 (1.41) [1.00 .. 3.00] |") and lines[3].endswith("| 1/2 | 2/2 |  |")
    assert len(lines) == 5 and "shared" not in out  # the shared loops are not in the table


def test_stack_members_gives_the_shares_and_errors_of_rounds_7_and_10(tmp_path):
    """examples/stack_members.py on one seed: its r7 and r10 columns are identify(rules=...)'s held-out errors."""
    from remnant.preisach.identify import CELL_RIDGE, identify, predict
    from remnant.preisach.identify import synthetic as syn

    out = run("stack_members.py", "sample C", "1", "--levels", "16", cwd=tmp_path)  # 16 levels: a quick check
    lines = out.splitlines()
    assert lines[0] == "sample C [0, 150] V, seed 1"
    assert lines[1].split() == ["grad", "curv", "ridge", "egrad", "ecurv", "author", "r7", "r10"]
    names = ["grad", "curv", "ridge", "egrad", "ecurv", CELL_RIDGE]
    shares = [[float(v) for v in ln.split()[3:]] for ln in lines[-4:-2]]
    _, train, held = syn.sample_c(1)
    fits = [identify(train, levels=16, uncertainty=False, rules=rules) for rules in ("round7", "round10")]
    assert max(abs(a - b) for a, b in zip(*shares, strict=True)) > 0.1  # rounds 7 and 10 differ here, so a swap shows
    for printed, res in zip(shares, fits, strict=True):  # the printed shares are identify's, member by member
        assert printed == pytest.approx([res.stack.get(m, (0.0, 0.0))[1] for m in names], abs=0.006)
    for ln, lp in zip(lines[-2:], held, strict=True):
        got = [float(v) for v in ln.split()[-2:]]
        assert got == pytest.approx([predict(res, lp).rms_pct for res in fits], abs=0.006)
