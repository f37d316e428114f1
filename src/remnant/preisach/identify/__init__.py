"""Preisach weights from measured periodic hysteresis loops (issues 7 and 16).

The Preisach output is linear in the weights: ``y(t) = sum_ij mu[i, j] *
phi_ij(t) + c_loop``, where ``phi_ij(t)`` in ``[-1, 1]`` is the state of cell
``(i, j)`` after the input history up to sample ``t``. Stacking ``phi`` over
the samples of every loop gives a design matrix ``X``; the weights solve a
regularised (or constrained) linear least-squares problem.

The package, by seam:

* :mod:`.loops` -- loop files and checks (:class:`Loop`, :func:`load_loop`);
* :mod:`.design` -- the grid and the design matrices (:func:`design_matrix`);
* :mod:`.solvers` -- merged systems, offsets, density priors, constrained fits;
* :mod:`.cv` -- the fold rule and cross-validated scores;
* :mod:`.api` -- :func:`identify`, :func:`predict`, :func:`validate`,
  :func:`cross_validate` and the result classes;
* :mod:`.report` -- the text and figure of ``remnant identify``.

Loop files
----------
CSV, ``#`` comment lines first, then a header ``voltage_V,displacement_nm``
and one sample per line: exactly one period of a periodic input (the sample
after the last one is the first one again). The displacement zero is
arbitrary, so every loop gets its own, unpenalised output offset ``c_loop``
(``offsets="shared"`` fits one offset for all loops instead).

Initial state
-------------
The state before a measured period is unknown. Each loop's input is applied
twice from negative saturation and the design is taken from the second
period. For a periodic input this is the periodic steady state exactly: the
first period wipes out every relay whose thresholds lie inside the loop's
input range, and the relays it cannot reach stay constant over the second
period; their contribution is a constant that the loop's offset absorbs.

Design matrix (``design=``)
---------------------------
``"cell"`` (default): the engine's own measure (off-diagonal cells spread
their weight uniformly, diagonal cells hold it on ``alpha = beta``), exact at
every input, so the fitted output equals :meth:`ActuatorBank.apply` of the
identified material. ``"relay"``: one relay per cell at the cell centres, as
in the Groningen group's code; it equals the engine only at node inputs.

Identical rows are merged (weights = multiplicities) and, for the ridge,
least-squares and constrained fits, identical columns too (their weights can
only be identified through their sum; the solution is spread equally over
the group). A weight is *identifiable* when its column is alone in its group
and outside the null space of the merged design.

The default method ``"auto"`` and its rules (issue 16)
------------------------------------------------------
These rules were written down before any result of the method was looked
at, and were kept fixed while it was evaluated (README, "Identification").
Every setting comes from the training loops alone:

1. **Grid** (``grid=None``): ``[min u, max u]`` over the training loops,
   ``levels = 64`` cells per axis unless given. Nothing is assumed about the
   sign, symmetry or size of the voltages. (``grid="symmetric"`` is the
   earlier ``+-max|u|`` rounded up to two significant digits.)
2. **Units**: the fit is made in dimensionless units: input
   ``s = (u - centre) / half-width`` of the grid (so ``s`` in ``[-1, 1]``),
   output divided by the largest training-loop span ``S``. Each loop has the
   total weight 1 in the misfit (each of its ``T_k`` samples ``1 / T_k``), so
   the objective is ``sum_k mean_t (r_kt / S)^2 + lam * P(mu / S)``: a
   ``lam`` means the same at any voltage range, displacement scale, sampling
   rate and number of levels (the priors are continuum integrals).
3. **Candidates**: a density prior ``P`` from ``PRIORS``: ``grad`` (the
   squared gradient of the density), ``curv`` (its squared second
   derivatives) and ``ridge`` (the squared density), each with the same
   order on the diagonal's line density (see :func:`.solvers.penalty`);
   ``lam`` in ``AUTO_LAMS`` (quarter decades ``1e-12 .. 1``). All on the
   engine's cells, with one free offset per loop. (Round 4 also had the
   authors' ridge on relays, ``BASELINE``, as a candidate; ``rules="round4"``.)
   **Round 6** (``rules="round6"``) adds two priors on the Everett function
   ``E`` itself (``E_PRIORS``), on its node table ``E = C mu`` (``C`` the fixed
   cumulative sum of :func:`remnant.preisach.material.everett_table`, the
   diagonal nodes ``E = 0``), in the units of rule 2 (``E`` in loop spans,
   ``alpha, beta`` in half-ranges): ``egrad`` = ``int |grad E|^2`` (first
   differences) and ``ecurv`` = ``int (E_aa^2 + 2 E_ab^2 + E_bb^2)`` (second
   differences, thin-plate), each over the triangle ``beta <= alpha`` with
   every stencil's nodes inside the closed triangle (so the known zero
   diagonal enters), plus ``SMOOTH_RIDGE`` times the ridge prior. Their
   ``lam`` grid is ``E_LAMS``: quarter decades ``1e-12 .. 1e2``. Everything
   else (rules 1, 2, 4-7, the blend) as round 5.
4. **Folds** (:func:`.cv.loop_folds`, round 4): with two or more loops,
   leave one loop out over the loops whose input range lies inside the range
   of the others (within 1 % of the whole range): both the loops between two
   others and a loop smaller than all others, the two uses the material is
   validated for (rule 7 uses the same folds). If there is none, every loop
   in turn; with one loop, every quarter period in turn. (Rounds 2-3 used the
   loops *between* two others only, ``ROUNDS``.)
5. **Score**: the held-out loop's offset is its least-squares one; the score
   of a candidate is the mean over folds of ``(RMS / span)^2`` of the
   held-out loop (or quarter). For the spread of a score, every held-out
   loop is cut into ``SCORE_BLOCKS = 8`` contiguous blocks of equal length
   (eighths of a period; a held-out quarter into 2), each block giving
   ``mean_block (r - mean_loop r)^2 / span^2``; the score is the mean of
   these block errors over all folds and blocks. *Lowest score* (every
   round, since 2026-12-22): scores within ``TIE_RTOL = 1e-4`` (relative)
   of the lowest are a tie, which goes to the largest ``lam``
   (:func:`.cv.lowest`); a plain argmin was decided by rounding on flat
   stretches of the score curve (README, "Ties").
6. **Choice** (round 5): the (prior, lam) with the lowest score is the
   prior fit ``A``. The second fit ``R`` is the authors' ridge on the
   engine's cells (``method="ridge"``, ``lam = BASELINE_LAM = 0.1`` with
   weights and residuals in nm, every sample weighing 1, one offset per loop,
   the rule-1 grid). The material is the blend ``t * mu_A + (1 - t) * mu_R``
   with ``t`` in ``BLENDS = 0, 0.1, .., 1``: the ``t`` with the lowest score
   on the same folds (each fold fits ``A`` and ``R`` on its training loops;
   ties go to the larger ``t``). With one loop (quarter folds) ``t = 1``.
   Then ``A`` and ``R`` are fitted on all training loops and blended (each
   loop's offset its least-squares one); ``result.blend`` is ``t``. A
   ``lam`` at an end of ``AUTO_LAMS`` is reported in ``result.notes``.
   **Round 7** (the default, ``DEFAULT_RULES``; the candidates of round 6): every prior
   takes its lowest-score ``lam``; these five fits and ``R`` are the members
   of a *stack*. On each selection fold every member is fitted on the
   fold's training loops and predicts the held-out loop; the shares
   ``a_m >= 0``, ``sum a_m = 1`` minimise the sum over folds of
   ``mean_t (r - mean r)^2 / span^2`` of the stacked prediction (each fold
   weighing 1; shares below ``STACK_MIN`` dropped). The material is
   ``sum_m a_m mu_m``, each member fitted on all training loops;
   ``result.stack`` holds ``member -> (lam, a)``; ``prior`` and ``lam`` are
   the lowest-score prior's. With one loop the lowest-score prior alone.
   **Round 8** (``rules="round8"``, not adopted): as round 7, but only the members within
   one standard error of the best member enter the stack: from the same fold
   predictions each member has its rule-5 block errors ``e_b``; member ``m``
   enters when ``mean(d) <= sd(d) / sqrt(N)`` for ``d_b = e_b(m) - e_b(best)``
   over the ``N`` blocks of all folds (the best, lowest mean, always enters).
   **Round 9** (``rules="round9"``, not adopted): as round 8 with *two*
   standard errors, ``mean(d) <= 2 sd(d) / sqrt(N)``.
   **Round 10** (``rules="round10"``, not adopted): as round 7, but fold ``k`` weighs
   ``1 / min_m e_km`` (``e_km`` the same error of member ``m`` alone on that
   fold), so the shares minimise ``sum_k e_k(a) / min_m e_km``.
   (Round 4: the lowest score among the priors and the authors' ridge on
   relays, no blend. Round 3: the one-standard-error rule -- from the best
   (prior, lam), walk up ``AUTO_LAMS`` within that prior while each step's
   score exceeds the best's by at most one standard error of the paired
   block differences ``d_b = e_b(lam) - e_b(best)``, ``sd(d) / sqrt(N)``.)
7. **Uncertainty** (:func:`validate`): leave one loop out over the loops
   inside the range of the others (every loop if there is none; quarter
   periods for one loop), *nested*: in each fold the whole procedure (rules
   1-6) runs on the fold's training loops only and predicts the held-out
   loop; the result carries every fold's RMS (nm and % of span), their mean,
   sample standard deviation and range.

Revisions (recorded in the README). (1) The first version of rule 4
(commit 4909df7) used the loops inside the others' range for the choice as
well. Its evaluation showed why that is wrong for nested loops: the smallest
loop lies inside the others' range, but predicting it asks for reversal
curves *beyond* the measured ones (towards the diagonal), not between them,
and that fold favoured the ``ridge`` prior and weak weights that then
interpolated worse. Rule 4 now mirrors the interpolation task; it was
re-evaluated on new seeds and on a third synthetic sample made after the
change (README). (2) Round 3 (issue 16, second pass): rule 6 takes the
one-standard-error rule instead of the lowest score, and rule 5 defines the
block errors it needs. Reason, from the rounds-1-2 results only (no new
result was looked at): the choice rests on one fold with three loops and
the lowest score over 49 lams x 3 priors is a noisy pick that leans to weak
priors, which fit the noise of the measured curves and extrapolate poorly
next to the diagonal (the Everett errors and the held-out second sample of
the issue). These rules were fixed before evaluation: round 3 is scored on
new seeds (10-14) and on a fourth synthetic sample (D, made with the rules,
before any result of them) with a rate effect the Preisach model cannot
represent (commit b69984c). (3) Round 4, after the round-3 evaluation
(README): the one-standard-error rule did worse than the lowest score on
the shared loops (both folds) and on paper(), and sample D showed the real
weakness of rounds 2-3: a held-out loop *smaller* than every training loop
(D at 130 V: 8-14 % of span against the authors' ridge's 4-5 %; the
shared 1300 V fold is the same case). Rounds 2-3 never selected for that
use. So rule 4 selects on all loops inside the others' range (the folds of
rule 7), rule 6 goes back to the lowest score, and rule 3 adds the authors'
ridge as a candidate. These rules were fixed before round 4 was run; it is
scored on new seeds (15-19) and on a fifth synthetic sample (E) made after
this revision, before any result of it (commit 556582f). (4) Round 5,
after the round-4 evaluation (README): choosing between the priors and the
authors' ridge was all or nothing, and when the ridge won on the fold of
the smallest loop it predicted the loops between two others worse (butterfly,
C); on D the priors still lost the smaller loop to it (7.4 against 4.4 %)
while winning the between loop (1.0 against 1.7 %). A blend ``t`` chosen by
the same folds can keep both; the ridge goes on the engine's cells, so the
blend is one engine-exact material. These rules, a sixth synthetic sample
(F) and the criterion for making round 5 the default were fixed before
round 5 was run (README); it is scored on seeds 20-24.
(5) Round 6, after the round-5 evaluation (README): the loops smaller than
every training loop (D at 130 V) and the between-loop interpolation in
general. A periodic loop ``(m, M)`` measures ``E`` on two lines
(``y(u) - y(m) = 2 E(u, m)`` ascending, ``y(M) - y(u) = 2 E(M, u)``
descending), and ``E = 0`` on the diagonal, so such a loop asks for ``E``
*between* lines where it is measured; the density priors (``grad``: third
derivatives of ``E``) interpolate like a high-order polynomial, a prior on
``E`` itself far more conservatively. Round 6 adds the ``egrad`` and
``ecurv`` candidates (rule 3). These rules, a seventh synthetic sample (G)
and the adoption criterion were fixed before round 6 was run (README); it
is scored on seeds 25-29. It did not meet the criterion: it had the lower mean on 1 of
the 9 synthetic cases (D), and it equalled round 5 elsewhere (the density priors won
the inner folds). So round 5 stays the default.
(6) Round 7, after the round-6 evaluation (README): the failures that are
left are high-variance picks. One (prior, lam) out of about 200 candidates
is chosen by two or three folds, and a weak one can win by chance (D, seed
24: ``curv`` at lam 3e-11, 15 % of span on the 130 V loop; D ranges 1.2 ..
15 %). The E priors predicted D's smaller loop well in the seeds where they
won the inner folds, and never won elsewhere. Stacking (Breiman 1996) keeps
every prior family's best fit and the authors' ridge, and lets the same
folds weigh them: an average of diverse fits has a lower variance than the
pick of one, and a member that is good on the fold of the smallest loop
keeps a share without being all or nothing. The round-5 blend is the
two-member case of it. These rules, an eighth synthetic sample (H) and the
adoption criterion were fixed before round 7 was run (README); it is
scored on seeds 30-34. It met the criterion (a lower mean than round 5 on 8
of the 10 synthetic cases, and 2.13 against 2.18 % over the shared inside
folds; 1.94 % after the tie fix of rule 5), so it is the default. It is much worse on paper() (5.47 against
3.64 %): there the stack gives shares to members that score badly alone and
cancel each other's errors on the inner folds only (README).
(7) Round 8, after the round-7 evaluation (README): on paper() round 7 gave
0.36-0.40 of the material to ``egrad``, the member with the worst held-out
error of its own, because on the two inner folds its errors cancel the
others'; outside those folds they do not. Stacking on two or three folds can
overfit so. Round 8 keeps stacking as a variance reduction among fits the
folds cannot tell apart, and keeps a member the folds do tell worse out of
the mix: only members within one standard error (of the paired block
differences) of the best member enter. These rules, a ninth synthetic sample
(I: biased minor loops that are not nested) and the adoption criterion were
fixed before round 8 was run (README); it is scored on seeds 35-39. It
did not meet the criterion: a lower mean than round 7 on 4 of the 11
synthetic cases (paper(): 3.73 against 5.48 %; B, C, and I by a hair),
though 2.05 against 2.13 % over the shared inside folds (round 7: 1.94 %
after the tie fix). So round 7 stays the default and round 8 is kept as
``rules="round8"``.
(8) Ties, a numerical fix for every round (README, "Ties"): on a flat
stretch of a prior's score curve a plain argmin chose ``lam`` by rounding,
and fits along such a stretch can differ by orders of magnitude off the
scored loops (the shared 1400 V fold: 1.76 or 39.9 % from run to run). Ties
within ``TIE_RTOL`` now go to the largest ``lam``. Re-scored on seeds 30-39,
no synthetic case changed; the shared 1400 V fold of round 7 is 1.39 %.
(9) Round 9, after round 8 and the tie fix: round 7's full stack admits a
member the folds tell clearly worse (paper()), round 8's one-SE filter
keeps out members that help a little; round 9 admits the members within two
standard errors of the best. These rules, a tenth synthetic sample (J: thin,
mostly reversible loops) and the adoption criterion were fixed before
round 9 was run (README); it is scored on seeds 40-44. It did not meet the
criterion: a lower mean than round 7 on 2 of the 12 synthetic cases, and on
paper() it is round 7 to the last digit (the member that spoils it is within
two standard errors). So round 7 stays the default and round 9 is kept as
``rules="round9"``.
(10) Round 10, after round 9: rule 6 sums the folds' squared errors, so a
fold that every member predicts badly (on paper() the one holding out the
smallest training loop, 10-14 % of span against 2.5-9 %) sets the shares
alone, and they go where the members' errors there cancel. Round 10 weighs
each fold against its best single member. These rules, an eleventh sample
(K: symmetric loops whose hysteresis grows steeply with the amplitude) and
the adoption criterion were fixed before round 10 was run (README); it is
scored on seeds 45-49. It did not meet the criterion: it mends paper()
(3.50 against round 7's 5.27 % and the baseline's 3.65), but is worse on K's
loop smaller than all (5.61 against 4.50 %) and on C (by 0.052 % of span).
So round 7 stays the default and round 10 is kept as ``rules="round10"``.

Other methods
-------------
``"smooth"``
    The earlier default (issue 7), kept for reproducibility: the ``grad``
    prior in dimensional units (nm, V) and ``lam`` by leave-one-loop-out over
    *all* loops with the geometric mean of the per-fold optima over
    ``SMOOTH_GRID`` (that rule was settled with a held-out loop in view).
``"ridge"``
    ``min |y - X mu - c|^2 + lam |mu|^2`` (``lam`` default 0.1): the
    Groningen group's method (with ``design="relay"``).
``"lstsq"``
    Plain minimum-norm least squares.
``"nnls"``
    ``mu >= 0`` (``scipy.optimize.nnls``), for classical materials.
``"bounded"``
    ``lo <= mu <= hi`` by ``scipy.optimize.lsq_linear``; ``bounds=None`` uses
    ``|mu| <= span / 2``.
"""

from .api import (
    AUTO_LAMS,
    BASELINE,
    CELL_RIDGE,
    DEFAULT_RULES,
    E_LAMS,
    METHODS,
    RIDGE_GRID,
    ROUNDS,
    SCORE_BLOCKS,
    SMOOTH_GRID,
    SMOOTH_LAM,
    IdentificationResult,
    LoopFit,
    cross_validate,
    identify,
    predict,
    validate,
)
from .cv import inside_folds, loop_folds
from .design import DESIGNS, design_matrix
from .loops import COLUMNS, MIN_SAMPLES, Loop, load_loop
from .solvers import E_PRIORS, PRIORS, SMOOTH_RIDGE, everett_operator, penalty

__all__ = [
    "Loop",
    "LoopFit",
    "IdentificationResult",
    "load_loop",
    "design_matrix",
    "identify",
    "predict",
    "validate",
    "cross_validate",
    "inside_folds",
    "loop_folds",
    "penalty",
    "everett_operator",
    "METHODS",
    "DESIGNS",
    "PRIORS",
    "E_PRIORS",
    "E_LAMS",
    "COLUMNS",
    "MIN_SAMPLES",
    "AUTO_LAMS",
    "RIDGE_GRID",
    "SCORE_BLOCKS",
    "ROUNDS",
    "BASELINE",
    "CELL_RIDGE",
    "DEFAULT_RULES",
    "SMOOTH_LAM",
    "SMOOTH_GRID",
    "SMOOTH_RIDGE",
]
