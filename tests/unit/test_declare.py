"""The run state is declared once: the declarations match the live arrays, and what derives from them."""

import os
from dataclasses import dataclass

import numpy as np
import pytest

from remnant.control.scheduler import CHANNEL_FIELDS, SchedulerPack, SchedulerState
from remnant.declare import array_field, array_fields, layout, pack, pack_type
from remnant.io.observers import ENGINE_STATE_FIELDS
from remnant.mirror.arrayfile import load_array
from remnant.mirror.model import build_mirror
from remnant.preisach.bank import BankPack, BankState
from remnant.run import Plan, plan_run, start_run

SPEC = os.path.join(os.path.dirname(__file__), "scale", "seg-2x2.toml")


@pytest.fixture(scope="module")
def run():
    mirror = build_mirror(load_array(SPEC))
    plan, bank = plan_run(mirror, "Z4=60")
    return start_run(mirror, plan, bank, seed=3)


def test_declarations_match_the_live_arrays(run):
    m = run.mirror
    sizes = {"channel": m.channels, "driver": m.drivers, "segment": m.segments,
             "stack_slot": run.bank.capacity}
    for obj, cls in ((run.state, SchedulerState), (run.bank.state, BankState)):
        decl = layout(cls, sizes)
        assert set(decl) == {k for k in vars(obj) if isinstance(getattr(obj, k), np.ndarray)}
        for k, a in decl.items():
            live = getattr(obj, k)
            assert (str(live.dtype), live.shape) == (a.dtype, a.shape), k


def test_what_derives_from_them():
    assert CHANNEL_FIELDS == ("w_next", "w_last", "w_prev", "g_prev", "boost", "kicks", "e_meas", "pulses",
                              "status")
    assert ENGINE_STATE_FIELDS == ("stack", "psum", "depth", "last", "drops")
    assert SchedulerPack._fields == tuple(array_fields(SchedulerState))
    assert BankPack._fields == ENGINE_STATE_FIELDS
    assert array_fields(SchedulerState)["kicks"].dtype == "int64"


def test_pack_holds_the_same_arrays(run):
    p = pack(run.state)
    assert isinstance(p, SchedulerPack) and all(getattr(p, k) is getattr(run.state, k) for k in p._fields)
    assert isinstance(pack(run.bank.state), BankPack)


def test_array_field_carries_metadata():
    @dataclass
    class S:
        e: np.ndarray = array_field("float64", ("channel",), "nm", "error")
        n: int = 0

    assert list(array_fields(S)) == ["e"]
    assert layout(S, {"channel": 4})["e"].shape == (4,)
    t = pack_type(S)
    assert pack_type(S) is t and t._fields == ("e",)


def test_plan_part_slices_per_channel_fields(run):
    part = run.plan.part(36, 72)
    assert isinstance(part, Plan) and part.target is None and part.solution is None
    np.testing.assert_array_equal(part.remnant_target, run.plan.remnant_target[36:72])
    np.testing.assert_array_equal(part.reachable, run.plan.reachable[36:72])
    assert (part.lam, part.slope_max, part.sign) == (run.plan.lam, run.plan.slope_max, run.plan.sign)
