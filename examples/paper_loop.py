"""The paper's recursive remnant loop written out by hand with the public API.

    python examples/paper_loop.py

Index convention (the paper's Fig. 3, used everywhere in remnant):

    e_0      the error of I0, before any pulse;
    e_k      (k >= 1) the error after pulse k - 1, the pulse of amplitude w_{k-1};
    w_{k+1} = w_k - lambda * e_{k+1},   w_0 = 500 V.

Start from the paper's I0, pulse, measure the remnant, update the amplitude.
remnant's compiled controller does the same per channel (remnant.control.run_control);
here each step is visible, next to the digitised Fig. 3 (remnant.paper.FIG3_E, FIG3_W_*).
"""

import numpy as np

import remnant
from remnant import materials
from remnant.paper import FIG3_E, FIG3_W_HI, FIG3_W_LO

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
e = bank.output[0] - gamma_d                      # e_0: the error of I0
print(f"{'':4} {'w_k [V]':>9} {'Fig. 3':>9}   {'e_k [nm]':>9} {'Fig. 3':>7}")
for k in range(21):
    fig_w = f"{FIG3_W_LO[k]:.0f}" if FIG3_W_LO[k] == FIG3_W_HI[k] else f"{FIG3_W_LO[k]:.0f}-{FIG3_W_HI[k]:.0f}"
    print(f"k={k:2d} {w:9.2f} {fig_w:>9}   {e:9.3f} {FIG3_E[k]:7.0f}")
    if k == 20:
        break
    remnant_k = bank.pulse(np.array([w]))[0]      # pulse k: one triangle 0 -> w_k -> 0
    e = remnant_k - gamma_d                       # e_{k+1}: the error after pulse k
    w = float(np.clip(w - lam * e, beta2, alpha2))   # w_{k+1} = w_k - lambda e_{k+1}
