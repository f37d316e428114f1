"""A custom actuator array built in code, shaped to a coma + astigmatism target.

    python examples/custom_array.py [OUT.zarr]

The array description is the same dictionary an arrays/*.toml file holds; it is
validated exactly like a file.
"""

import sys

from remnant.io.record import ZarrRecorder
from remnant.mirror.arrayfile import validate
from remnant.shaping import shape

spec = validate({
    "name": "hex-demo",
    "description": "a small hexagonal mirror with two drivers",
    "geometry": {"layout": "hex", "nx": 12, "ny": 12, "pitch_mm": 1.5, "aperture_radius_mm": 8.0},
    "material": {"name": "paper", "gain_spread": 0.02, "seed": 4},
    "drivers": {"count": 2, "wiring": "blocks"},
    "pulse": {"tau_s": 0.002, "clamp_V": [-850.0, 1400.0]},
    "crosstalk": {"neighbour": 0.03},
    "sensor": {"noise_nm": 0.1},
    "controller": {"rule": "secant", "policy": "round-robin", "tol_nm": 0.5, "max_pulses": 80},
})

observer = ZarrRecorder(sys.argv[1], overwrite=True) if len(sys.argv) > 1 else None
result = shape(spec, "Z7=40,Z6=-25", seed=3, observer=observer)
print(f"{spec.name}: {result.channels} channels, converged={result.converged} in {result.slots} slots")
print(f"residual RMS {result.residual_rms_nm:.3f} nm of a {result.target_rms_nm:.2f} nm target "
      f"(fitting {result.fit_rms_nm:.3f} nm, control {result.control_rms_nm:.3f} nm)")
