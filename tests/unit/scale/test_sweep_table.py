"""The sweep table: every column has units and a CF long_name, and the metrics are all covered."""

from types import SimpleNamespace

import zarr

from remnant.scale.sweep import SWEEP_KEYS, SWEEP_METRICS, column_attrs, write_sweep_table


def test_every_column_has_units_and_long_name(tmp_path):
    keys = ["lambda", "policy", "sensor.noise_nm", "drivers.count"]
    rows = [{"lambda": lam, "policy": "worst-first", "sensor.noise_nm": 0.2, "drivers.count": 2,
             **{m: (True if m == "converged" else 1.5) for m in SWEEP_METRICS}} for lam in (0.1, "auto")]
    sweep = {"keys": keys, "name": "s", "spec": SimpleNamespace(name="dm"), "target": "Z4=100", "seed": 0}
    path = str(tmp_path / "t.zarr")
    write_sweep_table(path, sweep, rows)
    g = zarr.open_group(path, mode="r")
    names = sorted(k for k, _ in g.arrays())
    assert names == sorted(keys + list(SWEEP_METRICS))
    for name in names:
        a = g[name].attrs
        assert a.get("units") and a.get("long_name"), (name, dict(a))
    assert g["energy_j"].attrs["units"] == "J" and g["lambda"].attrs["units"] == "V/nm"
    assert g["sensor.noise_nm"].attrs["units"] == "nm" and g["drivers.count"].attrs["units"] == "1"
    for k in SWEEP_KEYS:  # every short parameter name has its own entry
        assert column_attrs(k)["long_name"] != f"array parameter {k}"
