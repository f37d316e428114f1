"""Observers of a run: the event protocol, the Zarr run store and the Rerun viewer.

The engine and the scheduler never import this package's ``record`` or
``viewer`` modules (nor zarr or rerun); they only call the methods of
:class:`~remnant.io.observers.Observer`. ``record`` and ``viewer`` are imported
lazily so that importing ``remnant.io`` stays cheap.
"""

from .observers import (
    Broadcast,
    CollectingObserver,
    NullObserver,
    Observer,
    RunInfo,
    RunSummary,
    SlotBlock,
    Snapshot,
    Traces,
)

__all__ = ["Broadcast", "CollectingObserver", "NullObserver", "Observer", "RunInfo", "RunSummary",
           "SlotBlock", "Snapshot", "Traces", "ZarrRecorder", "RunStore", "open_run",
           "read_engine_state", "RerunViewer", "replay"]


def __getattr__(name):  # lazy: zarr and rerun load only when asked for
    if name in ("ZarrRecorder", "RunStore", "open_run", "read_engine_state", "read_controller_state"):
        from . import record
        return getattr(record, name)
    if name in ("RerunViewer", "replay"):
        from . import viewer
        return getattr(viewer, name)
    raise AttributeError(f"module 'remnant.io' has no attribute {name!r}")
