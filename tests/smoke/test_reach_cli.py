"""A target far beyond the mirror's reach is refused up front (exit 2, one line naming the largest
amplitude within the rule); a partly reachable one runs and reports its clamped channels."""

import json

import numpy as np
from click.testing import CliRunner

from remnant.cli import cli
from remnant.mirror.arrayfile import load_array
from remnant.mirror.model import build_mirror
from remnant.run.plan import REACH_LOSS_LIMIT, _loss_at, plan_run

# today's hdm-5x5 (Gaussian influence), kept here so that the numbers do not move with the shipped array
ARRAY = """\
name = "reach-5x5"
description = "25 electrodes, 1 driver, all-to-all crosstalk 0.35"

[geometry]
layout = "square"
nx = 5
ny = 5
pitch_mm = 2.0

[material]
name = "paper"
gain_spread = 0.02
seed = 5

[drivers]
count = 1

[pulse]
tau_s = 0.01
clamp_V = [-850.0, 1400.0]
capacitance_nF = 20.0

[crosstalk]
all_to_all = 0.35

[influence]
coupling = 0.2

[controller]
policy = "worst-first"
"""


def _array(tmp_path) -> str:
    p = tmp_path / "reach.toml"
    p.write_text(ARRAY)
    return str(p)


def test_far_target_is_refused_with_the_largest_reachable_amplitude(tmp_path):
    out = tmp_path / "far.zarr"
    arr = _array(tmp_path)
    r = CliRunner().invoke(cli, ["run", arr, "--target", "Z4=1e9", "--out", str(out), "--json"])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip() and not ln.startswith("compiling")]
    assert len(lines) == 1 and "beyond the mirror's reach" in lines[0] and "--clamp" in lines[0], r.output
    assert not out.exists()
    amp = float(lines[0].split("about Z4=")[1].split()[0])
    # the named amplitude is computed: within the rule, and 3 % more is not
    m = build_mirror(load_array(arr))
    plan, _ = plan_run(m, "Z4=1")
    A, surf, lo, hi = m.influence, plan.target_surface, plan.reachable[:, 0], plan.reachable[:, 1]
    assert _loss_at(A, surf, lo, hi, None, amp) <= REACH_LOSS_LIMIT + 0.01
    assert _loss_at(A, surf, lo, hi, None, 1.03 * amp) > REACH_LOSS_LIMIT
    assert 50 < amp < 1e4


def test_partly_reachable_target_runs_and_reports_clamped_channels(tmp_path):
    arr = _array(tmp_path)
    m = build_mirror(load_array(arr))
    plan, _ = plan_run(m, "Z4=250", clamp_target=False)  # within the rule, but some channels clamp
    assert plan.unreachable.sum() > 0
    r = CliRunner().invoke(cli, ["run", arr, "--target", "Z4=250", "--no-store", "--json",
                                 "--max-pulses", "5"])
    assert r.exit_code in (0, 1), r.output
    js = json.loads(r.stdout)
    assert js["unreachable"] == int(plan.unreachable.sum())
    r = CliRunner().invoke(cli, ["run", arr, "--target", "Z4=250", "--no-store", "--max-pulses", "5"])
    assert f"{int(plan.unreachable.sum())} channels at their reach limit" in r.output, r.output
    # --clamp runs even the far target
    r = CliRunner().invoke(cli, ["run", arr, "--target", "Z4=1e9", "--no-store", "--json", "--clamp",
                                 "--max-pulses", "2"])
    assert r.exit_code in (0, 1) and json.loads(r.stdout)["unreachable"] == 25, r.output
    assert np.isfinite(json.loads(r.stdout)["residual_rms_nm"])
