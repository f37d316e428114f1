"""Synthetic loops of a known material, with noise like the shared PNZT loops', for honest validation.

The noise model was estimated once from the residuals of the default fit of
the three shared loops (``examples/validate_identify.py --noise`` repeats
the estimate): per loop, RMS 0.78, 0.70 and 0.41 % of the span, of which a
white part (from second differences) of about 0.1 % of the span; the rest is
correlated over about 4 of the 400 samples of a period (autocorrelation 1/e
at lag 4, i.e. 1 % of the period). It is drawn here as white noise of
``NOISE_WHITE`` plus Gaussian-filtered white noise of ``NOISE_CORR`` (RMS,
fractions of the loop's span) with a kernel of ``CORR_SIGMA`` periods.
It stands for what a rate-independent Preisach model cannot explain; it is
independent between loops, which the real model error may not be.
"""

from __future__ import annotations

import numpy as np

from ..bank import ActuatorBank
from ..material import Material
from .loops import Loop

#: White noise, RMS as a fraction of the loop's span.
NOISE_WHITE = 0.001
#: Correlated noise, RMS as a fraction of the loop's span.
NOISE_CORR = 0.0062
#: Standard deviation of the Gaussian kernel of the correlated noise, in periods (autocorrelation 1/e at 1 %).
CORR_SIGMA = 0.005
#: Samples per period of the shared loops.
SAMPLES = 400


def triangle(lo: float, hi: float, samples: int = SAMPLES, start: float | None = None) -> np.ndarray:
    """One period of a triangular sweep ``start -> hi -> lo -> start`` (default start: the midpoint).

    As in the shared loops: the first sample is just after ``start``, the
    turning points are sampled, ``samples`` equal time steps.
    """
    s = 0.5 * (lo + hi) if start is None else float(start)
    # piecewise-linear in time through (0, s), (t1, hi), (t2, lo), (1, s) with constant |du/dt|
    legs = np.array([hi - s, hi - lo, s - lo])
    t = np.concatenate([[0.0], np.cumsum(legs) / legs.sum()])
    tt = (np.arange(samples) + 0.5) / samples
    return np.interp(tt, t, [s, hi, lo, s])


def noise(y: np.ndarray, rng: np.random.Generator, white: float = NOISE_WHITE, corr: float = NOISE_CORR,
          sigma: float = CORR_SIGMA) -> np.ndarray:
    """Noise for one periodic loop ``y``: white plus circularly Gaussian-filtered noise (RMS: fractions of the span)."""
    T = y.size
    span = float(np.ptp(y))
    k = np.fft.rfftfreq(T) * T  # cycles per period
    g = np.exp(-0.5 * (2 * np.pi * k * sigma) ** 2)
    c = np.fft.irfft(np.fft.rfft(rng.standard_normal(T)) * g, n=T)
    c *= corr * span / np.sqrt(np.mean(c**2))
    return c + white * span * rng.standard_normal(T)


def loop(material: Material, u: np.ndarray, rng: np.random.Generator | None = None, offset: float = 0.0,
         name: str = "synthetic", **noise_kw) -> Loop:
    """The periodic steady-state output of ``material`` for ``u`` (one period; run twice), plus noise if ``rng``."""
    bank = ActuatorBank(material, 1)
    bank.apply(u[None, :])
    y = bank.apply(u[None, :])[0] + offset
    if rng is not None:
        y = y + noise(y, rng, **noise_kw)
    return Loop(u=np.asarray(u, dtype=np.float64), y=y, name=name)


def everett_error(true: Material, fitted: Material, lo: float, hi: float, points: int = 60) -> float:
    """RMS of ``E_fitted - E_true`` over ``lo <= b <= a <= hi``, as a fraction of ``max |E_true|`` there."""
    x = np.linspace(lo, hi, points)
    a, b = np.meshgrid(x, x, indexing="ij")
    m = b <= a
    et = true.everett_at(a[m], b[m])
    ef = fitted.everett_at(a[m], b[m])
    return float(np.sqrt(np.mean((ef - et) ** 2)) / np.abs(et).max())


# ---------------------------------------------------------------------------
# The validation cases (fixed before the method was evaluated on them)
# ---------------------------------------------------------------------------
#: Largest training-loop span every synthetic material is scaled to (nm), like the shared loops'.
SPAN_NM = 2000.0


def _scaled(m: Material, u_big: np.ndarray, name: str) -> Material:
    y = loop(m, u_big).y
    return Material.from_weights(m.mu * (SPAN_NM / np.ptp(y)), m.u_min, m.u_max, name=name)


def sample_b_material() -> Material:
    """The second synthetic sample: a made-up density on [-1000, 3000] V unlike PNZT's.

    A broad positive lobe at (alpha, beta) = (1400, -100) V, a negative lobe
    at (300, -700) V and a reversible band along the diagonal, 80 levels.
    """
    def f(a, b):
        return (np.exp(-((a - 1400) ** 2 / (2 * 500.0**2) + (b + 100) ** 2 / (2 * 600.0**2)))
                - 0.6 * np.exp(-((a - 300) ** 2 + (b + 700) ** 2) / (2 * 350.0**2))
                + 0.3 * np.exp(-((a - b) ** 2) / (2 * 150.0**2)))

    m = Material.from_function(f, -1000.0, 3000.0, 80)
    return _scaled(m, triangle(-1000.0, 3000.0, start=0.0), "sample-b")


def sample_b(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample B over ``[-A/3, A]``, starting at 0 V.

    Training: A = 1800, 2400, 3000 V; held out (inside their range): A = 2100
    and 2700 V. Noise like the shared loops' (:func:`noise`), seeded; random
    offsets of +-500 nm (the zero of a measured loop is arbitrary).
    """
    m = sample_b_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        return loop(m, triangle(-A / 3.0, A, samples, start=0.0), rng, offset=float(rng.uniform(-500, 500)),
                    name=f"sample-b {A:g} V")

    return m, [mk(A) for A in (1800.0, 2400.0, 3000.0)], [mk(A) for A in (2100.0, 2700.0)]


def family_case(material: Material, seed: int, samples: int = SAMPLES):
    """``(material, train, held)`` for a library material on ``[-U, U]``: symmetric triangles from their minimum.

    (From the minimum, not from 0 V: paper()'s output is too steep at 0 V for
    the loop-closure check of :func:`load_loop`.)

    Training amplitudes 0.6, 0.8, 1.0 U; held out 0.7 and 0.9 U. The material
    is scaled so that the 1.0 U loop spans ``SPAN_NM``; noise as in :func:`sample_b`.
    """
    U = min(-material.u_min, material.u_max)
    m = _scaled(material, triangle(-U, U, samples, start=-U), material.name)
    rng = np.random.default_rng(seed)

    def mk(f):
        return loop(m, triangle(-f * U, f * U, samples, start=-f * U), rng, offset=float(rng.uniform(-500, 500)),
                    name=f"{material.name} {f:g} U")

    return m, [mk(f) for f in (0.6, 0.8, 1.0)], [mk(f) for f in (0.7, 0.9)]


def sample_c_material() -> Material:
    """The third synthetic sample (made after the one revision of the fold rule): unipolar, 0 .. 150 V.

    A positive density along the coercive band ``alpha - beta ~ 60 V`` centred
    at ``alpha + beta ~ 150 V`` and a narrow reversible band on the diagonal,
    60 levels: a classical (non-butterfly) stack driven one-sided.
    """
    def f(a, b):
        return (np.exp(-((a - b - 60.0) ** 2) / (2 * 30.0**2) - ((a + b - 150.0) ** 2) / (2 * 60.0**2))
                + 0.5 * np.exp(-((a - b) ** 2) / (2 * 8.0**2)))

    m = Material.from_function(f, 0.0, 150.0, 60)
    return _scaled(m, triangle(0.0, 150.0, start=0.0), "sample-c")


def sample_c(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: unipolar loops of sample C over ``[0, A]`` from 0 V.

    Training: A = 90, 120, 150 V; held out: A = 105 and 135 V; noise and
    offsets as in :func:`sample_b`.
    """
    m = sample_c_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        return loop(m, triangle(0.0, A, samples, start=0.0), rng, offset=float(rng.uniform(-500, 500)),
                    name=f"sample-c {A:g} V")

    return m, [mk(A) for A in (90.0, 120.0, 150.0)], [mk(A) for A in (105.0, 135.0)]


#: Time constant of sample D's rate effect (a first-order lag of the output), in periods: 8 ms at 0.5 Hz.
RATE_TAU = 0.004


def lag(y: np.ndarray, tau: float = RATE_TAU) -> np.ndarray:
    """Periodic steady state of ``tau dz/dt + z = y`` over one period (``tau`` in periods): a rate effect."""
    k = np.fft.rfftfreq(y.size) * y.size  # cycles per period
    return np.fft.irfft(np.fft.rfft(y) / (1.0 + 2j * np.pi * k * tau), n=y.size)


def sample_d_material() -> Material:
    """The fourth synthetic sample (issue 16, round 3; made with the round-3 rules, before any result of them).

    Bipolar but lopsided, on [-60, 240] V: a positive lobe at (alpha, beta) =
    (150, 20) V elongated along the diagonal, a negative lobe at (60, -30) V
    and a reversible band on the diagonal, 72 levels. Unlike PNZT, B and C in
    range, shape and sign pattern.
    """
    def f(a, b):
        s, d = (a + b) / np.sqrt(2.0), (a - b) / np.sqrt(2.0)
        s0, d0 = (150.0 + 20.0) / np.sqrt(2.0), (150.0 - 20.0) / np.sqrt(2.0)
        return (np.exp(-((s - s0) ** 2) / (2 * 70.0**2) - ((d - d0) ** 2) / (2 * 30.0**2))
                - 0.5 * np.exp(-((a - 60.0) ** 2 + (b + 30.0) ** 2) / (2 * 40.0**2))
                + 0.4 * np.exp(-((a - b) ** 2) / (2 * 6.0**2)) * np.exp(-((a + b - 120.0) ** 2) / (2 * 200.0**2)))

    m = Material.from_function(f, -60.0, 240.0, 72)
    return _scaled(m, triangle(-60.0, 240.0, start=0.0), "sample-d")


def sample_d(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample D over ``[-A/4, A]`` from 0 V, with a rate effect and noise.

    The second-sample setup of issue 16: three loops over a wider range in
    (A = 160, 200, 240 V), loops inside that range held out: A = 180 V
    (between two training loops) and A = 130 V (inside the range, smaller than
    every training loop). The output passes through :func:`lag` (a rate
    effect no rate-independent Preisach model has), then gets the shared
    loops' noise (:func:`noise`) and a random offset of +-500 nm.
    """
    m = sample_d_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        lp = loop(m, triangle(-A / 4.0, A, samples, start=0.0), name=f"sample-d {A:g} V")
        y = lag(lp.y) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return m, [mk(A) for A in (160.0, 200.0, 240.0)], [mk(A) for A in (180.0, 130.0)]


#: Sample E's creep: the share of the output that follows with a delay, and that delay (periods).
CREEP_SHARE, CREEP_TAU = 0.05, 0.05


def sample_e_material() -> Material:
    """The fifth synthetic sample (issue 16, round 4; made after the round-4 revision, before any result of it).

    On [-600, 1200] V: a broad positive coercive lobe at (alpha, beta) =
    (450, -150) V, a narrower negative lobe at (900, 600) V (a contraction at
    high field) and a positive reversible band, 64 levels.
    """
    def f(a, b):
        return (np.exp(-((a - 450.0) ** 2) / (2 * 250.0**2) - ((b + 150.0) ** 2) / (2 * 300.0**2))
                - 0.7 * np.exp(-((a - 900.0) ** 2 + (b - 600.0) ** 2) / (2 * 150.0**2))
                + 0.25 * np.exp(-((a - b) ** 2) / (2 * 40.0**2)))

    m = Material.from_function(f, -600.0, 1200.0, 64)
    return _scaled(m, triangle(-600.0, 1200.0, start=0.0), "sample-e")


def sample_e(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample E over ``[-A/2, A]`` from 0 V, with creep and noise.

    Training A = 800, 1000, 1200 V; held out A = 900 V (between two training
    loops) and A = 650 V (inside the range, smaller than every training loop).
    A share ``CREEP_SHARE`` of the output follows through :func:`lag` with
    ``CREEP_TAU`` (slow creep after every reversal), then the shared loops'
    noise and a random offset of +-500 nm.
    """
    m = sample_e_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        lp = loop(m, triangle(-A / 2.0, A, samples, start=0.0), name=f"sample-e {A:g} V")
        y = (1.0 - CREEP_SHARE) * lp.y + CREEP_SHARE * lag(lp.y, CREEP_TAU) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return m, [mk(A) for A in (800.0, 1000.0, 1200.0)], [mk(A) for A in (900.0, 650.0)]


def sample_f_material() -> Material:
    """The sixth synthetic sample (issue 16, round 5; made with the round-5 rules, before any result of them).

    Symmetric range +-500 V like a bipolar PNZT drive: a positive coercive lobe
    at (alpha, beta) = (180, -160) V, a negative lobe at (-50, -380) V and a
    positive reversible band, 70 levels.
    """
    def f(a, b):
        return (np.exp(-((a - 180.0) ** 2 + (b + 160.0) ** 2) / (2 * 110.0**2))
                - 0.5 * np.exp(-((a + 50.0) ** 2 + (b + 380.0) ** 2) / (2 * 80.0**2))
                + 0.3 * np.exp(-((a - b) ** 2) / (2 * 20.0**2)))

    m = Material.from_function(f, -500.0, 500.0, 70)
    return _scaled(m, triangle(-500.0, 500.0, start=-500.0), "sample-f")


def sample_f(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: symmetric loops of sample F over ``[-A, A]`` from ``-A``, rate lag, creep, noise.

    Training A = 300, 400, 500 V; held out A = 350 V (between) and 250 V
    (smaller than every training loop). The output passes through a lag of
    0.2 % of a period, then creep as in :func:`sample_e`, then the shared
    loops' noise and a random offset of +-500 nm.
    """
    m = sample_f_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        lp = loop(m, triangle(-A, A, samples, start=-A), name=f"sample-f {A:g} V")
        y = lag(lp.y, 0.002)
        y = (1.0 - CREEP_SHARE) * y + CREEP_SHARE * lag(y, CREEP_TAU) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return m, [mk(A) for A in (300.0, 400.0, 500.0)], [mk(A) for A in (350.0, 250.0)]


def sample_g_material() -> Material:
    """The seventh synthetic sample (issue 16, round 6; made with the round-6 rules, before any result of them).

    On [-480, 1600] V: a strongly concentrated reversible part (a band of
    8 V on the diagonal, far narrower than a cell, so it sits on the diagonal
    cells, its line density growing with the field; about 38 % of the largest
    loop's span) plus a broad asymmetric
    irreversible part (a lobe at (alpha, beta) = (900, 150) V elongated along
    alpha and a weaker, rounder one at (400, -250) V), 80 levels.
    """
    def f(a, b):
        return (12.0 * np.exp(-((a - b) ** 2) / (2 * 8.0**2)) * (1.0 + 0.5 * (a + b) / 1600.0)
                + np.exp(-((a - 900.0) ** 2) / (2 * 450.0**2) - ((b - 150.0) ** 2) / (2 * 250.0**2))
                + 0.5 * np.exp(-((a - 400.0) ** 2 + (b + 250.0) ** 2) / (2 * 200.0**2)))

    m = Material.from_function(f, -480.0, 1600.0, 80)
    return _scaled(m, triangle(-480.0, 1600.0, start=0.0), "sample-g")


def sample_g(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample G over ``[-0.3 A, A]`` from 0 V, noise like the shared loops'.

    Training A = 1000, 1300, 1600 V; held out A = 1150 V (between two
    training loops) and A = 800 V (inside the range, smaller than every
    training loop): the issue's second-sample setup. The shared loops' noise
    (:func:`noise`) and a random offset of +-500 nm; no rate effect.
    """
    m = sample_g_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        return loop(m, triangle(-0.3 * A, A, samples, start=0.0), rng, offset=float(rng.uniform(-500, 500)),
                    name=f"sample-g {A:g} V")

    return m, [mk(A) for A in (1000.0, 1300.0, 1600.0)], [mk(A) for A in (1150.0, 800.0)]


#: Sample H's drift: the largest linear drift over one period, as a fraction of the loop's span (random sign and size).
DRIFT_MAX = 0.004


def sample_h_material() -> Material:
    """The eighth synthetic sample (issue 16, round 7; made with the round-7 rules, before any result of them).

    Negative-heavy, on [-2400, 800] V: a positive coercive lobe at (alpha,
    beta) = (300, -900) V elongated along alpha, a compact negative lobe at
    (-1500, -1750) V (a contraction at high negative field) and a reversible
    band whose line density falls away from -800 V, 68 levels. Unlike A-G
    in range, sweep direction and sign pattern.
    """
    def f(a, b):
        return (np.exp(-((a - 300.0) ** 2) / (2 * 500.0**2) - ((b + 900.0) ** 2) / (2 * 350.0**2))
                - 0.8 * np.exp(-((a + 1500.0) ** 2 + (b + 1750.0) ** 2) / (2 * 220.0**2))
                + 0.35 * np.exp(-((a - b) ** 2) / (2 * 25.0**2)) * np.exp(-((0.5 * (a + b) + 800.0) ** 2)
                                                                         / (2 * 900.0**2)))

    m = Material.from_function(f, -2400.0, 800.0, 68)
    return _scaled(m, triangle(-2400.0, 800.0, start=0.0), "sample-h")


def sample_h(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample H over ``[-A, A/3]`` from 0 V, rate lag, drift and noise.

    Training A = 1600, 2000, 2400 V; held out A = 1800 V (between two
    training loops) and A = 1200 V (inside the range, smaller than every
    training loop). The output passes through a lag of 0.3 % of a period,
    then drifts linearly over the period by up to ``DRIFT_MAX`` of its span
    (so the measured loop does not close, as a drifting sensor's), then gets
    the shared loops' noise and a random offset of +-500 nm.
    """
    m = sample_h_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        lp = loop(m, triangle(-A, A / 3.0, samples, start=0.0), name=f"sample-h {A:g} V")
        y = lag(lp.y, 0.003)
        t = (np.arange(y.size) + 0.5) / y.size
        y = y + float(rng.uniform(-DRIFT_MAX, DRIFT_MAX)) * float(np.ptp(y)) * (t - 0.5) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return m, [mk(A) for A in (1600.0, 2000.0, 2400.0)], [mk(A) for A in (1800.0, 1200.0)]


def sample_i_material() -> Material:
    """The ninth synthetic sample (issue 16, round 8; made with the round-8 rules, before any result of them).

    On [-900, 900] V: a round positive coercive lobe at (alpha, beta) =
    (200, -200) V, a negative lobe at (700, 500) V elongated along the
    diagonal, and an even reversible band, 64 levels.
    """
    def f(a, b):
        s, d = (a + b) / np.sqrt(2.0), (a - b) / np.sqrt(2.0)
        s0, d0 = (700.0 + 500.0) / np.sqrt(2.0), (700.0 - 500.0) / np.sqrt(2.0)
        return (np.exp(-((a - 200.0) ** 2 + (b + 200.0) ** 2) / (2 * 260.0**2))
                - 0.6 * np.exp(-((s - s0) ** 2) / (2 * 260.0**2) - ((d - d0) ** 2) / (2 * 90.0**2))
                + 0.2 * np.exp(-((a - b) ** 2) / (2 * 30.0**2)))

    m = Material.from_function(f, -900.0, 900.0, 64)
    return _scaled(m, triangle(-900.0, 900.0, start=-900.0), "sample-i")


def sample_i(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample I on shifted windows, not nested, creep and noise.

    Unlike A-H, the loops are biased minor loops, not nested: training
    windows [-600, 600], [-300, 900] and [-900, 300] V; held out [-450, 750] V
    (inside the others' range, nested in none) and [-400, 400] V (inside the
    range, smaller than every training loop). Each sweep starts at its
    window's midpoint. Creep as in :func:`sample_e`, the shared loops' noise
    and a random offset of +-500 nm.
    """
    m = sample_i_material()
    rng = np.random.default_rng(seed)

    def mk(lo, hi):
        lp = loop(m, triangle(lo, hi, samples), name=f"sample-i [{lo:g}, {hi:g}] V")
        y = (1.0 - CREEP_SHARE) * lp.y + CREEP_SHARE * lag(lp.y, CREEP_TAU) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return (m, [mk(-600.0, 600.0), mk(-300.0, 900.0), mk(-900.0, 300.0)],
            [mk(-450.0, 750.0), mk(-400.0, 400.0)])


def sample_j_material() -> Material:
    """The tenth synthetic sample (issue 16, round 9; made with the round-9 rules, before any result of them).

    On [-600, 1000] V, mostly reversible: a band along the diagonal whose
    line density is proportional to the input (negative below 0 V, so the
    reversible strain is quadratic in the voltage, as an electrostrictive
    material's), plus a thin coercive lobe at (alpha, beta) = (300, -300) V
    and a weak negative lobe at (800, 600) V, 64 levels. Unlike A-I, the
    loops are thin (the branches of the full loop are 24 % of its span apart
    at 0 V): most of the output is the reversible part.
    """
    def f(a, b):
        mid = 0.5 * (a + b)
        return (1.2 * np.exp(-((a - b) ** 2) / (2 * 30.0**2)) * mid / 1000.0
                + 0.05 * np.exp(-((a - 300.0) ** 2 + (b + 300.0) ** 2) / (2 * 150.0**2))
                - 0.02 * np.exp(-((a - 800.0) ** 2 + (b - 600.0) ** 2) / (2 * 120.0**2)))

    m = Material.from_function(f, -600.0, 1000.0, 64)
    return _scaled(m, triangle(-600.0, 1000.0, start=1000.0), "sample-j")


def sample_j(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: loops of sample J over ``[-0.6 A, A]`` from ``A`` down, rate lag and noise.

    Training A = 600, 800, 1000 V; held out A = 700 V (between two training
    loops) and A = 450 V (inside the range, smaller than every training
    loop). Each sweep starts at its top and goes down first. The output
    passes through a lag of 0.2 % of a period, then gets the shared loops'
    noise and a random offset of +-500 nm.
    """
    m = sample_j_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        lp = loop(m, triangle(-0.6 * A, A, samples, start=A), name=f"sample-j {A:g} V")
        y = lag(lp.y, 0.002) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return m, [mk(A) for A in (600.0, 800.0, 1000.0)], [mk(A) for A in (700.0, 450.0)]


def sample_k_material() -> Material:
    """The eleventh synthetic sample (issue 16, round 10; made with the round-10 rules, before any result of them).

    On [-1500, 1500] V, 96 levels (finer than the fit's 64, and not a multiple
    of it): a hard coercive lobe at (alpha, beta) = (900, -900) V (so the
    smaller loops barely open it), a reversible band along the diagonal whose
    line density grows with ``|u|``, and a negative lobe at (1200, 300) V, the
    sign-indefinite part of a butterfly. Unlike A-J, the loops are symmetric
    and their hysteresis grows steeply with the amplitude.
    """
    def f(a, b):
        mid, dif = 0.5 * (a + b), a - b
        return (np.exp(-((dif - 1800.0) ** 2) / (2 * 250.0**2) - (mid**2) / (2 * 350.0**2))
                + 3.0 * np.exp(-(dif**2) / (2 * 25.0**2)) * (0.3 + np.abs(mid) / 1500.0)
                - 0.35 * np.exp(-((a - 1200.0) ** 2 + (b - 300.0) ** 2) / (2 * 180.0**2)))

    m = Material.from_function(f, -1500.0, 1500.0, 96)
    return _scaled(m, triangle(-1500.0, 1500.0, start=0.0), "sample-k")


def sample_k(seed: int, samples: int = SAMPLES):
    """``(material, train, held)``: symmetric loops of sample K over ``[-A, A]`` from 0 V, rate lag, creep and noise.

    Training A = 900, 1200, 1500 V; held out A = 1050 V (between two training
    loops) and A = 700 V (inside the range, smaller than every training
    loop). Each sweep starts at 0 V and rises first. The output passes
    through a lag of 0.3 % of a period, then a share ``CREEP_SHARE`` of it
    through :func:`lag` with ``CREEP_TAU`` (creep as in :func:`sample_e`),
    then gets the shared loops' noise and a random offset of +-500 nm.
    """
    m = sample_k_material()
    rng = np.random.default_rng(seed)

    def mk(A):
        lp = loop(m, triangle(-A, A, samples, start=0.0), name=f"sample-k {A:g} V")
        y = lag(lp.y, 0.003)
        y = (1.0 - CREEP_SHARE) * y + CREEP_SHARE * lag(y, CREEP_TAU) + float(rng.uniform(-500, 500))
        return Loop(u=lp.u, y=y + noise(y, rng), name=lp.name)

    return m, [mk(A) for A in (900.0, 1200.0, 1500.0)], [mk(A) for A in (1050.0, 700.0)]
