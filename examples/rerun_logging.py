"""Log your own data to Rerun next to a remnant run: the run's viewer plus your own entities.

    python examples/rerun_logging.py demo.rrd
    rerun demo.rrd
"""

import sys

import numpy as np
import rerun as rr

import remnant
from remnant import materials
from remnant.io.viewer import RerunViewer
from remnant.mirror.arrayfile import load_array
from remnant.shaping import shape

path = sys.argv[1] if len(sys.argv) > 1 else "demo.rrd"

# 1. a mirror run, recorded by remnant's own viewer observer (columns, default blueprint)
viewer = RerunViewer(rrd=path, recording_id="remnant-demo")
result = shape(load_array("hdm-5x5"), "Z4=40", seed=1, observer=viewer)
viewer.close()

# 2. your own recording: the paper material's major loop, logged in one send_columns call
rec = rr.RecordingStream("remnant-user", recording_id="remnant-demo-loop")
rec.save(path.replace(".rrd", "-loop.rrd"))
m = materials.paper()
u = np.concatenate([np.linspace(0, 1400, 200), np.linspace(1400, -1400, 400), np.linspace(-1400, 1400, 400)])
y = remnant.ActuatorBank(m, 1).apply(u[None, :])[0]
rec.send_columns("loop/strain_nm", indexes=[rr.TimeColumn("sample", sequence=np.arange(u.size))],
                 columns=rr.Scalars.columns(scalars=y))
rec.send_columns("loop/voltage_V", indexes=[rr.TimeColumn("sample", sequence=np.arange(u.size))],
                 columns=rr.Scalars.columns(scalars=u))
rec.flush()
rec.disconnect()
print(f"hdm-5x5 converged={result.converged} in {result.slots} slots; wrote {path} and "
      f"{path.replace('.rrd', '-loop.rrd')}")
