"""Known failures, marked where they happen so that they are seen and come back when fixed (strict xfail)."""

import pytest

#: Issue 12 recalibrated ``materials.paper()`` to the paper's Fig. 3. Its remnant curve from the
#: mirror's reset falls by ~0.5 nm/V under negative pulses, but raising a remnant again after an
#: overshoot needs positive pulses of 500-1000 V (Fig. 3's gentle curve below 700 V). The mirror
#: controller's upward step (lambda |e| from the dead zone's edge, boosted at most 64x) never gets
#: there, so mirrors of the paper material run out of pulses. Remove this mark from a test once the
#: mirror controller can raise a remnant on this material (the mirror-fidelity work).
PAPER_MIRROR_DOES_NOT_CONVERGE = pytest.mark.xfail(
    strict=True, reason="issue 12: mirrors of the Fig. 3-faithful paper() material do not converge "
                        "(the controller cannot raise a remnant after an overshoot)")
