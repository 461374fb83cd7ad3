"""One emulated directed link: its spec, delay models and seeded draws (Eqs. 4-9).

Theory of operation
-------------------
A :class:`Link` is built from a :class:`LinkSpec`: a base one-way delay ``base_s``
plus a fluctuation drawn from one of the :class:`DelayDist` models, an optional loss
probability and an optional duplication probability. ``Link.transmit(t_send_s)``
returns the delivery times of one message: none if lost, two if duplicated. The
table of links between all parties is :class:`mmteleop.server.links.LinkTable`.

Determinism: each link draws from its own numpy Generators, seeded from the
table's master seed and a hash of ``(src, dst)``, so a run is a function of the
seed alone and adding a link never changes the draws of another. Loss,
duplication and delay use separate streams, so changing the loss probability
does not change which delays are drawn.

Delay models (``lo = max(0, base_s - fluct_s)``, ``hi = base_s + fluct_s``):

- ``none``: always ``base_s`` (``fluct_s`` must be 0).
- ``uniform``: uniform in ``[lo, hi]``.
- ``gaussian``: normal with mean ``base_s`` and sigma ``fluct_s``, redrawn until
  it is >= 0 (truncated normal).
- ``random_walk``: a function of the send time, like the paper's Fig. 5 trace
  (a constant with random fluctuation): starting at ``base_s`` at ``t0_s``, every
  ``walk_period_s`` the value moves by a uniform step in
  ``[-walk_step_s, walk_step_s]``, reflected into ``[lo, hi]``; between steps the
  delay is interpolated linearly.

A duplicate copy's delay is a second, independent draw of the delay model (for
``none`` and ``random_walk`` it equals the first: both copies arrive together).

Outages: a spec may list windows ``[t0_s, t1_s)`` of send time in which the link is
dark (:class:`Outage`). Mode ``drop``: a message sent in the window is lost. Mode
``hold``: it waits and is delivered once, in send order, a delay after the link
returns (``t1_s`` plus the delay drawn for it), as a TCP connection would; a message
sent after the window never overtakes the held burst. The seeded draws of loss,
duplication and delay are made as if the link were up, so adding an outage changes
no draw outside it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from enum import StrEnum
from typing import Any

import numpy as np

from mmteleop.errors import ConfigError, ProtocolError

_WALK_CHUNK = 1024  # walk steps are drawn in fixed blocks so queries never change the draws
_WALK_KEEP = 16
"""Blocks of walk steps a link keeps behind the newest drawn (16 384 steps: 819 s of send
time at the default 0.05 s period). Older steps are dropped, so a link's memory stays
bounded however long a session runs (a list of every step grew by 32 B a step, 7 MB an
hour for the default demo's three walking links); messages are sent at the session's
present, and asking for a dropped step is a :class:`ProtocolError`."""


class DelayDist(StrEnum):
    """Distribution of a link's delay around ``base_s``."""

    NONE = "none"
    """Constant ``base_s``."""
    UNIFORM = "uniform"
    """Uniform in ``[max(0, base_s - fluct_s), base_s + fluct_s]``."""
    GAUSSIAN = "gaussian"
    """Normal(``base_s``, sigma ``fluct_s``), truncated at 0."""
    RANDOM_WALK = "random_walk"
    """Bounded random walk in time inside ``[max(0, base_s - fluct_s), base_s + fluct_s]``."""


class OutageMode(StrEnum):
    """What a dark link does with a message sent in the window."""

    DROP = "drop"
    """Nothing gets through: the message is lost."""
    HOLD = "hold"
    """The message waits and arrives, in order, when the link returns (as TCP would)."""


@dataclass(frozen=True)
class Outage:
    """A window ``[t0_s, t1_s)`` of send time in which a link is dark.

    Attributes:
        t0_s: start of the window [s], >= 0.
        t1_s: end of the window [s], > ``t0_s`` (the link is up again at ``t1_s``).
        mode: see :class:`OutageMode`.
    """

    t0_s: float
    t1_s: float
    mode: OutageMode = OutageMode.DROP

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "mode", OutageMode(self.mode))
        except ValueError:
            raise ConfigError(
                f"mode={self.mode!r} is not an outage mode; choose one of {_choices(OutageMode)}"
            ) from None
        for name in ("t0_s", "t1_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not self.t1_s > self.t0_s:
            raise ConfigError(f"t1_s must be after t0_s={self.t0_s!r}, got {self.t1_s!r}")

    @classmethod
    def of(cls, item: object, where: str) -> Outage:
        """An outage from itself or a table ``{t0_s, t1_s, mode}``; errors name ``where``."""
        if isinstance(item, Outage):
            return item
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where} must be a table with t0_s, t1_s and mode, got {item!r}")
        valid = [f.name for f in fields(cls)]
        for key in item:
            if key not in valid:
                raise ConfigError(
                    f"{where}: unknown key {key!r}; valid keys are {', '.join(valid)}"
                )
        for key in ("t0_s", "t1_s"):
            if key not in item:
                raise ConfigError(f"{where}.{key}: required key is missing")
        try:
            return cls(**item)
        except ConfigError as err:
            raise ConfigError(f"{where}.{err}") from None

    def to_dict(self) -> dict[str, float | str]:
        """The window as a plain table (inverse of :meth:`of`)."""
        return {"t0_s": self.t0_s, "t1_s": self.t1_s, "mode": self.mode.value}


def check_outages(outages: object, where: str = "outages") -> tuple[Outage, ...]:
    """Outages sorted by start; overlapping windows are refused (which mode would win?).

    Raises:
        ConfigError: not a list, a bad window, or two windows that overlap; names the index.
    """
    if isinstance(outages, Mapping) or not isinstance(outages, list | tuple):
        raise ConfigError(f"{where} must be a list of windows, got {outages!r}")
    items = [Outage.of(item, f"{where}[{i}]") for i, item in enumerate(outages)]
    clash = overlap(items)
    if clash is not None:
        a, b = clash
        raise ConfigError(f"{where}[{b}]: {overlap_message(items[b], items[a], f'{where}[{a}]')}")
    return tuple(sorted(items, key=lambda o: o.t0_s))


def overlap(items: list[Outage] | tuple[Outage, ...]) -> tuple[int, int] | None:
    """Indices ``(a, b)`` of two windows that overlap (``b`` starts inside ``a``), or None."""
    order = sorted(range(len(items)), key=lambda i: items[i].t0_s)
    for a, b in itertools.pairwise(order):
        if items[b].t0_s < items[a].t1_s:
            return a, b
    return None


def overlap_message(this: Outage, other: Outage, other_name: str) -> str:
    """What is wrong with window ``this``, which overlaps ``other``."""
    return (
        f"[{this.t0_s}, {this.t1_s}) overlaps {other_name} = [{other.t0_s}, {other.t1_s}) "
        "on the same link; which mode would hold? give each link's windows without overlap"
    )


def _choices(enum: type[StrEnum]) -> str:
    return ", ".join(repr(m.value) for m in enum)


_NONE, _UNIFORM, _RANDOM_WALK = DelayDist.NONE, DelayDist.UNIFORM, DelayDist.RANDOM_WALK


@dataclass(frozen=True)
class LinkSpec:
    """Delay, loss and duplication of one directed link.

    Attributes:
        base_s: base one-way delay [s], >= 0.
        fluct_s: fluctuation [s], >= 0 (half-width for uniform and random walk,
            sigma for gaussian).
        dist: delay model, see :class:`DelayDist`.
        loss: probability in [0, 1] that a message is lost.
        duplicate: probability in [0, 1] that a delivered message arrives twice.
        walk_step_s: largest step of the random walk [s], >= 0.
        walk_period_s: time between random-walk steps [s], > 0.
        outages: windows in which the link is dark (:class:`Outage`), sorted, disjoint.
    """

    base_s: float = 0.0
    fluct_s: float = 0.0
    dist: DelayDist = DelayDist.NONE
    loss: float = 0.0
    duplicate: float = 0.0
    walk_step_s: float = 0.05
    walk_period_s: float = 0.05
    outages: tuple[Outage, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "outages", check_outages(self.outages))
        try:
            object.__setattr__(self, "dist", DelayDist(self.dist))
        except ValueError:
            raise ConfigError(
                f"dist={self.dist!r} is not a delay model; choose one of {_choices(DelayDist)}"
            ) from None
        for name in ("base_s", "fluct_s", "loss", "duplicate", "walk_step_s", "walk_period_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ConfigError(f"{name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("base_s", "fluct_s", "walk_step_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.walk_period_s <= 0:
            raise ConfigError(f"walk_period_s must be > 0, got {self.walk_period_s!r}")
        for name in ("loss", "duplicate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(
                    f"{name} must be a probability in [0, 1], got {getattr(self, name)!r}"
                )
        if self.dist is DelayDist.NONE and self.fluct_s != 0:
            raise ConfigError(
                f"fluct_s={self.fluct_s!r} has no effect with dist='none'; set fluct_s=0 or "
                f"choose dist from {_choices(DelayDist)}"
            )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "link") -> LinkSpec:
        """Build a spec from a config table (e.g. a TOML section).

        Args:
            data: keys are the field names of :class:`LinkSpec`.
            where: the config path used in error messages, e.g. ``"links.c1->g1"``.

        Raises:
            ConfigError: unknown key or bad value; the message names it.
        """
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where} must be a table of link settings, got {data!r}")
        valid = [f.name for f in fields(cls)]
        for key in data:
            if key not in valid:
                raise ConfigError(
                    f"{where}: unknown key {key!r}; valid keys are {', '.join(valid)}"
                )
        try:
            return cls(**data)
        except ConfigError as err:
            raise ConfigError(f"{where}.{err}") from None

    def to_dict(self) -> dict[str, Any]:
        """The spec as a plain table (inverse of :meth:`from_mapping`)."""
        out: dict[str, Any] = asdict(self)
        out["dist"] = self.dist.value
        if self.outages:
            out["outages"] = [o.to_dict() for o in self.outages]
        else:
            del out["outages"]
        return out

    def with_outages(self, extra: tuple[Outage, ...], where: str = "outages") -> LinkSpec:
        """This spec with ``extra`` windows added (refused if any two overlap)."""
        merged = check_outages([*self.outages, *extra], where)
        return dataclasses.replace(self, outages=merged)

    @property
    def bounds_s(self) -> tuple[float, float]:
        """Smallest and largest delay the model can produce [s]."""
        if self.dist is DelayDist.NONE:
            return (self.base_s, self.base_s)
        if self.dist is DelayDist.GAUSSIAN:
            return (0.0, math.inf)
        return (max(0.0, self.base_s - self.fluct_s), self.base_s + self.fluct_s)


def check_seed(seed: object) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")


def link_seed(seed: int, src: str, dst: str) -> np.random.SeedSequence:
    """The seed sequence of link ``src -> dst`` under master ``seed``.

    Derived from a hash of the names (not Python's salted ``hash``), so it is the
    same in every process and independent of which other links exist.
    """
    check_seed(seed)
    name = f"{len(src)}:{src}|{len(dst)}:{dst}".encode()
    digest = hashlib.blake2b(name, digest_size=16).digest()
    words = tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))
    return np.random.SeedSequence(int(seed), spawn_key=words)


class Link:
    """One directed emulated link.

    Args:
        spec: the link's delay, loss and duplication.
        seed: a seed sequence (see :func:`link_seed`) or an integer.
        t0_s: start of the emulation [s]; the random walk starts here.
        name: label for error messages, e.g. ``"c1->g1"``.
    """

    def __init__(
        self,
        spec: LinkSpec,
        seed: np.random.SeedSequence | int = 0,
        t0_s: float = 0.0,
        name: str = "link",
    ) -> None:
        if not math.isfinite(t0_s):
            raise ConfigError(f"t0_s must be finite, got {t0_s!r}")
        self.spec = spec
        self.name = name
        self.t0_s = float(t0_s)
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        loss_ss, dup_ss, delay_ss, dup_delay_ss, walk_ss = ss.spawn(5)
        self._loss_rng = np.random.default_rng(loss_ss)
        self._dup_rng = np.random.default_rng(dup_ss)
        self._delay_rng = np.random.default_rng(delay_ss)
        self._dup_delay_rng = np.random.default_rng(dup_delay_ss)
        self._walk_rng = np.random.default_rng(walk_ss)
        self._lo, self._hi = lo, hi = spec.bounds_s
        self._dist = spec.dist
        self._walk_period_s = spec.walk_period_s
        self._walk: list[float] = [min(max(spec.base_s, lo), hi)]
        self._walk_k0 = 0  # the step index of ``_walk[0]`` (older steps are dropped)
        self.sent = 0
        self.lost = 0
        self.duplicated = 0
        self.dark = 0  # messages sent while the link was dark (dropped or held)
        self._outages = spec.outages
        self._held_until = -math.inf  # the last delivery of a held burst [s]

    def __repr__(self) -> str:
        return f"Link({self.name!r}, {self.spec!r})"

    def _check_time(self, t_s: float) -> float:
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ProtocolError(f"{self.name}: send time must be finite, got {t_s!r}")
        return t_s

    def _draw(self, rng: np.random.Generator, t_s: float) -> float:
        dist = self._dist  # (the spec's, kept: an enum member lookup costs per message)
        if dist is _RANDOM_WALK:
            return self._walk_at(t_s)
        spec = self.spec
        if dist is _NONE:
            return spec.base_s
        if dist is _UNIFORM:
            return float(rng.uniform(self._lo, self._hi))
        while True:  # gaussian; acceptance >= 1/2 since base_s >= 0
            d = float(rng.normal(spec.base_s, spec.fluct_s))
            if d >= 0.0:
                return d

    def _walk_value(self, k: int) -> float:
        walk = self._walk
        i = k - self._walk_k0
        if 0 <= i < len(walk):
            return walk[i]
        if i < 0:
            period = self._walk_period_s
            raise ProtocolError(
                f"{self.name}: the random walk's step at send time "
                f"{self.t0_s + k * period:.3f} s is no longer kept (a link keeps the "
                f"{_WALK_KEEP * _WALK_CHUNK} steps before the newest, from "
                f"{self.t0_s + self._walk_k0 * period:.3f} s)"
            )
        lo, hi = self._lo, self._hi
        step = self.spec.walk_step_s
        while len(walk) <= i:
            v = walk[-1]
            for s in self._walk_rng.uniform(-step, step, size=_WALK_CHUNK):
                v += float(s)
                if v > hi:
                    v = 2.0 * hi - v
                if v < lo:
                    v = 2.0 * lo - v
                v = min(max(v, lo), hi)  # a step wider than the band
                walk.append(v)
            if len(walk) > (_WALK_KEEP + 1) * _WALK_CHUNK:  # in place: readers hold the list
                del walk[:_WALK_CHUNK]
                self._walk_k0 += _WALK_CHUNK
                i -= _WALK_CHUNK
        return walk[i]

    def _walk_at(self, t_s: float) -> float:
        x = max(t_s - self.t0_s, 0.0) / self._walk_period_s
        k = math.floor(x)
        frac = x - k
        walk = self._walk  # (steps drawn already are read directly: the common case)
        i = k - self._walk_k0
        a = walk[i] if 0 <= i < len(walk) else self._walk_value(k)
        if frac == 0.0:
            return a
        i = k + 1 - self._walk_k0  # (drawing ``a`` may have dropped old steps)
        b = walk[i] if 0 <= i < len(walk) else self._walk_value(k + 1)
        return min(max(a + (b - a) * frac, self._lo), self._hi)

    def delay_at(self, t_send_s: float) -> float:
        """One draw of the delay [s] a message sent at ``t_send_s`` [s] would see.

        For ``random_walk`` this is the walk's value at that time (no draw).
        """
        return self._draw(self._delay_rng, self._check_time(t_send_s))

    def transmit(self, t_send_s: float) -> list[float]:
        """Delivery times [s] of one message sent at ``t_send_s`` [s], earliest first.

        Empty if the message is lost, two entries if it is duplicated.
        """
        if type(t_send_s) is not float or not math.isfinite(t_send_s):
            t_send_s = self._check_time(t_send_s)
        self.sent += 1
        # Each effect has its own generator, so skipping the draw of an effect that
        # cannot happen (probability 0) leaves every other stream unchanged.
        spec = self.spec
        lost = spec.loss > 0.0 and self._loss_rng.random() < spec.loss
        dup = spec.duplicate > 0.0 and self._dup_rng.random() < spec.duplicate
        first = t_send_s + self._draw(self._delay_rng, t_send_s)
        if self._outages:
            return self._through_outages(t_send_s, first, lost, dup)
        if lost:
            self.lost += 1
            return []
        if not dup:
            return [first]
        self.duplicated += 1
        second = t_send_s + self._draw(self._dup_delay_rng, t_send_s)
        return sorted((first, second))

    def _through_outages(self, t_send_s: float, first: float, lost: bool, dup: bool) -> list[float]:
        """:meth:`transmit` on a link with outages (the draws are made as if it were up)."""
        second = t_send_s + self._draw(self._dup_delay_rng, t_send_s) if dup and not lost else None
        window = self._dark_at(t_send_s)
        if window is not None:
            self.dark += 1
            if window.mode is OutageMode.DROP:
                return []
            # Held: once, in order, a delay after the link returns (TCP-like).
            t = max(first - t_send_s + window.t1_s, self._held_until)
            self._held_until = t
            return [t]
        if lost:
            self.lost += 1
            return []
        # Sent after a held burst: never delivered before it.
        first = max(first, self._held_until)
        if second is None:
            return [first]
        self.duplicated += 1
        return sorted((first, max(second, self._held_until)))

    def _dark_at(self, t_s: float) -> Outage | None:
        """The outage window containing send time ``t_s``, if any."""
        for o in self._outages:
            if o.t0_s <= t_s < o.t1_s:
                return o
            if o.t0_s > t_s:
                break
        return None

    def is_dark(self, t_s: float) -> bool:
        """Whether the link is dark at ``t_s`` [s]."""
        return self._dark_at(t_s) is not None
