"""Actuator-array files (``arrays/*.toml``): reading and validating them into an :class:`ArraySpec`.

Every key is checked before any work starts. An error names the key, what was
found and what is allowed, in one line.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..preisach.materials import LIBRARY as _MATERIALS


def _arrays_dir() -> Path:
    """The shipped arrays: inside the installed package, or ``arrays/`` of a source checkout."""
    pkg = Path(__file__).resolve().parent.parent
    for cand in (pkg / "arrays", pkg.parent.parent / "arrays"):
        if cand.is_dir():
            return cand
    return pkg / "arrays"


ARRAYS_DIR = _arrays_dir()


#: ``[sensor] kind``: the per-channel remnant reading, or the surface through a reconstructor (see
#: :mod:`remnant.mirror.reconstructor`); ``"slopes"`` (Shack-Hartmann) is named but not implemented
SENSOR_KINDS = ("remnant", "wavefront", "slopes")
#: the [sensor] keys that only the wavefront sensor reads (a remnant run's scenario leaves them out)
WAVEFRONT_KEYS = ("kind", "regularisation", "reach_pitches")


def _num(lo=None, hi=None, lo_open=False, hi_open=False, integer=False):
    def check(key, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"{key} must be a {'whole ' if integer else ''}number, got {v!r}"
        if not math.isfinite(v):
            return f"{key} must be finite, got {v}"
        if integer and int(v) != v:
            return f"{key} must be a whole number, got {v}"
        if lo is not None and (v <= lo if lo_open else v < lo):
            return f"{key} must be {'>' if lo_open else '>='} {lo}, got {v}"
        if hi is not None and (v >= hi if hi_open else v > hi):
            return f"{key} must be {'<' if hi_open else '<='} {hi}, got {v}"
        return None
    return check


def _choice(*options):
    def check(key, v):
        if v not in options:
            return f"{key} must be one of {', '.join(map(repr, options))}, got {v!r}"
        return None
    return check


def _text(key, v):
    return None if isinstance(v, str) else f"{key} must be a string, got {v!r}"


def _pair(inner, ordered=True):
    def check(key, v):
        if not isinstance(v, list) or len(v) != 2:
            return f"{key} must be a list of two numbers, got {v!r}"
        for k, x in enumerate(v):
            err = inner(f"{key}[{k}]", x)
            if err:
                return err
        if ordered and not v[0] < v[1]:
            return f"{key} must be [low, high] with low < high, got {v!r}"
        return None
    return check


def _flag(key, v):
    return None if isinstance(v, bool) else f"{key} must be true or false, got {v!r}"


def _int_list(key, v):
    if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, int) or x < 0 for x in v):
        return f"{key} must be a list of channel or driver numbers (whole numbers >= 0), got {v!r}"
    return None


def _lambda(key, v):
    if v == "auto":
        return None
    err = _num(0, lo_open=True)(key, v)
    return f"{err} (or 'auto')" if err else None


def _initial(key, v):
    if v == "reset":
        return None
    if (not isinstance(v, list) or not v
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)):
        return (f"{key} must be 'reset' or a list of turning points from negative saturation ending at 0 "
                f"(e.g. [1400, -800, 0]), got {v!r}")
    if v[-1] != 0:
        return f"{key} must end at 0 (the remnant is read at zero input), got {v!r}"
    return None


# section -> key -> (check, default); a default of ... means required
SCHEMA: dict[str, dict[str, tuple[Callable, Any]]] = {
    "": {"name": (_text, ...), "description": (_text, "")},
    "geometry": {
        "layout": (_choice("square", "hex"), "square"),
        "nx": (_num(1, integer=True), ...),
        "ny": (_num(1, integer=True), ...),
        "pitch_mm": (_num(0, lo_open=True), ...),
        "aperture_radius_mm": (_num(0, lo_open=True), None),
        "segments": (_pair(_num(1, integer=True), ordered=False), [1, 1]),
    },
    "material": {
        "name": (_choice(*_MATERIALS), None),
        "file": (_text, None),
        "gain_spread": (_num(0, 0.5), 0.0),
        "seed": (_num(0, integer=True), 0),
    },
    "drivers": {
        "count": (_num(1, integer=True), ...),
        "wiring": (_choice("interleaved", "blocks"), "interleaved"),
    },
    "pulse": {
        "tau_s": (_num(0, lo_open=True), 1e-3),
        "samples_per_pulse": (_num(4, integer=True), 50),
        "clamp_V": (_pair(_num()), ...),
        "capacitance_nF": (_num(0), 10.0),
    },
    "crosstalk": {
        "neighbour": (_num(-1, 1, lo_open=True, hi_open=True), 0.0),
        "all_to_all": (_num(-1, 1, lo_open=True, hi_open=True), 0.0),
        "matrix": (_text, None),
    },
    "influence": {
        "kind": (_choice("gaussian", "matrix", "membrane"), "gaussian"),
        "coupling": (_num(0, 1, lo_open=True, hi_open=True), 0.15),
        "cutoff_pitches": (_num(0, lo_open=True), 2.5),
        "matrix": (_text, None),
        # kind = "membrane" (remnant.mirror.membrane): kappa = k p^2 / T, drive share, electrode side / pitch
        "spring": (_num(0, lo_open=True), 43.0),
        "drive": (_num(0, 1, lo_open=True), 0.25),
        "fill": (_num(0, 1, lo_open=True), 0.73),
        "clamp_radius_mm": (_num(0, lo_open=True), None),
        "window_pitches": (_num(0, lo_open=True), None),
    },
    "surface": {
        "pixels_per_pitch": (_num(0, 16, lo_open=True), 2.0),
        "pupil_radius_mm": (_num(0, lo_open=True), None),
        "target": (_text, None),  # the target `remnant run ARRAY` shapes when --target is not given
    },
    "sensor": {
        "kind": (_choice(*SENSOR_KINDS), "remnant"),
        "noise_nm": (_num(0), 0.0),
        "dropout": (_num(0, 1, hi_open=True), 0.0),
        "outliers": (_num(0, 1, hi_open=True), 0.0),
        "outlier_nm": (_num(0), 50.0),
        "readings": (_choice(1, 3), 1),
        "regularisation": (_num(0), 1e-5),
        "reach_pitches": (_num(0, 8, lo_open=True), 3.5),
    },
    "faults": {
        "dead_channels": (_int_list, []),
        "dead_fraction": (_num(0, 0.5), 0.0),
        "failed_drivers": (_int_list, []),
        "rewire": (_flag, True),
        "seed": (_num(0, integer=True), 0),
    },
    "controller": {
        "rule": (_choice("fixed", "secant"), "fixed"),
        "lambda": (_lambda, "auto"),
        "tol_nm": (_num(0, lo_open=True), 1.0),
        "max_pulses": (_num(1, integer=True), 50),
        "policy": (_choice("round-robin", "worst-first"), "round-robin"),
        # default: "reset" from the reset state, else "edge" (see _check_controller)
        "reversal": (_choice("edge", "paper", "reset", "rise"), None),
        "initial": (_initial, "reset"),
        "first": (_choice("model", "w0"), "model"),
        # the controller's model of the material (first guesses, slopes): a material name or a .npz file
        # (default: the plant's nominal material), and the gain it assumes (the plant's spread is unknown to it)
        "model": (_text, None),
        "model_gain": (_num(0, lo_open=True), 1.0),
        "w0": (_num(), None),
        "surface_tol": (_num(0, 1, lo_open=True), 0.01),
    },
}


@dataclass(frozen=True)
class ArraySpec:
    """A validated array file: one dict per section, every key present (defaults filled in).

    Attributes
    ----------
    name, description : str
    geometry, material, drivers, pulse, crosstalk, influence, surface, sensor, controller, faults : dict
    source : Path or None
        The file it was read from (relative file names in it resolve against its folder).
    text : str
        The TOML text, kept for the run store.
    """

    name: str
    description: str
    geometry: dict
    material: dict
    drivers: dict
    pulse: dict
    crosstalk: dict
    influence: dict
    surface: dict
    sensor: dict
    controller: dict
    faults: dict
    source: Path | None = None
    text: str = field(default="", repr=False)

    def resolve(self, name: str) -> Path:
        """A file named in the array file, relative to the file's folder."""
        p = Path(name)
        if not p.is_absolute() and self.source is not None:
            p = self.source.parent / p
        return p

    def with_changes(self, **sections) -> ArraySpec:
        """A copy with some keys replaced, e.g. ``with_changes(controller={"rule": "secant"})``, re-validated."""
        data = self.as_dict()
        for sec, keys in sections.items():
            data.setdefault(sec, {}).update(keys)
        return validate(data, source=self.source, text=self.text)

    def as_dict(self) -> dict:
        out = {"name": self.name, "description": self.description}
        for sec in SCHEMA:
            if sec:
                out[sec] = dict(getattr(self, sec))
        return out


def _where(source) -> str:
    return f"{source}: " if source else ""


def _suggest(word, options) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def validate(data: dict, source: Path | None = None, text: str = "") -> ArraySpec:
    """Validate parsed TOML data; raise ``ValueError`` naming the first bad key."""
    where = _where(source)
    sections = {k for k in SCHEMA if k}
    out: dict[str, dict] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            if key not in sections:
                raise InputError(f"{where}unknown section [{key}]{_suggest(key, sections)}; "
                                 f"allowed: {', '.join(sorted(sections))}")
        elif key in sections:
            raise InputError(f"{where}{key} must be a table ([{key}] section), got {value!r}")
        elif key not in SCHEMA[""]:
            raise InputError(f"{where}unknown top-level key {key!r}{_suggest(key, list(SCHEMA['']) + list(sections))}")
    for sec, keys in SCHEMA.items():
        given = data if sec == "" else data.get(sec, {})
        res = {}
        for key, value in given.items():
            if sec == "" and isinstance(value, dict):
                continue
            if key not in keys:
                raise InputError(f"{where}unknown key {sec + '.' if sec else ''}{key}{_suggest(key, keys)}; "
                                 f"allowed: {', '.join(keys)}")
        for key, (check, default) in keys.items():
            label = f"{sec}.{key}" if sec else key
            if key in given and not (given[key] is None and default is None):
                err = check(label, given[key])
                if err:
                    raise InputError(f"{where}{err}")
                res[key] = given[key]
            elif default is ...:
                raise InputError(f"{where}missing required key {label}")
            else:
                res[key] = default
        out[sec] = res
    mat = out["material"]
    if (mat["name"] is None) == (mat["file"] is None):
        raise InputError(f"{where}[material] needs exactly one of name (one of {', '.join(_MATERIALS)}) or file "
                         "(a .npz written by Material.save)")
    inf = out["influence"]
    if inf["kind"] == "matrix" and not inf["matrix"]:
        raise InputError(f"{where}influence.kind = 'matrix' needs influence.matrix = 'FILE.npz'")
    lo, hi = out["pulse"]["clamp_V"]
    if not lo < 0 < hi:
        raise InputError(f"{where}pulse.clamp_V must straddle 0 ([beta2 < 0, alpha2 > 0]), got {[lo, hi]}")
    _check_controller(out["controller"], lo, hi, where)
    _check_sensor(out["sensor"], where)
    spec = ArraySpec(name=out[""]["name"], description=out[""]["description"], source=source, text=text,
                     **{sec: out[sec] for sec in sections})
    model = out["controller"]["model"]
    if model is not None and model not in _MATERIALS and not model.endswith(".npz"):
        raise InputError(f"{where}controller.model must be one of {', '.join(map(repr, _MATERIALS))} or a "
                         f"material file 'FILE.npz', got {model!r}")
    for sec, key in (("material", "file"), ("crosstalk", "matrix"), ("influence", "matrix")):
        name = getattr(spec, sec)[key]
        if name and not spec.resolve(name).is_file():
            raise InputError(f"{where}{sec}.{key}: file {spec.resolve(name)} does not exist")
    if model is not None and model.endswith(".npz") and not spec.resolve(model).is_file():
        raise InputError(f"{where}controller.model: file {spec.resolve(model)} does not exist")
    return spec


def _check_sensor(se: dict, where: str) -> None:
    """The sensor kind against the keys that only the remnant sensor knows."""
    if se["kind"] == "slopes":
        raise InputError(f"{where}sensor.kind = 'slopes' (Shack-Hartmann slopes) is not implemented; use "
                         "'wavefront' (the surface on the pupil pixels) or 'remnant'")
    if se["kind"] == "wavefront" and (se["outliers"] or se["readings"] != 1):
        raise InputError(f"{where}sensor.outliers and sensor.readings apply to the remnant sensor only; with "
                         "sensor.kind = 'wavefront' set outliers = 0 and readings = 1 (or drop them)")


def _check_controller(ctl: dict, lo: float, hi: float, where: str) -> None:
    """The controller's initial state and first amplitude against each other and the clamps."""
    if ctl["first"] == "w0" and ctl["w0"] is None:
        raise InputError(f"{where}controller.first = 'w0' needs controller.w0 = VOLTS (the first amplitude)")
    if ctl["first"] != "w0" and ctl["w0"] is not None:
        raise InputError(f"{where}controller.w0 is used only with controller.first = 'w0' (first is "
                         f"{ctl['first']!r}); drop w0 or set first = 'w0'")
    if ctl["w0"] is not None and not lo <= ctl["w0"] <= hi:
        raise InputError(f"{where}controller.w0 = {ctl['w0']:g} must lie in pulse.clamp_V = [{lo:g}, {hi:g}]")
    if ctl["reversal"] is None:  # approach from one side needs the reset state to come back to
        ctl["reversal"] = "reset" if ctl["initial"] == "reset" else "edge"
    if ctl["reversal"] == "reset" and ctl["initial"] != "reset":
        raise InputError(f"{where}controller.reversal = 'reset' approaches from the reset state: it needs "
                         f"controller.initial = 'reset' (or another reversal)")
    if ctl["reversal"] == "rise" and (ctl["initial"] == "reset" or len(ctl["initial"]) < 2
                                      or not ctl["initial"][-2] < 0):
        raise InputError(f"{where}controller.reversal = 'rise' approaches along the rising branch of the initial "
                         f"history: it needs controller.initial ending on a minimum, like [1400, -800, 0]")
    if ctl["initial"] != "reset":
        from ..preisach.bank import Interface

        try:
            Interface(ctl["initial"]).validate(lo, hi)
        except ValueError as err:
            raise InputError(f"{where}controller.initial: {err} (pulse.clamp_V = [{lo:g}, {hi:g}])") from None


def load_array(path) -> ArraySpec:
    """Read and validate an array file. ``path`` may also name a shipped array (e.g. ``"dm-32x32"``)."""
    p = Path(path)
    if not p.exists() and not p.suffix:
        shipped = ARRAYS_DIR / f"{p.name}.toml"
        if shipped.is_file():
            p = shipped
    if not p.is_file():
        names = ", ".join(sorted(x.stem for x in ARRAYS_DIR.glob("*.toml")))
        raise InputError(f"array file {path} does not exist (shipped arrays: {names})")
    text = p.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: malformed TOML: {exc}") from None
    return validate(data, source=p, text=text)


def shipped_arrays() -> list[tuple[str, str]]:
    """(name, description) of every array shipped with the package."""
    out = []
    for f in sorted(ARRAYS_DIR.glob("*.toml")):
        try:
            spec = load_array(f)
            out.append((f.stem, spec.description))
        except ValueError as exc:
            out.append((f.stem, f"(invalid: {exc})"))
    return out
