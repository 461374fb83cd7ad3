"""The error budget of an audited virtual run (docs/method.md, "Audit").

Each scored sample of the metrics (``|e|`` at time ``t``, anchored on the measurement
of ``t_m``) gets one :class:`Cause`, from the ticks in ``(t_m, t]`` whose fate
(:mod:`mmteleop.scenarios.scoring.oracle`) is not MATCH, by priority: a MISMATCH (``oracle
mismatch``), a STALE tick, a discrepancy between a sub-task start and the first
tick of the new window's primary that ran (``sub-task switch transient``), a
REFUSED or LOST tick (``late or refused command``), an UNKNOWN or GUESSED one
(``unknown tick``); a sample without any is ``model mismatch + noise``. The budget
sums ``|e|`` per cause over the scored samples: the contributions add up to the
console's mean ``|E|``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

import numpy as np

from mmteleop.console.agent.book import GhostBasis
from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, FrozenTrace
from mmteleop.scenarios.scoring.oracle import Fate, check_ticks

if TYPE_CHECKING:
    from mmteleop.scenarios.virtual.runner import GhostRecord, VirtualRun

__all__ = ["BudgetRow", "Cause", "ConsoleAudit", "RunAudit", "audit_run"]


class Cause(StrEnum):
    """What a scored sample's error is attributed to (module docstring)."""

    MODEL = "model mismatch + noise"
    UNKNOWN = "unknown tick"
    REFUSED = "late or refused command"
    STALE = "stale shared intent"
    SWITCH = "sub-task switch transient"
    BUG = "oracle mismatch"


_PRIORITY = (Cause.BUG, Cause.STALE, Cause.SWITCH, Cause.REFUSED, Cause.UNKNOWN)
_CAUSE_OF = {
    Fate.MISMATCH: Cause.BUG,
    Fate.STALE: Cause.STALE,
    Fate.REFUSED: Cause.REFUSED,
    Fate.LOST: Cause.REFUSED,
    Fate.UNKNOWN: Cause.UNKNOWN,
    Fate.GUESSED: Cause.UNKNOWN,
}


@dataclass(frozen=True)
class BudgetRow:
    """One cause of one console's error budget.

    Attributes:
        cause: The cause.
        samples: Scored samples attributed to it.
        share: Their fraction of the scored samples.
        mean_abs_mdeg: Mean ``|e|`` over those samples [mdeg] (``None``: no sample).
        contribution_mdeg: Their sum of ``|e|`` over *all* scored samples [mdeg]: the
            rows add up to the console's mean ``|E|``.
        peak_mdeg: Largest ``|e|`` among them [mdeg] (``None``: no sample).
    """

    cause: Cause
    samples: int
    share: float
    mean_abs_mdeg: float | None
    contribution_mdeg: float
    peak_mdeg: float | None


@dataclass(frozen=True)
class ConsoleAudit:
    """The oracle's tick counts and the error budget of one console.

    Attributes:
        console: Console id.
        fates: Ticks per :class:`Fate` over the run (objects it predicted, while it did).
        budget: One row per :class:`Cause`, in the enum's order.
        basis: Share of the scored samples per :class:`~mmteleop.console.agent.book.GhostBasis`.
        e_abs_mdeg: Mean ``|e|`` of the scored samples [mdeg] (the rows' total).
    """

    console: str
    fates: Mapping[Fate, int]
    budget: tuple[BudgetRow, ...]
    basis: Mapping[GhostBasis, float]
    e_abs_mdeg: float | None

    @property
    def mismatches(self) -> int:
        """Ticks the console held before they ran, and another command ran."""
        return int(self.fates.get(Fate.MISMATCH, 0))

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "console": self.console,
            "E_abs_mdeg": self.e_abs_mdeg,
            "fates": {f.value: n for f, n in self.fates.items()},
            "basis": {b.value: s for b, s in self.basis.items()},
            "budget": [
                {
                    "cause": r.cause.value,
                    "samples": r.samples,
                    "share": r.share,
                    "mean_abs_mdeg": r.mean_abs_mdeg,
                    "contribution_mdeg": r.contribution_mdeg,
                    "peak_mdeg": r.peak_mdeg,
                }
                for r in self.budget
            ],
        }

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> ConsoleAudit:
        """Inverse of :meth:`to_json_dict` (:class:`ConfigError` naming what is wrong)."""
        try:
            rows = tuple(
                BudgetRow(
                    Cause(r["cause"]),
                    int(r["samples"]),
                    float(r["share"]),
                    r["mean_abs_mdeg"],
                    float(r["contribution_mdeg"]),
                    r["peak_mdeg"],
                )
                for r in d["budget"]
            )
            fates = {Fate(f): n for f, n in d["fates"].items()}
            basis = {GhostBasis(b): s for b, s in d["basis"].items()}
            return cls(str(d["console"]), fates, rows, basis, d["E_abs_mdeg"])
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"audit entry of console {d.get('console')!r}: {err}") from None


@dataclass(frozen=True)
class LinkFacts:
    """What the links did in a run, so that ``mmteleop explain`` can name loss and
    outages as causes (docs/method.md, "Real links").

    Attributes:
        loss: the largest loss probability of any link used.
        duplicate: the largest duplication probability of any link used.
        copies: the method's ``copies`` (redundant transmission).
        sent: messages sent (copies included).
        lost: messages lost at random.
        dark: messages sent while their link was dark (dropped or held).
        outages: each window with the links it darkened, e.g. ``"[20, 80) hold: c3->g1"``.
    """

    loss: float
    duplicate: float
    copies: int
    sent: int
    lost: int
    dark: int
    outages: tuple[str, ...] = ()

    @classmethod
    def of_run(cls, run: VirtualRun) -> LinkFacts:
        """The facts of a finished run's links."""
        links = run.links.used()
        windows: dict[tuple[float, float, str], list[str]] = {}
        for link in links:
            for o in link.spec.outages:
                windows.setdefault((o.t0_s, o.t1_s, o.mode.value), []).append(link.name)
        return cls(
            loss=max((link.spec.loss for link in links), default=0.0),
            duplicate=max((link.spec.duplicate for link in links), default=0.0),
            copies=run.scenario.copies,
            sent=sum(link.sent for link in links),
            lost=sum(link.lost for link in links),
            dark=sum(link.dark for link in links),
            outages=tuple(
                f"[{t0:g}, {t1:g}) {mode}: {', '.join(sorted(names))}"
                for (t0, t1, mode), names in sorted(windows.items())
            ),
        )

    def lines(self, console: ConsoleAudit) -> list[str]:
        """What the links did, and which of ``console``'s ticks it explains."""
        out = []
        if self.loss > 0 or self.duplicate > 0:
            out.append(
                f"links: up to {self.loss:.1%} loss and {self.duplicate:.1%} duplicates, "
                f"copies {self.copies}: {self.lost} of {self.sent} messages lost"
            )
            n = console.fates.get(Fate.LOST, 0)
            if n and self.lost:
                out.append(
                    f"cause: loss - the {n} lost ticks (counted as 'late or refused command') "
                    "are commands lost on the links"
                    + ("; raise method.copies" if self.copies < 3 else "")
                )
        if self.outages:
            out.append(f"outages: {'; '.join(self.outages)} ({self.dark} messages sent dark)")
            out.append(
                "cause: outage - ticks the console could not know through a dark link count "
                "as 'unknown tick', commands held past their t_e as 'late or refused command'"
            )
        return out

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "loss": self.loss,
            "duplicate": self.duplicate,
            "copies": self.copies,
            "sent": self.sent,
            "lost": self.lost,
            "dark": self.dark,
            "outages": list(self.outages),
        }

    @classmethod
    def from_json_dict(cls, d: Mapping[str, Any]) -> LinkFacts:
        try:
            return cls(
                float(d["loss"]),
                float(d["duplicate"]),
                int(d["copies"]),
                int(d["sent"]),
                int(d["lost"]),
                int(d["dark"]),
                tuple(str(o) for o in d.get("outages", [])),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"audit links entry: {err}") from None


@dataclass(frozen=True)
class RunAudit:
    """The audit of one run: per console, the oracle's counts and the error budget."""

    scenario: str
    seed: int
    duration_s: float
    consoles: tuple[ConsoleAudit, ...]
    links: LinkFacts | None = None

    def console(self, cid: str) -> ConsoleAudit:
        for c in self.consoles:
            if c.console == cid:
                return c
        known = [c.console for c in self.consoles]
        raise ConfigError(f"no audit of console {cid!r}; consoles: {known}")

    def to_json_dict(self) -> dict[str, Any]:
        """The ``audit.json`` document (:mod:`mmteleop.scenarios.scoring.audit_io`)."""
        return {
            "format": "mmteleop.audit",
            "version": 1,
            "scenario": self.scenario,
            "seed": self.seed,
            "duration_s": self.duration_s,
            "consoles": [c.to_json_dict() for c in self.consoles],
            **({"links": self.links.to_json_dict()} if self.links is not None else {}),
        }


def audit_run(run: VirtualRun, trace: FrozenTrace, *, warmup_s: float = 0.0) -> RunAudit:
    """Check a finished audited run (:func:`mmteleop.scenarios.scoring.oracle.check_ticks`) and make
    each console's error budget (module docstring).

    Args:
        run: A :class:`~mmteleop.scenarios.virtual.runner.VirtualRun` made with ``audit=True``, run.
        trace: Its frozen trace (the scored errors).
        warmup_s: As in :func:`~mmteleop.scenarios.scoring.metrics.compute_metrics`.

    Raises:
        ConfigError: The run was not audited.
    """
    check = check_ticks(run)
    period = run.scenario.method.command_period_s
    t_from = (float(trace.t_s[0]) if trace.n_samples else 0.0) + warmup_s
    out = [
        _budget(
            cid,
            trace,
            run.ghost_log[cid],
            check.fates[cid],
            check.switch_spans,
            period,
            t_from,
            check.counts(cid),
        )
        for cid in run.consoles
    ]
    return RunAudit(run.scenario.name, run.seed, run.duration_s, tuple(out), LinkFacts.of_run(run))


class _Discrepancies:
    """Prefix counts of each cause over one object's ticks (O(1) per sample window)."""

    def __init__(self, fates: Mapping[int, Fate], spans: Sequence[tuple[int, int]]) -> None:
        ticks = [k for k, f in fates.items() if f is not Fate.MATCH]
        self.k0 = min(ticks) if ticks else 0
        n = (max(ticks) - self.k0 + 1) if ticks else 0
        code = np.full(n, -1, dtype=np.int64)
        order = list(Cause)
        for k in ticks:
            c = _CAUSE_OF[fates[k]]
            if c not in (Cause.BUG, Cause.STALE) and any(a <= k < b for a, b in spans):
                c = Cause.SWITCH
            code[k - self.k0] = order.index(c)
        self.prefix = {
            c: np.concatenate([[0], np.cumsum(code == order.index(c))]) for c in _PRIORITY
        }
        self.n = n

    def cause(self, k_from: int, k_to: int) -> Cause:
        """The cause of a sample whose window holds ticks ``k_from..k_to``."""
        a = min(max(k_from - self.k0, 0), self.n)
        b = min(max(k_to - self.k0 + 1, 0), self.n)
        if b <= a:
            return Cause.MODEL
        for c in _PRIORITY:
            p = self.prefix[c]
            if p[b] - p[a] > 0:
                return c
        return Cause.MODEL


def _budget(
    cid: str,
    trace: FrozenTrace,
    records: Sequence[GhostRecord],
    fates: Mapping[str, Mapping[int, Fate]],
    spans: Mapping[str, Sequence[tuple[int, int]]],
    period: float,
    t_from: float,
    counts: Counter[Fate],
) -> ConsoleAudit:
    ct = trace.console(cid)
    err = np.asarray(ct.err_abs_rad) * RAD_TO_MDEG
    t_s = np.asarray(trace.t_s)
    by_t = {round(r.t / period): r for r in records}
    disc = {obj: _Discrepancies(f, spans.get(obj, ())) for obj, f in fates.items()}
    causes: list[Cause] = []
    values: list[float] = []
    basis: Counter[GhostBasis] = Counter()
    for i, t in enumerate(t_s):
        e = err[i]
        if not math.isfinite(e) or t < t_from - 1e-9:
            continue
        r = by_t.get(round(t / period))
        cause = Cause.MODEL
        if r is not None and r.t_m is not None and r.obj in disc:
            basis[r.basis] += 1
            k_from = math.floor(r.t_m / period + 1e-9) + 1
            cause = disc[r.obj].cause(k_from, math.floor(t / period + 1e-9))
        causes.append(cause)
        values.append(float(e))
    n = len(values)
    vals = np.asarray(values)
    rows = []
    for cause in Cause:
        sel = np.asarray([c is cause for c in causes], dtype=bool)
        m = int(sel.sum())
        rows.append(
            BudgetRow(
                cause,
                m,
                m / n if n else 0.0,
                float(vals[sel].mean()) if m else None,
                float(vals[sel].sum() / n) if n else 0.0,
                float(vals[sel].max()) if m else None,
            )
        )
    total = sum(basis.values())
    shares = {b: (basis[b] / total if total else 0.0) for b in GhostBasis}
    return ConsoleAudit(
        cid, dict(sorted(counts.items())), tuple(rows), shares, float(vals.mean()) if n else None
    )
