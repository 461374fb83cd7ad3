"""Scripted operator behaviours: what a headless operator wants the arm to do.

A behaviour is a pure function of time ``target(t) -> q`` [rad], smooth, inside the
joint limits (with a margin) and slower than a fraction of the velocity limits,
starting at the arm's home pose. The console's planner samples it on the command
grid. Behaviours are seeded, so a scenario replays exactly.

* ``waypoints``: a tour of random waypoints around home (``amplitude_rad``), each
  reached with a minimum-jerk move at ``speed_frac`` of the velocity limit and held
  for ``dwell_s``;
* ``sinusoid``: every joint swings ``amplitude_rad`` with period ``period_s`` (phase
  shifted per joint);
* ``random``: like waypoints without dwell, new random target every ``hold_s``;
* ``idle``: stay at home.

``offset_rad`` (all behaviours) adds a constant offset to every joint, faded in over
``fade_s``: operators of one team pursue the same task but never agree exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from mmteleop.checks import FloatArray
from mmteleop.errors import ConfigError
from mmteleop.robot_model.model import ArmModel

BEHAVIOURS = ("waypoints", "sinusoid", "random", "idle")
_MARGIN = 0.05  # [rad] distance kept from the joint limits


class Behaviour(Protocol):
    """Operator intent as a function of time."""

    def target(self, t: float) -> FloatArray: ...

    def targets(self, t: FloatArray) -> FloatArray:
        """``target`` at many times at once: ``(n,) -> (n, nq)``."""
        ...


@dataclass(frozen=True)
class _Base:
    home: FloatArray
    lower: FloatArray
    upper: FloatArray
    offset: float
    fade_s: float

    def _finish(self, q: FloatArray, t: float | FloatArray) -> FloatArray:
        tt = np.asarray(t, dtype=np.float64)
        fade = np.clip(tt / self.fade_s, 0.0, 1.0) if self.fade_s > 0 else np.ones_like(tt)
        if fade.ndim:
            fade = fade[:, None]
        return np.clip(q + self.offset * fade, self.lower + _MARGIN, self.upper - _MARGIN)

    def target(self, t: float) -> FloatArray:
        return self.targets(np.array([t]))[0]

    def targets(self, t: FloatArray) -> FloatArray:
        raise NotImplementedError


@dataclass(frozen=True)
class Idle(_Base):
    def targets(self, t: FloatArray) -> FloatArray:
        return self._finish(np.tile(self.home, (len(t), 1)), t)


@dataclass(frozen=True)
class Sinusoid(_Base):
    amplitude: float
    period_s: float

    def targets(self, t: FloatArray) -> FloatArray:
        n = self.home.size
        phase = np.linspace(0.0, np.pi, n)
        tt = np.asarray(t, dtype=np.float64)[:, None]
        ramp = np.clip(tt / 3.0, 0.0, 1.0)
        swing = (
            self.amplitude * ramp * (np.sin(2 * np.pi * tt / self.period_s + phase) - np.sin(phase))
        )
        return self._finish(self.home + swing, t)


@dataclass(frozen=True)
class Tour(_Base):
    """Minimum-jerk moves through a list of waypoints (waypoints and random)."""

    points: npt.NDArray[np.float64]  # (m, nq), points[0] = home
    starts: npt.NDArray[np.float64]  # (m,) start time of the move to points[i]
    durations: npt.NDArray[np.float64]  # (m,)
    cycle_s: float | None = None  # [s] the tour starts over (it ends at home) every cycle_s

    def targets(self, t: FloatArray) -> FloatArray:
        tt = np.asarray(t, dtype=np.float64)
        if self.cycle_s is not None:
            tt = np.mod(tt, self.cycle_s)
        i = np.clip(np.searchsorted(self.starts, tt, side="right") - 1, 0, len(self.points) - 1)
        s = np.clip((tt - self.starts[i]) / self.durations[i], 0.0, 1.0)
        s = np.where(i < 1, 0.0, s)
        blend = (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]  # minimum jerk
        prev = self.points[np.maximum(i - 1, 0)]
        q = prev + (self.points[i] - prev) * blend
        return self._finish(q, t)


def _tour(
    base: dict,
    arm: ArmModel,
    rng: np.random.Generator,
    amplitude: float,
    speed_frac: float,
    dwell_s: float,
    horizon_s: float,
    repeat: bool = False,
) -> Tour:
    lo = np.maximum(arm.limits.lower + _MARGIN, arm.home - amplitude)
    hi = np.minimum(arm.limits.upper - _MARGIN, arm.home + amplitude)
    points = [np.array(arm.home)]
    starts = [0.0]
    durations = [1.0]
    t = dwell_s
    vmax = arm.limits.velocity * speed_frac
    while t < horizon_s:
        p = rng.uniform(lo, hi)
        # minimum jerk peaks at 1.875 x the mean speed
        dur = max(1.0, float(np.max(1.875 * np.abs(p - points[-1]) / vmax)))
        points.append(p)
        starts.append(t)
        durations.append(dur)
        t += dur + dwell_s
    cycle_s = None
    if repeat:  # back home, then the same tour again: a target without a jump or an end
        dur = max(1.0, float(np.max(1.875 * np.abs(points[0] - points[-1]) / vmax)))
        points.append(points[0])
        starts.append(t)
        durations.append(dur)
        cycle_s = t + dur + max(dwell_s, 1.0)
    return Tour(
        **base,
        points=np.array(points),
        starts=np.array(starts),
        durations=np.array(durations),
        cycle_s=cycle_s,
    )


def make_behaviour(
    name: str,
    arm: ArmModel,
    *,
    seed: int = 0,
    params: Mapping[str, object] | None = None,
    horizon_s: float = 3600.0,
    repeat: bool = False,
) -> Behaviour:
    """Build a behaviour by name; unknown names and parameters are refused.

    A tour (waypoints, random) plans moves up to ``horizon_s`` [s] and then holds its
    last waypoint; with ``repeat`` it returns home instead and starts over, without end.
    """
    p = dict(params or {})

    def take(key: str, default: float) -> float:
        value = p.pop(key, default)
        if not isinstance(value, int | float) or not np.isfinite(value):
            raise ConfigError(f"behaviour {name!r}: {key} must be a finite number, got {value!r}")
        return float(value)

    base: dict[str, Any] = {
        "home": np.array(arm.home),
        "lower": np.array(arm.limits.lower),
        "upper": np.array(arm.limits.upper),
        "offset": take("offset_rad", 0.0),
        "fade_s": take("fade_s", 5.0),
    }
    rng = np.random.default_rng(seed)
    behaviour: Behaviour
    if name == "idle":
        behaviour = Idle(**base)
    elif name == "sinusoid":
        behaviour = Sinusoid(
            **base, amplitude=take("amplitude_rad", 0.3), period_s=take("period_s", 20.0)
        )
    elif name == "waypoints":
        behaviour = _tour(
            base,
            arm,
            rng,
            take("amplitude_rad", 0.4),
            take("speed_frac", 0.1),
            take("dwell_s", 2.0),
            horizon_s,
            repeat,
        )
    elif name == "random":
        behaviour = _tour(
            base, arm, rng, take("amplitude_rad", 0.5), take("speed_frac", 0.15), 0.0,
            horizon_s, repeat,
        )  # fmt: skip
    else:
        raise ConfigError(f"unknown behaviour {name!r}; choose one of {', '.join(BEHAVIOURS)}")
    if p:
        raise ConfigError(f"behaviour {name!r}: unknown parameter(s) {sorted(p)}")
    return behaviour
