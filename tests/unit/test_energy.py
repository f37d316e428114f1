"""The energy breakdown (reset, driver pulses, crosstalk charge) against hand computations from the store."""

import numpy as np
import pytest

from remnant.io.record import ZarrRecorder, open_run
from remnant.mirror.arrayfile import load_array
from remnant.mirror.model import build_mirror
from remnant.run.drive import shape

NEIGHBOUR = """\
name = "tiny-xt"
description = "4 x 4, 2 drivers, neighbour and all-to-all crosstalk"

[geometry]
nx = 4
ny = 4
pitch_mm = 1.0

[material]
name = "paper"
gain_spread = 0.02

[drivers]
count = 2

[pulse]
clamp_V = [-850.0, 1400.0]
capacitance_nF = 7.0

[crosstalk]
neighbour = 0.08
all_to_all = 0.01

[sensor]
noise_nm = 0.2

[controller]
initial = [1400.0, -800.0, 0.0]
max_pulses = 40
"""


def _run(spec, target, path):
    rec = ZarrRecorder(path, overwrite=True)
    with rec:
        res = shape(spec, target, seed=1, observer=rec, chunk=64)
    return res, open_run(path)


def test_hdm_5x5_energy_by_hand(tmp_path):
    """One driver, all-to-all 0.35: the reset is 25 C (1400 V)^2 = 0.98 J, every pulse w puts 0.35 w
    on each of the 24 other electrodes, so the crosstalk is 24 x 0.35^2 times the pulses' energy."""
    # pinned to the demonstrator's figures (the reset state, 20 nF, 1400 V, one driver, all-to-all 0.35
    # only) so that the hand sum stays the issue's: 25 x C x 1400^2
    spec = load_array("hdm-5x5").with_changes(controller={"initial": "reset", "reversal": "reset"},
                                              pulse={"capacitance_nF": 20.0,
                                              "clamp_V": [-850.0, 1400.0]}, drivers={"count": 1},
                                              crosstalk={"all_to_all": 0.35, "neighbour": 0.0})
    assert spec.crosstalk["matrix"] is None
    res, st = _run(spec, "Z4=20", str(tmp_path / "h.zarr"))
    assert res.channels == 25 and res.drivers == 1
    C = 20e-9
    assert res.energy_reset_j == pytest.approx(25 * C * 1400.0 ** 2, rel=1e-12)
    assert res.energy_reset_j == pytest.approx(0.98, rel=1e-12)
    w = st.array("driver_w")
    assert res.pulses > 0 and np.count_nonzero(~np.isnan(w)) == res.pulses
    e_pulses = C * np.nansum(w ** 2)
    assert res.energy_pulses_j == pytest.approx(e_pulses, rel=1e-9)
    assert res.energy_crosstalk_j == pytest.approx(24 * 0.35 ** 2 * e_pulses, rel=1e-9)
    assert res.energy_j == pytest.approx(res.energy_reset_j + res.energy_pulses_j + res.energy_crosstalk_j,
                                         rel=1e-12)
    js = res.as_json()
    for k in ("energy_j", "energy_reset_j", "energy_pulses_j", "energy_crosstalk_j"):
        assert js[k] == getattr(res, k) == st.summary[k]
    np.testing.assert_allclose(st.array("driver_energy_reset_j"), [res.energy_reset_j], rtol=1e-12)
    np.testing.assert_allclose(st.array("driver_energy_pulses_j"), [res.energy_pulses_j], rtol=1e-12)
    np.testing.assert_allclose(st.array("driver_energy_crosstalk_j"), [res.energy_crosstalk_j], rtol=1e-12)


def test_neighbour_crosstalk_and_history_energy_by_hand(tmp_path):
    """Two drivers, neighbour + all-to-all crosstalk, the paper's I0 as the initial state: the
    crosstalk energy, rebuilt slot by slot from the store's pulses and the crosstalk matrix, and
    the reset C (1400^2 + 800^2) per channel, per driver."""
    p = tmp_path / "xt.toml"
    p.write_text(NEIGHBOUR)
    spec = load_array(str(p))
    res, st = _run(spec, "Z4=30", str(tmp_path / "x.zarr"))
    m = build_mirror(spec)
    N, D, C = m.channels, m.drivers, 7e-9
    X = np.zeros((N, N))
    for j in range(N):  # row j of the CSR: a pulse w on j puts xt_val w on xt_idx
        X[m.xt_idx[m.xt_ptr[j]:m.xt_ptr[j + 1]], j] = m.xt_val[m.xt_ptr[j]:m.xt_ptr[j + 1]]
    assert X.any()
    X = X + m.c_all * (1.0 - np.eye(N))
    ch, w = st.array("pulsed_channel"), st.array("driver_w")
    xt = np.zeros(D)
    pulses = np.zeros(D)
    for s in range(ch.shape[0]):
        on = ch[s] >= 0
        amp = X[:, ch[s][on]] @ w[s][on]
        off = np.ones(N, dtype=bool)
        off[ch[s][on]] = False
        np.add.at(xt, m.driver_of[off], C * amp[off] ** 2)
        pulses[on] += C * w[s][on] ** 2
    reset = C * (1400.0 ** 2 + 800.0 ** 2) * np.bincount(m.driver_of, minlength=D)
    np.testing.assert_allclose(st.array("driver_energy_crosstalk_j"), xt, rtol=1e-9)
    np.testing.assert_allclose(st.array("driver_energy_pulses_j"), pulses, rtol=1e-9)
    np.testing.assert_allclose(st.array("driver_energy_reset_j"), reset, rtol=1e-12)
    assert res.energy_j == pytest.approx(reset.sum() + pulses.sum() + xt.sum(), rel=1e-9)
