"""Broadcast: non-critical observers (the viewer) are dropped with a warning; critical ones propagate."""

import pytest

from remnant.io.observers import Broadcast, CollectingObserver, NullObserver, Observer
from synthetic_run import play, synthetic_run


class Exploding(NullObserver):
    def __init__(self, critical, when="slots"):
        self.critical = critical
        self.when = when
        self.closed = False

    def slots(self, block):
        if self.when == "slots":
            raise OSError("viewer went away")

    def close(self):
        self.closed = True


def test_non_critical_failure_warns_and_drops():
    run = synthetic_run(slots=60)
    bad, good = Exploding(critical=False), CollectingObserver()
    b = Broadcast([bad, good])
    with pytest.warns(RuntimeWarning, match="viewer went away"):
        play(b, run)
    assert bad not in b.observers and bad.closed
    assert len(good.blocks) == len(run.blocks) and good.summary is run.summary and good.closed


def test_critical_failure_propagates_and_context_fails_everyone():
    run = synthetic_run(slots=60)
    good = CollectingObserver()
    with pytest.raises(OSError):
        with Broadcast([good, Exploding(critical=True)]) as b:
            play(b, run, close=False)
    assert good.failed and "OSError" in good.failed and good.closed


def test_protocol_is_runtime_checkable():
    assert isinstance(CollectingObserver(), Observer)
    assert isinstance(Broadcast([]), Observer)
