"""The paper's recursive remnant loop written out by hand with the public API.

    python examples/paper_loop.py

Start from the paper's I0, pulse, measure the remnant, update the amplitude with
w[k+1] = w[k] - lambda * e[k]. remnant's compiled controller does the same per
channel (remnant.control.run_control); here each step is visible.
"""

import numpy as np

import remnant
from remnant import materials

material = materials.paper()              # the calibrated butterfly PZT, [-1400, 1400] V, nm
I0 = materials.PAPER_I0                   # history 1400 -> -800 -> 0 from negative saturation
alpha2, beta2 = materials.PAPER_ALPHA2, materials.PAPER_BETA2

bounds = remnant.sector_bounds(material, alpha2=alpha2, beta2=beta2)
print(f"Gamma2+^Q = {bounds.gamma2_plus:.3f}, Gamma1-^Q = {bounds.gamma1_minus:.3f}, "
      f"lambda bound = {remnant.lambda_bound(bounds):.4f}")
reach = remnant.remnant_range(material, I0, alpha2, beta2)
print(f"reachable remnants from I0: [{reach.gamma_min:.2f}, {reach.gamma_max:.2f}] nm")

bank = remnant.ActuatorBank(material, count=1, initial=I0)
lam, gamma_d, w = 0.28, 250.0, 500.0
print(f"k= 0  remnant {bank.output[0]:9.3f} nm  (I0)")
for k in range(20):
    remnant_k = bank.pulse(np.array([w]))[0]      # one triangular pulse 0 -> w -> 0
    e = remnant_k - gamma_d
    print(f"k={k + 1:2d}  w = {w:8.2f} V  remnant {remnant_k:9.3f} nm  e = {e:8.3f} nm")
    w = float(np.clip(w - lam * e, beta2, alpha2))
