"""The sweep plot: numbers on a numeric axis, a word such as "auto" drawn apart, never joined."""

from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from remnant.scale.sweep import plot_sweep, sweep_figure  # noqa: E402


def _sweep():
    rows = []
    for pol, base in (("round-robin", 1.0), ("worst-first", 2.0)):
        for lam in (0.1, 0.2, 0.3, "auto"):
            rows.append({"lambda": lam, "policy": pol, "residual_rms_nm": base + (0.5 if lam == "auto" else lam),
                         "slots": 100})
    sweep = {"keys": ["lambda", "policy"], "name": "s", "spec": SimpleNamespace(name="dm"), "target": "Z4=100"}
    return sweep, rows


def test_numeric_axis_and_auto_apart(tmp_path):
    sweep, rows = _sweep()
    fig = sweep_figure(sweep, rows)
    ax = fig.axes[0]
    joined = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert len(joined) == 2
    for ln in joined:
        np.testing.assert_allclose(ln.get_xdata(), [0.1, 0.2, 0.3])  # true positions, no "auto" among them
    flat = [ln for ln in ax.get_lines() if ln.get_marker() != "o"]
    assert sorted(float(ln.get_ydata()[0]) for ln in flat) == [1.5, 2.5]  # one "auto" line per series
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "policy=round-robin, lambda=auto" in labels
    assert all(t.get_text() != "auto" for t in ax.get_xticklabels())
    plt.close(fig)
    plot_sweep(tmp_path / "s.png", sweep, rows)
    assert (tmp_path / "s.png").stat().st_size > 1000


def test_words_only_get_a_categorical_axis():
    sweep, rows = _sweep()
    rows = [dict(r, **{"lambda": str(r["lambda"])}) for r in rows]
    fig = sweep_figure(sweep, rows)
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["0.1", "0.2", "0.3", "auto"]
    plt.close(fig)
