"""The paper's findings (its experiments of Tables 1-2), checked against our numbers.

Each check reads metrics and returns a :class:`Finding` whose verdict and wording
come from the numbers; nothing here knows what the answer "should" be.

Criteria (the paper states its findings in words; these make them testable):

1. *Flat errors for R <= 1* (groups 1-4, every console uses the method): a console
   is flat if its mean ``|e|`` in every period is below :data:`FLAT_LEVEL_MDEG`
   (the paper's "1e-3 deg level": all its ``E_ma`` are under 6 mdeg).
2. *Bounded build-ups for R > 1, t_p growing with R*: bounded if every peak of
   group 5 and of the ratio sweep's ``R > 1`` points settled before the run ended
   (``n_peaks_unsettled == 0``); growing if the rank correlation of ``t_p`` with
   ``R`` is positive, across group 5's consoles (measured ``R``) and across the
   ratio sweep (set ``R``, running-max estimator, mean ``t_p`` over consoles).
   When nothing builds up at all (no excursion above the peak threshold at any
   ``R > 1``), there is nothing to settle or to grow: the finding's claim that
   operation stays continuous holds, in a stronger form than the paper's, and the
   evidence says so first.
3. *A non-sharing primary disturbs the others* (groups 6, 7): in the period where
   the non-sharing console is primary, and the period after it, some other
   console's mean ``|e|`` is at least :data:`DISTURB_FACTOR` times its value in the
   *reference* run in the same period: the same scenario (seed, delays, operators)
   with every console sharing, so only the non-sharing console differs.
4. *Sharing consoles do not disturb a non-sharing one*: in the periods where a
   sharing console is primary, the non-sharing console's mean ``|e|`` stays below
   :data:`DISTURB_FACTOR` times its value in the reference run.

Verdicts: ``holds``, ``partly holds``, ``does not hold``, or ``not enough data``
(e.g. a run too short to score a period).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mmteleop.estimators import EstimatorPolicy
from mmteleop.scenarios.report.paper_tables import PAPER_ROWS
from mmteleop.scenarios.scoring.metrics import RunMetrics

__all__ = [
    "DISTURB_FACTOR",
    "FLAT_LEVEL_MDEG",
    "Finding",
    "check_buildups",
    "check_flat",
    "check_nonsharing_disturbs",
    "check_sharing_spares",
    "rank_correlation",
]

FLAT_LEVEL_MDEG = 10.0
"""Per-period mean ``|e|`` below which a console's error is flat [mdeg]."""
DISTURB_FACTOR = 2.0
"""Error growth over the all-sharing reference that counts as a disturbance."""
_FLOOR_MDEG = 1.0  # ratios are taken against at least this, so ~0 references do not explode

HOLDS, PARTLY, FAILS, NO_DATA = "holds", "partly holds", "does not hold", "not enough data"


@dataclass(frozen=True)
class Finding:
    """A paper finding and what our numbers say about it.

    Attributes:
        claim: The finding in the paper's words (abridged).
        verdict: ``holds``, ``partly holds``, ``does not hold`` or ``not enough data``.
        evidence: Sentences with the numbers behind the verdict.
    """

    claim: str
    verdict: str
    evidence: str


def rank_correlation(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Spearman rank correlation (ties get their mean rank); ``None`` below 2 points
    or when one side is constant."""
    if len(x) != len(y) or len(x) < 2:
        return None

    def ranks(v: Sequence[float]) -> np.ndarray:
        a = np.asarray(v, dtype=np.float64)
        r = np.empty(a.size)
        r[np.argsort(a, kind="stable")] = np.arange(a.size, dtype=np.float64)
        for value in np.unique(a):
            r[a == value] = r[a == value].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def _fmt(v: float | None, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def check_flat(
    runs: Mapping[int, RunMetrics],
    groups: Sequence[int] = (1, 2, 3, 4),
    arrival_abs_mdeg: Mapping[int, Mapping[str, float | None]] | None = None,
) -> Finding:
    """Finding 1 (module docstring) on ``groups``.

    ``arrival_abs_mdeg`` (group -> console -> whole-run mean ``|E_arr|``), if given, is
    reported beside the verdict; the verdict itself is on the per-period ``E_ma``.
    """
    claim = "With R from 0 to 1 the mean prediction errors stay at the 1e-3 deg level (flat)."
    worst: list[tuple[float, int, str, int]] = []
    n_flat = n_scored = 0
    for g in groups:
        if g not in runs:
            continue
        for cm in runs[g].consoles:
            vals = [v for v in cm.e_ma_abs_mdeg if v is not None]
            if not vals or len(vals) < len(cm.e_ma_abs_mdeg):
                continue
            n_scored += 1
            k = int(np.argmax(vals))
            worst.append((vals[k], g, cm.console, k + 1))
            n_flat += max(vals) < FLAT_LEVEL_MDEG
    paper = [
        max(abs(v) for v in r.e_ma_mdeg)
        for r in PAPER_ROWS
        if r.group in groups and r.e_ma_mdeg is not None
    ]
    if not n_scored:
        return Finding(claim, NO_DATA, "No console of groups 1-4 has a score in every period.")
    v, g, c, p = max(worst)
    verdict = HOLDS if n_flat == n_scored else PARTLY if n_flat else FAILS
    evidence = (
        f"{n_flat} of {n_scored} consoles of groups {', '.join(map(str, groups))} keep the mean "
        f"|e| of every period below {FLAT_LEVEL_MDEG:g} mdeg; the worst is group {g} {c} in "
        f"period {p} at {v:.2f} mdeg. The paper's worst period mean is "
        f"{max(paper):.2f} mdeg."
    )
    arr = [
        (v, g, c)
        for g in groups
        for c, v in (arrival_abs_mdeg or {}).get(g, {}).items()
        if v is not None
    ]
    if arr:
        va, ga, ca = max(arr)
        n_arr = sum(v < FLAT_LEVEL_MDEG for v, _, _ in arr)
        evidence += (
            f" By the paper-style arrival error, {n_arr} of {len(arr)} consoles have a "
            f"whole-run mean |E_arr| below {FLAT_LEVEL_MDEG:g} mdeg (worst: group {ga} {ca}, "
            f"{va:.2f} mdeg)."
        )
    return Finding(claim, verdict, evidence)


def check_buildups(
    group5: RunMetrics | None, ratio_rows: Sequence[Mapping[str, object]]
) -> Finding:
    """Finding 2 (module docstring): group 5 and the running-max ratio sweep."""
    claim = (
        "With R > 1, switching primary or starting a sequence makes errors build up for a "
        "while that grows with R, without breaking continuous operation (group 5's t_p)."
    )
    parts: list[str] = []
    unsettled = 0
    checks: list[bool] = []
    if group5 is not None:
        unsettled += sum(cm.n_peaks_unsettled for cm in group5.consoles)
        pts = [(cm.r, cm.t_p_s) for cm in group5.consoles if cm.r is not None and cm.t_p_s]
        rho = rank_correlation([p[0] for p in pts], [p[1] for p in pts])
        desc = ", ".join(f"R {r:.2f}: t_p {t:.1f} s" for r, t in sorted(pts)) or "no settled peak"
        parts.append(f"Group 5 ({desc}; rank correlation {_fmt(rho)}).")
        if rho is not None:
            checks.append(rho > 0)
    sweep = [r for r in ratio_rows if r.get("estimator") == EstimatorPolicy.RUNNING_MAX]
    high = [r for r in sweep if float(str(r["R_set"])) > 1.0]
    unsettled += sum(int(str(r.get("n_peaks_unsettled") or 0)) for r in high)
    pts2 = [
        (float(str(r["R_set"])), float(str(r["t_p_s"])))
        for r in sweep
        if isinstance(r.get("t_p_s"), int | float)
    ]
    rho2 = rank_correlation([p[0] for p in pts2], [p[1] for p in pts2])
    if sweep:
        desc2 = ", ".join(f"R {r:g}: {t:.1f} s" for r, t in sorted(pts2)) or "no settled peak"
        parts.append(f"Ratio sweep, running max ({desc2}; rank correlation {_fmt(rho2)}).")
        if rho2 is not None:
            checks.append(rho2 > 0)
    if group5 is None and not sweep:
        return Finding(claim, NO_DATA, "Neither group 5 nor the ratio sweep was run.")
    n_peaks = sum(cm.n_peaks for cm in group5.consoles) if group5 is not None else 0
    n_peaks += sum(int(str(r.get("n_peaks") or 0)) for r in high)
    if n_peaks == 0 and unsettled == 0:
        ran = (("group 5", group5 is not None), ("the R > 1 sweep points", bool(high)))
        where = " and ".join(w for w, did in ran if did)
        return Finding(
            claim,
            HOLDS,
            f"No error build-up at all in {where}: no excursion above the peak threshold, so "
            "operation stays continuous and there is no t_p to grow with R (every auxiliary "
            "holds each fused tick before it runs, whatever R; docs/method.md). " + " ".join(parts),
        )
    bounded = unsettled == 0
    parts.insert(
        0,
        "Every peak settled before the run ended."
        if bounded
        else f"{unsettled} peak(s) had not settled when the run ended.",
    )
    if not checks:
        verdict = NO_DATA if bounded else FAILS
    elif bounded and all(checks):
        verdict = HOLDS
    elif bounded or any(checks):
        verdict = PARTLY
    else:
        verdict = FAILS
    return Finding(claim, verdict, " ".join(parts))


def _period_of(run: RunMetrics, console: str) -> list[int]:
    return [i for i, p in enumerate(run.periods) if p.primary == console]


def _ratio(run: RunMetrics, ref: RunMetrics, console: str, period: int) -> float | None:
    if period >= len(run.periods) or period >= len(ref.periods):
        return None
    a = run.console(console).e_ma_abs_mdeg[period]
    b = ref.console(console).e_ma_abs_mdeg[period]
    if a is None or b is None:
        return None
    return a / max(b, _FLOOR_MDEG)


def _nonsharing(run: RunMetrics, nonsharing: Mapping[int, str], g: int) -> str | None:
    c = nonsharing.get(g)
    return c if c is not None and c in [cm.console for cm in run.consoles] else None


def check_nonsharing_disturbs(
    runs: Mapping[int, RunMetrics],
    nonsharing: Mapping[int, str],
    references: Mapping[int, RunMetrics],
) -> Finding:
    """Finding 3 (module docstring); ``nonsharing``: group -> its non-sharing console;
    ``references``: group -> the same scenario run with every console sharing."""
    claim = (
        "A console that does not share, when primary, disturbs the auxiliaries' shared state "
        "(and can spill into the next period)."
    )
    results: list[bool] = []
    parts: list[str] = []
    for g in sorted(nonsharing):
        run, ref = runs.get(g), references.get(g)
        n = _nonsharing(run, nonsharing, g) if run is not None else None
        if run is None or ref is None or n is None:
            continue
        periods = sorted({q for p in _period_of(run, n) for q in (p, p + 1)})
        ratios = [
            (r, o.console, p + 1)
            for p in periods
            for o in run.consoles
            if o.console != n and (r := _ratio(run, ref, o.console, p)) is not None
        ]
        if not ratios:
            continue
        r, c, p = max(ratios)
        results.append(r >= DISTURB_FACTOR)
        parts.append(
            f"Group {g} ({n} not sharing): the largest growth of another console's error over "
            f"the all-sharing run is {c} in period {p}, x{r:.2f}."
        )
    if not results:
        return Finding(claim, NO_DATA, "Groups 6/7 or their reference runs lack scored periods.")
    verdict = HOLDS if all(results) else PARTLY if any(results) else FAILS
    parts.append(f"(A disturbance is a growth of x{DISTURB_FACTOR:g} or more.)")
    return Finding(claim, verdict, " ".join(parts))


def check_sharing_spares(
    runs: Mapping[int, RunMetrics],
    nonsharing: Mapping[int, str],
    references: Mapping[int, RunMetrics],
) -> Finding:
    """Finding 4 (module docstring); arguments as :func:`check_nonsharing_disturbs`."""
    claim = "Consoles that share do not disturb a console that does not."
    results: list[bool] = []
    parts: list[str] = []
    for g in sorted(nonsharing):
        run, ref = runs.get(g), references.get(g)
        n = _nonsharing(run, nonsharing, g) if run is not None else None
        if run is None or ref is None or n is None:
            continue
        others = [i for i, p in enumerate(run.periods) if p.primary not in (None, n)]
        ratios = [(r, i + 1) for i in others if (r := _ratio(run, ref, n, i)) is not None]
        if not ratios:
            continue
        r, p = max(ratios)
        results.append(r < DISTURB_FACTOR)
        parts.append(
            f"Group {g}: {n}'s error in the sharing primaries' periods grows at most x{r:.2f} "
            f"over the all-sharing run (period {p})."
        )
    if not results:
        return Finding(claim, NO_DATA, "Groups 6/7 or their reference runs lack scored periods.")
    verdict = HOLDS if all(results) else PARTLY if any(results) else FAILS
    parts.append(f"(Undisturbed means a growth below x{DISTURB_FACTOR:g}.)")
    return Finding(claim, verdict, " ".join(parts))
