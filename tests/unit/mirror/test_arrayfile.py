"""Array files: every bad file or input fails with one ValueError naming the key and what is allowed."""

import copy
import json
import math

import numpy as np
import pytest
import scipy.sparse as sp

from remnant.mirror.arrayfile import ARRAYS_DIR, SCHEMA, load_array, shipped_arrays, validate
from remnant.mirror.model import build_mirror
from remnant.shaping import plan_run

BASE = {
    "name": "tiny",
    "description": "a 6 x 6 test array",
    "geometry": {"layout": "square", "nx": 6, "ny": 6, "pitch_mm": 1.0},
    "material": {"name": "paper", "gain_spread": 0.02, "seed": 1},
    "drivers": {"count": 3, "wiring": "interleaved"},
    "pulse": {"tau_s": 0.001, "clamp_V": [-850.0, 1400.0]},
    "crosstalk": {"neighbour": 0.05},
    "sensor": {"noise_nm": 0.2},
    "controller": {"rule": "fixed", "lambda": "auto", "tol_nm": 1.0, "max_pulses": 60},
}


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(v)


def to_toml(data: dict) -> str:
    """A tiny TOML writer for the test files (top-level keys, then one table per section)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for sec, keys in data.items():
        if isinstance(keys, dict):
            lines.append(f"\n[{sec}]")
            lines += [f"{k} = {_value(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


DELETE = object()


def _variant(changes):
    """BASE with ``{"sec.key": value}`` changes (``DELETE`` removes; ``"sec": DELETE`` a section)."""
    data = copy.deepcopy(BASE)
    for path, v in changes.items():
        sec, _, key = path.rpartition(".")
        where = data if not sec else data.setdefault(sec, {})
        if v is DELETE:
            where.pop(key, None)
        else:
            where[key] = v
    return data


def _write(tmp_path, data, name="array.toml"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else to_toml(data))
    return p


def test_base_is_valid_and_round_trips(tmp_path):
    spec = load_array(_write(tmp_path, BASE))
    assert spec.name == "tiny" and spec.geometry["nx"] == 6 and spec.controller["policy"] == "round-robin"
    assert set(spec.as_dict()) == {"name", "description"} | {s for s in SCHEMA if s}
    m = build_mirror(spec)
    assert m.channels == 36 and m.drivers == 3
    assert validate(spec.as_dict()) == validate(spec.as_dict())


# (changes to BASE, fragments the message must hold); errors at load time
LOAD_CASES = {
    "unknown top-level key": ({"nmae": "x"}, ["unknown top-level key 'nmae'", "did you mean 'name'"]),
    "unknown section": ({"geometri.nx": 6}, ["unknown section [geometri]", "did you mean 'geometry'",
                                             "allowed:", "controller"]),
    "unknown key, did you mean": ({"geometry.pitch_m": 1.0}, ["unknown key geometry.pitch_m",
                                                              "did you mean 'pitch_mm'", "allowed:"]),
    "unknown key, no suggestion": ({"controller.zzz": 1}, ["unknown key controller.zzz", "allowed:",
                                                           "max_pulses"]),
    "section given as a value": ({"geometry": 5}, ["geometry", "table"]),
    "missing name": ({"name": DELETE}, ["missing required key name"]),
    "missing geometry.nx": ({"geometry.nx": DELETE}, ["missing required key geometry.nx"]),
    "missing geometry section": ({"geometry": DELETE}, ["missing required key geometry."]),
    "missing drivers.count": ({"drivers.count": DELETE}, ["missing required key drivers.count"]),
    "missing pulse.clamp_V": ({"pulse.clamp_V": DELETE}, ["missing required key pulse.clamp_V"]),
    "zero pitch": ({"geometry.pitch_mm": 0.0}, ["geometry.pitch_mm must be > 0, got 0.0"]),
    "negative pitch": ({"geometry.pitch_mm": -1.0}, ["geometry.pitch_mm must be > 0"]),
    "zero nx": ({"geometry.nx": 0}, ["geometry.nx must be >= 1, got 0"]),
    "fractional ny": ({"geometry.ny": 2.5}, ["geometry.ny must be a whole number, got 2.5"]),
    "zero drivers": ({"drivers.count": 0}, ["drivers.count must be >= 1"]),
    "negative drivers": ({"drivers.count": -2}, ["drivers.count must be >= 1, got -2"]),
    "zero tau": ({"pulse.tau_s": 0.0}, ["pulse.tau_s must be > 0"]),
    "negative tau": ({"pulse.tau_s": -1e-3}, ["pulse.tau_s must be > 0"]),
    "few samples per pulse": ({"pulse.samples_per_pulse": 3}, ["pulse.samples_per_pulse must be >= 4"]),
    "negative capacitance": ({"pulse.capacitance_nF": -1.0}, ["pulse.capacitance_nF must be >= 0"]),
    "neighbour crosstalk 1.0": ({"crosstalk.neighbour": 1.0}, ["crosstalk.neighbour must be < 1, got 1.0"]),
    "neighbour crosstalk -1.0": ({"crosstalk.neighbour": -1.0}, ["crosstalk.neighbour must be > -1, got -1.0"]),
    "all_to_all crosstalk 1.5": ({"crosstalk.all_to_all": 1.5}, ["crosstalk.all_to_all must be < 1, got 1.5"]),
    "coupling 1": ({"influence.coupling": 1.0}, ["influence.coupling must be < 1"]),
    "coupling 0": ({"influence.coupling": 0.0}, ["influence.coupling must be > 0"]),
    "nan pitch": ({"geometry.pitch_mm": math.nan}, ["geometry.pitch_mm must be finite, got nan"]),
    "inf nx": ({"geometry.nx": math.inf}, ["geometry.nx must be finite, got inf"]),
    "nan tau": ({"pulse.tau_s": math.nan}, ["pulse.tau_s must be finite"]),
    "-inf clamp": ({"pulse.clamp_V": [-math.inf, 1400.0]}, ["pulse.clamp_V[0] must be finite, got -inf"]),
    "nan crosstalk": ({"crosstalk.neighbour": math.nan}, ["crosstalk.neighbour must be finite"]),
    "inf noise": ({"sensor.noise_nm": math.inf}, ["sensor.noise_nm must be finite"]),
    "nan lambda": ({"controller.lambda": math.nan}, ["controller.lambda must be finite"]),
    "inf tol": ({"controller.tol_nm": math.inf}, ["controller.tol_nm must be finite"]),
    "nan gain spread": ({"material.gain_spread": math.nan}, ["material.gain_spread must be finite"]),
    "string for a number": ({"geometry.nx": "6"}, ["geometry.nx must be a whole number, got '6'"]),
    "bool for a number": ({"geometry.pitch_mm": True}, ["geometry.pitch_mm must be a number, got True"]),
    "bool for an integer": ({"controller.max_pulses": False}, ["controller.max_pulses must be a whole number"]),
    "list for a string": ({"name": ["a", "b"]}, ["name must be a string, got ['a', 'b']"]),
    "number for a string": ({"description": 3}, ["description must be a string, got 3"]),
    "list for a choice": ({"geometry.layout": ["square"]}, ["geometry.layout must be one of 'square', 'hex'"]),
    "clamp not straddling 0": ({"pulse.clamp_V": [100.0, 1400.0]}, ["pulse.clamp_V must straddle 0"]),
    "clamp all negative": ({"pulse.clamp_V": [-850.0, -10.0]}, ["pulse.clamp_V must straddle 0"]),
    "clamp wrong order": ({"pulse.clamp_V": [1400.0, -850.0]}, ["pulse.clamp_V must be [low, high] with low < high"]),
    "clamp wrong length": ({"pulse.clamp_V": [-850.0, 0.0, 1400.0]}, ["pulse.clamp_V must be a list of two numbers"]),
    "clamp a number": ({"pulse.clamp_V": 1400.0}, ["pulse.clamp_V must be a list of two numbers"]),
    "clamp with a string": ({"pulse.clamp_V": [-850.0, "max"]}, ["pulse.clamp_V[1] must be a number"]),
    "material name and file": ({"material.file": "m.npz"}, ["[material] needs exactly one of name", "or file"]),
    "material neither": ({"material.name": DELETE}, ["[material] needs exactly one of name", "paper"]),
    "unknown material": ({"material.name": "granite"},
                         ["material.name must be one of 'paper', 'classical'", "'granite'"]),
    "gain spread too big": ({"material.gain_spread": 0.7}, ["material.gain_spread must be <= 0.5"]),
    "missing material file": ({"material.name": DELETE, "material.file": "nope.npz"},
                              ["material.file: file", "nope.npz does not exist"]),
    "missing crosstalk matrix": ({"crosstalk.matrix": "xt.npz"}, ["crosstalk.matrix: file", "xt.npz does not exist"]),
    "missing influence matrix": ({"influence.kind": "matrix", "influence.matrix": "A.npz"},
                                 ["influence.matrix: file", "A.npz does not exist"]),
    "influence matrix kind without file": ({"influence.kind": "matrix"},
                                           ["influence.kind = 'matrix' needs influence.matrix"]),
    "bad influence kind": ({"influence.kind": "lorentz"}, ["influence.kind must be one of 'gaussian', 'matrix'"]),
    "bad policy": ({"controller.policy": "fastest"}, ["controller.policy must be one of 'round-robin', 'worst-first'",
                                                      "'fastest'"]),
    "bad rule": ({"controller.rule": "newton"}, ["controller.rule must be one of 'fixed', 'secant'"]),
    "bad reversal": ({"controller.reversal": "none"}, ["controller.reversal must be one of 'edge', 'paper'"]),
    "bad wiring": ({"drivers.wiring": "random"}, ["drivers.wiring must be one of 'interleaved', 'blocks'"]),
    "bad layout": ({"geometry.layout": "triangle"}, ["geometry.layout must be one of 'square', 'hex'"]),
    "lambda 0": ({"controller.lambda": 0.0}, ["controller.lambda must be > 0", "'auto'"]),
    "lambda negative": ({"controller.lambda": -0.3}, ["controller.lambda must be > 0", "'auto'"]),
    "lambda fast": ({"controller.lambda": "fast"}, ["controller.lambda", "'fast'", "'auto'"]),
    "tol 0": ({"controller.tol_nm": 0.0}, ["controller.tol_nm must be > 0"]),
    "max pulses 0": ({"controller.max_pulses": 0}, ["controller.max_pulses must be >= 1"]),
    "segments [0, 1]": ({"geometry.segments": [0, 1]}, ["geometry.segments[0] must be >= 1, got 0"]),
    "segments one number": ({"geometry.segments": [2]}, ["geometry.segments must be a list of two numbers"]),
    "zero aperture": ({"geometry.aperture_radius_mm": 0.0}, ["geometry.aperture_radius_mm must be > 0"]),
    "pixels per pitch 0": ({"surface.pixels_per_pitch": 0}, ["surface.pixels_per_pitch must be > 0"]),
    "negative noise": ({"sensor.noise_nm": -0.1}, ["sensor.noise_nm must be >= 0"]),
    "negative seed": ({"material.seed": -1}, ["material.seed must be >= 0"]),
    "bad first": ({"controller.first": "guess"}, ["controller.first must be one of 'model', 'w0'"]),
    "first w0 without w0": ({"controller.first": "w0"}, ["controller.first = 'w0' needs controller.w0"]),
    "w0 without first": ({"controller.w0": 500.0}, ["controller.w0 is used only with controller.first = 'w0'"]),
    "w0 outside the clamps": ({"controller.first": "w0", "controller.w0": 2000.0},
                              ["controller.w0 = 2000 must lie in pulse.clamp_V = [-850, 1400]"]),
    "w0 a string": ({"controller.first": "w0", "controller.w0": "500"}, ["controller.w0 must be a number"]),
    "initial a word": ({"controller.initial": "saturate"}, ["controller.initial must be 'reset' or a list"]),
    "initial empty": ({"controller.initial": []}, ["controller.initial must be 'reset' or a list"]),
    "initial not at 0": ({"controller.initial": [1400.0, -800.0]}, ["controller.initial must end at 0"]),
    "initial outside the clamps": ({"controller.initial": [1400.0, -900.0, 0.0]},
                                   ["controller.initial: Interface extrema[1] = -900 is outside the input range"]),
    "initial not alternating": ({"controller.initial": [1000.0, 1200.0, 0.0]},
                                ["controller.initial: Interface extrema[1] = 1200 must fall below"]),
}


@pytest.mark.parametrize("case", sorted(LOAD_CASES))
def test_bad_array_file_fails_at_load(tmp_path, case):
    changes, fragments = LOAD_CASES[case]
    p = _write(tmp_path, _variant(changes))
    with pytest.raises(ValueError) as err:
        load_array(p)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: "), msg
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_enough_distinct_bad_files():
    assert len(LOAD_CASES) + len(BUILD_CASES) + 6 >= 30


@pytest.mark.parametrize("text, fragment", [
    ("name = 'x'\n[geometry\nnx = 3\n", "malformed TOML"),
    ("name = \n", "malformed TOML"),
    ("name = 'x'\nname = 'y'\n", "malformed TOML"),
])
def test_malformed_toml(tmp_path, text, fragment):
    p = _write(tmp_path, text)
    with pytest.raises(ValueError, match=fragment) as err:
        load_array(p)
    assert str(p) in str(err.value)


def test_missing_array_file_lists_shipped(tmp_path):
    with pytest.raises(ValueError, match="does not exist") as err:
        load_array(tmp_path / "nope.toml")
    assert "dm-32x32" in str(err.value)
    with pytest.raises(ValueError, match="shipped arrays"):
        load_array("no-such-array")


def _material_file(tmp_path):
    from remnant.preisach import materials

    f = tmp_path / "mat.npz"
    materials.paper().save(f)
    return f


# errors found when the mirror is built (they need the material or the layout)
BUILD_CASES = {
    "aperture holds no actuator": ({"geometry.aperture_radius_mm": 0.1},
                                   ["aperture of radius 0.1 mm holds no actuator", "aperture_radius_mm"]),
    "more drivers than channels": ({"drivers.count": 40}, ["drivers.count = 40 exceeds the 36 channels"]),
    "more drivers than a segment's channels": ({"drivers.count": 10, "geometry.nx": 3, "geometry.ny": 3,
                                                "geometry.segments": [2, 2]}, ["drivers.count = 10 exceeds the 9"]),
    "clamp beyond material range": ({"pulse.clamp_V": [-850.0, 1500.0]},
                                    ["pulse.clamp_V = [-850.0, 1500.0] leaves the material's input range",
                                     "[-1400, 1400]"]),
    "clamp below material range": ({"pulse.clamp_V": [-2000.0, 1400.0]}, ["pulse.clamp_V", "input range"]),
}


@pytest.mark.parametrize("case", sorted(BUILD_CASES))
def test_bad_array_file_fails_at_build(tmp_path, case):
    changes, fragments = BUILD_CASES[case]
    spec = load_array(_write(tmp_path, _variant(changes)))
    with pytest.raises(ValueError) as err:
        build_mirror(spec)
    for frag in fragments:
        assert frag in str(err.value), (frag, str(err.value))


def test_material_file_works_and_bad_matrices_fail(tmp_path):
    f = _material_file(tmp_path)
    spec = load_array(_write(tmp_path, _variant({"material.name": DELETE, "material.file": f.name})))
    assert build_mirror(spec).material.n == build_mirror(load_array(_write(tmp_path, BASE, "b.toml"))).material.n
    # an influence matrix of the wrong shape
    sp.save_npz(tmp_path / "A.npz", sp.csr_matrix(np.ones((3, 36))))
    spec = load_array(_write(tmp_path, _variant({"influence.kind": "matrix", "influence.matrix": "A.npz"})))
    with pytest.raises(ValueError, match=r"has shape \(3, 36\), expected \(pixels="):
        build_mirror(spec)
    # a crosstalk matrix of the wrong shape, and one with |c| >= 1
    sp.save_npz(tmp_path / "x.npz", sp.csr_matrix(np.zeros((5, 5))))
    spec = load_array(_write(tmp_path, _variant({"crosstalk.matrix": "x.npz"})))
    with pytest.raises(ValueError, match=r"crosstalk.matrix .* has shape \(5, 5\), expected \(36, 36\)"):
        build_mirror(spec)
    C = np.zeros((36, 36))
    C[0, 1] = 1.2
    sp.save_npz(tmp_path / "big.npz", sp.csr_matrix(C))
    spec = load_array(_write(tmp_path, _variant({"crosstalk.matrix": "big.npz"})))
    with pytest.raises(ValueError, match=r"\|c\| < 1"):
        build_mirror(spec)
    # couplings between segments (they run in parallel and share nothing) are refused
    C = np.zeros((72, 72))
    C[3, 40] = 0.05
    sp.save_npz(tmp_path / "across.npz", sp.csr_matrix(C))
    spec = load_array(_write(tmp_path, _variant({"crosstalk.matrix": "across.npz", "geometry.segments": [2, 1]})))
    with pytest.raises(ValueError, match=r"c\[3, 40\] couples channels of segments 0 and 1; crosstalk must stay "
                                         r"inside a segment"):
        build_mirror(spec)
    C[3, 40], C[3, 4] = 0.0, 0.05  # inside segment 0: fine
    sp.save_npz(tmp_path / "inside.npz", sp.csr_matrix(C))
    spec = load_array(_write(tmp_path, _variant({"crosstalk.matrix": "inside.npz", "geometry.segments": [2, 1]})))
    assert build_mirror(spec).channels == 72
    (tmp_path / "junk.npz").write_text("not a matrix")
    spec = load_array(_write(tmp_path, _variant({"crosstalk.matrix": "junk.npz"})))
    with pytest.raises(ValueError, match="crosstalk.matrix: cannot read"):
        build_mirror(spec)


def test_with_changes_revalidates(tmp_path):
    spec = load_array(_write(tmp_path, BASE))
    assert spec.with_changes(controller={"rule": "secant"}).controller["rule"] == "secant"
    with pytest.raises(ValueError, match="controller.policy must be one of"):
        spec.with_changes(controller={"policy": "fastest"})
    with pytest.raises(ValueError, match="unknown key controller.polcy"):
        spec.with_changes(controller={"polcy": "worst-first"})


# -- bad targets for a good array -----------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_mirror(tmp_path_factory):
    return build_mirror(load_array(_write(tmp_path_factory.mktemp("tiny"), BASE)))


@pytest.mark.parametrize("target, fragment", [
    ("Z0=50", "unknown Zernike index Z0"),
    ("Z1001=50", "unknown Zernike index Z1001"),
    ("Z4=fifty", "amplitude of Z4 must be a number"),
    ("Z4=50,,Z7", "cannot read Zernike term 'Z7'"),
    ("", "Z4=120"),
    ("   ", "Z4=120"),
    ("remnant=", "remnant=NM"),
    ("nosuchfile.npy", "neither Zernike terms"),
])
def test_bad_targets(tiny_mirror, target, fragment):
    with pytest.raises(ValueError, match=fragment.replace(".", r"\.")):
        plan_run(tiny_mirror, target)


def test_target_beyond_reach_without_clamping(tiny_mirror, tmp_path):
    f = tmp_path / "t.csv"
    f.write_text("channel,remnant_nm\n" + "".join(f"{c},{5000.0 if c == 7 else 100.0}\n" for c in range(36)))
    with pytest.raises(ValueError) as err:
        plan_run(tiny_mirror, str(f), clamp_target=False)
    msg = str(err.value)
    assert "target remnant of channel 7 (5000.00 nm) is outside its reachable range" in msg
    assert "--clamp" in msg and "(1 channels out of reach)" in msg
    plan, _ = plan_run(tiny_mirror, str(f), clamp_target=True)
    assert plan.unreachable.sum() == 1 and plan.remnant_target[7] == pytest.approx(plan.reachable[7, 1])
    with pytest.raises(ValueError, match="outside its reachable range"):
        plan_run(tiny_mirror, "remnant=-1e6", clamp_target=False)


# -- the shipped arrays -----------------------------------------------------------------------


SHIPPED = sorted(p.stem for p in ARRAYS_DIR.glob("*.toml"))


def test_initial_state_and_first_amplitude_choices(tmp_path):
    """controller.initial and controller.first: the reset and the model inversion by default, or the
    paper's I0 and a fixed w0 (arrays/paper-single.toml)."""
    from remnant.mirror.model import initial_bank, remnant_curve
    from remnant.preisach import materials as M
    from remnant.run.plan import first_amplitudes

    spec = load_array(_write(tmp_path, _variant({})))
    assert (spec.controller["initial"], spec.controller["first"], spec.controller["w0"]) == ("reset", "model", None)
    mirror = build_mirror(spec)
    bank = initial_bank(mirror)
    gamma_max = bank.output / mirror.gain                     # after the reset: gamma_max on every channel
    assert np.allclose(gamma_max, gamma_max[0])
    w, g = remnant_curve(mirror)
    assert w[0] == -850.0 and w[-1] == 0.0
    # reversal = "reset" (the default from the reset): the model's curve, inverted at a remnant
    # APPROACH (10 %) of the way back from the target to the reset remnant g(0) = g[-1]
    assert spec.controller["reversal"] == "reset"
    aim = float(g[100]) + 0.1 * (float(g[-1]) - float(g[100]))
    w0 = first_amplitudes(mirror, np.full(mirror.channels, float(g[100])), w, g)
    assert np.allclose(np.interp(w0, w, g), aim) and np.all(w0 > w[100])   # short of the target, on its reset side
    edge = build_mirror(spec.with_changes(controller={"reversal": "edge"}))
    assert np.allclose(first_amplitudes(edge, np.full(edge.channels, float(g[100])), w, g), w[100])  # inverted
    ps = build_mirror(load_array("paper-single"))
    assert ps.spec.controller["initial"] == [1400.0, -800.0, 0.0] and ps.spec.controller["first"] == "w0"
    b = initial_bank(ps)
    ref = M.paper()
    from remnant import ActuatorBank

    assert b.output[0] == ActuatorBank(ref, 1, initial=M.PAPER_I0).output[0]
    w, g = remnant_curve(ps)
    assert w[0] == -850.0 and w[-1] == 1400.0 and g.max() == pytest.approx(433.3, abs=1.0)
    assert np.all(first_amplitudes(ps, np.array([250.0]), w, g) == 500.0)


def test_shipped_arrays_listed():
    assert {"dm-32x32", "hdm-64x64", "hdm-5x5", "paper-single", "giant-1024"} <= set(SHIPPED)
    rows = dict(shipped_arrays())
    assert set(rows) == set(SHIPPED)
    assert not any(d.startswith("(invalid") for d in rows.values())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_array_loads_and_builds(name):
    spec = load_array(name)
    assert spec.name == name and spec.description
    assert load_array(ARRAYS_DIR / f"{name}.toml") == spec
    geo = spec.geometry
    if name == "giant-1024":  # 1e6 channels: only check what the file says
        assert geo["nx"] * geo["ny"] * geo["segments"][0] * geo["segments"][1] == 1024 * 1024
        return
    m = build_mirror(spec)
    assert m.channels >= 1 and m.drivers == spec.drivers["count"] * m.segments
    assert m.influence.shape == (m.grid.pixels, m.channels)
    assert np.array_equal(np.sort(m.drv_ch), np.arange(m.channels))
