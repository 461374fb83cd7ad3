"""The tables of a scenario file: ``[[objects]]``, ``[[consoles]]``, ``[method]`` and
``[[subtasks]]`` (``[links]`` is :mod:`mmteleop.scenarios.schema.config_links`).

Each is a frozen pydantic model that checks its own keys; the rules across tables
(unique ids, known parties, sub-tasks that can be grouped) are
:class:`mmteleop.scenarios.schema.config.Scenario`'s.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BeforeValidator,
    Field,
    StrictBool,
    StrictInt,
    field_validator,
    model_validator,
)

from mmteleop.estimators import EstimatorPolicy
from mmteleop.messages import Assignment
from mmteleop.method import ArbiterMode, ShareRoute, ThresholdRule
from mmteleop.robot_model.arms import available_arms
from mmteleop.robot_model.controller import Gains
from mmteleop.robot_model.dynamics import Mismatch
from mmteleop.robot_model.plant import PlantConfig, PlantEngine
from mmteleop.scenarios.schema.config_links import (
    NUMBER_TABLE,
    ConfigModel,
    Float,
    KeyPathError,
    NonNegative,
    PartyName,
    Positive,
    strict_table,
)

__all__ = [
    "Behaviour",
    "ConsoleConfig",
    "MethodConfig",
    "ObjectConfig",
    "SubtaskConfig",
]


class Behaviour(StrEnum):
    """Scripted operator behaviours a console can run."""

    WAYPOINTS = "waypoints"
    """Move through seeded joint-space waypoints, one command sequence per start."""
    SINUSOID = "sinusoid"
    """Sinusoidal joint motion around home."""
    RANDOM = "random"
    """Seeded random joint targets."""
    IDLE = "idle"
    """Send nothing (an observer, or a human at a live console)."""


def _mismatch_or_none(value: object) -> object:
    if value == "none":
        return Mismatch.none()
    if isinstance(value, str):
        raise ValueError("must be a table of mismatch fields or the string 'none'")
    return value


class ObjectConfig(ConfigModel):
    """One ``[[objects]]`` entry: a simulated arm."""

    id: PartyName
    arm: str
    """Arm name, one of :func:`mmteleop.robot_model.arms.available_arms`."""
    gravity: StrictBool = True
    """False for a space manipulator (the paper's arm)."""
    noise_q: NonNegative = PlantConfig.noise_q
    """Std of measured joint angles [rad]."""
    noise_dq: NonNegative = PlantConfig.noise_dq
    """Std of measured joint velocities [rad/s]."""
    mismatch: Annotated[Mismatch, strict_table(Mismatch), BeforeValidator(_mismatch_or_none)] = (
        Mismatch()
    )
    """Plant/model mismatch: fields of :class:`~mmteleop.robot_model.dynamics.Mismatch`, or
    "none"."""
    controller: Annotated[Gains, strict_table(Gains)] = Gains()
    """Joint controller gains: fields of :class:`~mmteleop.robot_model.controller.Gains`."""
    plant: PlantEngine = PlantEngine.PINOCCHIO
    """What integrates the arm at its remote site: ``"pinocchio"`` (default) or
    ``"mujoco"`` (the URDF compiled into MuJoCo; README "Plant engines")."""

    @field_validator("arm")
    @classmethod
    def _known_arm(cls, arm: str) -> str:
        if arm not in available_arms():
            raise ValueError(f"unknown arm; available arms: {', '.join(available_arms())}")
        return arm


class ConsoleConfig(ConfigModel):
    """One ``[[consoles]]`` entry: an operator's console."""

    id: PartyName
    uses_method: StrictBool = True
    """False: a Type 2 console that does not share (the paper's Table 2)."""
    weight: NonNegative = 1.0
    """Fusion weight (Eq. 24)."""
    behaviour: Behaviour = Behaviour.WAYPOINTS
    behaviour_seed: Annotated[StrictInt, Field(ge=0)] | None = None
    """Seed of the behaviour; derived from the scenario seed if not given."""
    behaviour_params: Annotated[dict[str, int | float | list[float]], NUMBER_TABLE] = Field(
        default_factory=dict
    )
    """Free-form behaviour settings, e.g. ``{offset_rad = 0.01}``."""


def _check_kp(value: object) -> object:
    if value == "auto":
        return value
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 1:
        raise ValueError("must be a number > 1 or the string 'auto' (Eq. 22)")
    if not np.isfinite(value):
        raise ValueError("must be finite")
    return float(value)


LOSSY_COPIES = 3
"""Copies of each critical message that ``copies = "auto"`` sends on imperfect links:
three ride out 5 % loss with every tick executed as commanded (docs/method.md, "Real
links")."""


class MethodConfig(ConfigModel):
    """The ``[method]`` table: the method's settings (docs/method.md)."""

    k_p: Annotated[float | Literal["auto"], BeforeValidator(_check_kp)] = 2.0
    """Threshold factor of Eq. 21, > 1, or ``"auto"`` (chosen inside Eq. 22's bounds)."""
    estimator: EstimatorPolicy = EstimatorPolicy.RUNNING_MAX
    window_s: Positive = 30.0
    """Window of ``sliding_window_max`` [s]."""
    arbiter: ArbiterMode = ArbiterMode.NODE
    command_period_s: Positive = 0.05
    sample_period_s: Positive = 0.05
    """State downlink period [s]."""
    probe_period_s: Positive = 1.0
    lease_s: Positive = 10.0
    chunk_s: Positive = 1.0
    """Commands are sent in chunks of this length [s]."""
    primary_processing_s: NonNegative = 0.01
    """``dt_p`` of Eq. 23 [s]."""
    share_route: ShareRoute = ShareRoute.NODE
    threshold: ThresholdRule = ThresholdRule.MARGIN
    """How ``tau_T`` is chosen: ``"margin"`` (default: never below an honest bound of
    the uplink delay) or ``"paper"`` (Eq. 21 alone); see docs/method.md."""
    copies: Annotated[StrictInt, Field(ge=1, le=10)] | Literal["auto"] = "auto"
    """Every critical message (commands, requests, answers, permissions, tables,
    refusals, reports) is sent this many times; 3 rides out 5 % loss. ``"auto"``
    (default): :data:`LOSSY_COPIES` when any link of the scenario loses, duplicates or
    goes dark, else 1 (``Scenario.copies``; docs/method.md, "Real links")."""

    @model_validator(mode="after")
    def _periods(self) -> MethodConfig:
        ticks = self.command_period_s / PlantConfig.dt
        if abs(ticks - round(ticks)) > 1e-6:
            raise KeyPathError(
                ["command_period_s"],
                f"must be a multiple of the plant step ({PlantConfig.dt} s)",
                self.command_period_s,
            )
        if self.chunk_s < self.command_period_s:
            raise KeyPathError(
                ["chunk_s"], f"must be >= command_period_s ({self.command_period_s})", self.chunk_s
            )
        return self


class SubtaskConfig(ConfigModel):
    """One ``[[subtasks]]`` entry: window ``[t_start, t_end)`` and assignment."""

    t_start: NonNegative
    t_end: Float
    needs: Annotated[dict[PartyName, list[PartyName]], Field(min_length=1)]
    """Console id -> ids of the objects it must operate."""
    primaries: dict[PartyName, PartyName] = Field(default_factory=dict)
    """Object id -> its primary console."""
    sequence_starts: list[Float] | None = None
    """Times new command sequences start; default ``[t_start]``."""

    @model_validator(mode="after")
    def _window(self) -> SubtaskConfig:
        if self.t_end <= self.t_start:
            raise KeyPathError(["t_end"], f"must be after t_start ({self.t_start})", self.t_end)
        starts = self.sequence_starts or []
        for i, t in enumerate(starts):
            if not self.t_start <= t < self.t_end:
                raise KeyPathError(
                    ["sequence_starts", i],
                    f"must be inside the window [{self.t_start}, {self.t_end})",
                    t,
                )
            if i and t <= starts[i - 1]:
                raise KeyPathError(["sequence_starts", i], "must be increasing", t)
        return self

    @property
    def starts(self) -> tuple[float, ...]:
        """Times [s] new command sequences start in this window."""
        return tuple(self.sequence_starts) if self.sequence_starts else (self.t_start,)

    def assignment(self) -> Assignment:
        """The window as a :class:`~mmteleop.messages.Assignment`."""
        return Assignment(
            t_start=self.t_start, t_end=self.t_end, needs=self.needs, primaries=self.primaries
        )
