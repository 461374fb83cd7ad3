"""What a reproduction report runs (:class:`ReportConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from mmteleop.errors import ConfigError

__all__ = ["ReportConfig"]


@dataclass(frozen=True)
class ReportConfig:
    """What the report runs.

    Attributes:
        paper_duration_s: Length of the paper runs [s]; ``None``: the files' 700 s.
        sweep_duration_s: Length of every sweep run [s].
        ratios: Delay ratios of the ratio sweep.
        team_sizes: ``(consoles, arms)`` of the team sweep.
        route_ratios: Delay ratios (> 1) of the routing sweep.
        mode: ``"full"``, ``"quick"`` or ``"custom"`` (printed in the report).
        plants: Also run every paper group with its arm in MuJoCo, beside the Pinocchio
            plant, at the paper runs' duration (:mod:`mmteleop.scenarios.report.report_plants`).
        real_links: Also run the section "Real links" (a loss sweep on the default
            scenario and groups 1-5, and three 60 s outages on group 4,
            :mod:`mmteleop.scenarios.report.report_real_links`).
        real_links_duration_s: Length of each of its runs [s].
        real_links_losses: Loss probabilities of its sweep (on every link).
        real_links_duplicates: Duplication probabilities of its sweep (each with
            every loss).
    """

    paper_duration_s: float | None = None
    sweep_duration_s: float = 300.0
    ratios: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0)
    team_sizes: tuple[tuple[int, int], ...] = ((3, 1), (6, 1), (6, 2), (12, 2), (12, 4), (24, 4))
    route_ratios: tuple[float, ...] = (1.25, 2.0)
    mode: str = "full"
    plants: bool = True
    real_links: bool = False
    real_links_duration_s: float = 300.0
    real_links_losses: tuple[float, ...] = (0.0, 0.01, 0.03, 0.05, 0.10, 0.20)
    real_links_duplicates: tuple[float, ...] = (0.01, 0.02)

    def __post_init__(self) -> None:
        for name in ("paper_duration_s", "sweep_duration_s", "real_links_duration_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")

    @classmethod
    def full(cls) -> ReportConfig:
        """The paper's 700 s runs and 300 s sweeps (about 15 min on 2 cores), and the
        section "Real links" (150 runs of 300 s more: 6 scenarios x 12 loss points x
        2, plus each one's ideal run, and 3 outage runs)."""
        return cls(real_links=True)

    @classmethod
    def quick(cls) -> ReportConfig:
        """120 s paper runs and sweeps with few points (a couple of minutes on 2 cores);
        "Real links" at 5 % and 10 % loss with 2 % duplicates only (33 runs)."""
        return cls(
            paper_duration_s=120.0,
            sweep_duration_s=120.0,
            ratios=(0.0, 1.0, 2.0),
            team_sizes=((3, 1), (6, 2), (12, 3)),
            route_ratios=(1.5,),
            mode="quick",
            real_links=True,
            real_links_duration_s=120.0,
            real_links_losses=(0.05, 0.10),
            real_links_duplicates=(0.02,),
        )

    def with_durations(
        self, paper_s: float | None = None, sweep_s: float | None = None
    ) -> ReportConfig:
        """A copy with the durations that are given replaced (``sweep_s`` is also the
        length of the loss sweep's runs, "Real links")."""
        return replace(
            self,
            paper_duration_s=self.paper_duration_s if paper_s is None else paper_s,
            sweep_duration_s=self.sweep_duration_s if sweep_s is None else sweep_s,
            real_links_duration_s=self.real_links_duration_s if sweep_s is None else sweep_s,
        )
