"""Emulated links between parties (METHOD §3, §8).

Theory of operation
-------------------
Every ordered pair of parties ``(src, dst)`` has a :class:`Link` built from a
:class:`LinkSpec`: a base one-way delay ``base_s`` plus a fluctuation drawn from
one of the :class:`DelayDist` models, an optional loss probability and an
optional duplication probability. ``Link.transmit(t_send_s)`` returns the
delivery times of one message: none if lost, two if duplicated. Messages are
delivered by delivery time, not send order, so they may reorder;
:class:`Network` keeps the messages in flight and hands them out when due.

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
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from enum import StrEnum
from typing import Any, Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from mmteleop.errors import ConfigError, ProtocolError
from mmteleop.vtime import EventQueue

P = TypeVar("P")

_WALK_CHUNK = 1024  # walk steps are drawn in fixed blocks so queries never change the draws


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


def _choices(enum: type[StrEnum]) -> str:
    return ", ".join(repr(m.value) for m in enum)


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
    """

    base_s: float = 0.0
    fluct_s: float = 0.0
    dist: DelayDist = DelayDist.NONE
    loss: float = 0.0
    duplicate: float = 0.0
    walk_step_s: float = 0.05
    walk_period_s: float = 0.05

    def __post_init__(self) -> None:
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

    def to_dict(self) -> dict[str, float | str]:
        """The spec as a plain table (inverse of :meth:`from_mapping`)."""
        out: dict[str, float | str] = asdict(self)
        out["dist"] = self.dist.value
        return out

    @property
    def bounds_s(self) -> tuple[float, float]:
        """Smallest and largest delay the model can produce [s]."""
        if self.dist is DelayDist.NONE:
            return (self.base_s, self.base_s)
        if self.dist is DelayDist.GAUSSIAN:
            return (0.0, math.inf)
        return (max(0.0, self.base_s - self.fluct_s), self.base_s + self.fluct_s)


def _check_seed(seed: object) -> None:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")


def link_seed(seed: int, src: str, dst: str) -> np.random.SeedSequence:
    """The seed sequence of link ``src -> dst`` under master ``seed``.

    Derived from a hash of the names (not Python's salted ``hash``), so it is the
    same in every process and independent of which other links exist.
    """
    _check_seed(seed)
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
        self._walk: list[float] = [min(max(spec.base_s, lo), hi)]
        self.sent = 0
        self.lost = 0
        self.duplicated = 0

    def __repr__(self) -> str:
        return f"Link({self.name!r}, {self.spec!r})"

    def _check_time(self, t_s: float) -> float:
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ProtocolError(f"{self.name}: send time must be finite, got {t_s!r}")
        return t_s

    def _draw(self, rng: np.random.Generator, t_s: float) -> float:
        spec = self.spec
        if spec.dist is DelayDist.NONE:
            return spec.base_s
        if spec.dist is DelayDist.UNIFORM:
            return float(rng.uniform(self._lo, self._hi))
        if spec.dist is DelayDist.GAUSSIAN:
            while True:  # acceptance >= 1/2 since base_s >= 0
                d = float(rng.normal(spec.base_s, spec.fluct_s))
                if d >= 0.0:
                    return d
        return self._walk_at(t_s)

    def _walk_value(self, k: int) -> float:
        if k < len(self._walk):
            return self._walk[k]
        lo, hi = self._lo, self._hi
        step = self.spec.walk_step_s
        while len(self._walk) <= k:
            v = self._walk[-1]
            for s in self._walk_rng.uniform(-step, step, size=_WALK_CHUNK):
                v += float(s)
                if v > hi:
                    v = 2.0 * hi - v
                if v < lo:
                    v = 2.0 * lo - v
                v = min(max(v, lo), hi)  # a step wider than the band
                self._walk.append(v)
        return self._walk[k]

    def _walk_at(self, t_s: float) -> float:
        x = max(t_s - self.t0_s, 0.0) / self.spec.walk_period_s
        k = math.floor(x)
        frac = x - k
        a = self._walk_value(k)
        if frac == 0.0:
            return a
        b = self._walk_value(k + 1)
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
        t_send_s = self._check_time(t_send_s)
        self.sent += 1
        # Each effect has its own generator, so skipping the draw of an effect that
        # cannot happen (probability 0) leaves every other stream unchanged.
        spec = self.spec
        lost = spec.loss > 0.0 and self._loss_rng.random() < spec.loss
        dup = spec.duplicate > 0.0 and self._dup_rng.random() < spec.duplicate
        first = t_send_s + self._draw(self._delay_rng, t_send_s)
        if lost:
            self.lost += 1
            return []
        if not dup:
            return [first]
        self.duplicated += 1
        second = t_send_s + self._draw(self._dup_delay_rng, t_send_s)
        return sorted((first, second))


def parse_link_key(key: str | tuple[str, str]) -> tuple[str, str]:
    """``"c1->g1"`` or ``("c1", "g1")`` -> ``("c1", "g1")``.

    Raises:
        ConfigError: not of that form, an empty name, or a party linked to itself.
    """
    if isinstance(key, str):
        parts = key.split("->")
        if len(parts) != 2:
            raise ConfigError(f"link key {key!r} must look like 'src->dst', e.g. 'c1->g1'")
        src, dst = (p.strip() for p in parts)
    elif isinstance(key, tuple) and len(key) == 2 and all(isinstance(p, str) for p in key):
        src, dst = key
    else:
        raise ConfigError(f"link key {key!r} must be 'src->dst' or a (src, dst) pair of names")
    if not src or not dst:
        raise ConfigError(f"link key {key!r} has an empty party name")
    if src == dst:
        raise ConfigError(f"link key {key!r} links party {src!r} to itself")
    return src, dst


class LinkTable:
    """Links for every ordered pair of parties, with a default for unlisted pairs.

    Args:
        links: specs per pair, keyed ``"src->dst"`` or ``(src, dst)``.
        default: spec for pairs not in ``links``; ``None`` makes them an error.
        seed: master seed (integer >= 0).
        t0_s: start of the emulation [s] (random walks start here).
    """

    def __init__(
        self,
        links: Mapping[str | tuple[str, str], LinkSpec] | None = None,
        *,
        default: LinkSpec | None = None,
        seed: int = 0,
        t0_s: float = 0.0,
    ) -> None:
        _check_seed(seed)
        if not math.isfinite(t0_s):
            raise ConfigError(f"t0_s must be finite, got {t0_s!r}")
        self.seed = int(seed)
        self.t0_s = float(t0_s)
        self.default = default
        self._specs: dict[tuple[str, str], LinkSpec] = {}
        for key, spec in (links or {}).items():
            pair = parse_link_key(key)
            if pair in self._specs:
                raise ConfigError(f"link {pair[0]}->{pair[1]} is given twice")
            if not isinstance(spec, LinkSpec):
                raise ConfigError(f"link {pair[0]}->{pair[1]} must be a LinkSpec, got {spec!r}")
            self._specs[pair] = spec
        self._links: dict[tuple[str, str], Link] = {}

    @classmethod
    def from_config(
        cls, config: Mapping[str, Any], *, seed: int = 0, t0_s: float = 0.0
    ) -> LinkTable:
        """Build from ``{"default": {...}, "links": {"c1->g1": {...}, ...}}``.

        Raises:
            ConfigError: unknown key or bad value; the message gives its path.
        """
        valid = ("default", "links")
        for key in config:
            if key not in valid:
                raise ConfigError(f"unknown key {key!r} in link config; valid keys are {valid}")
        default = (
            LinkSpec.from_mapping(config["default"], "default") if "default" in config else None
        )
        raw_links = config.get("links", {})
        if not isinstance(raw_links, Mapping):
            raise ConfigError(f"links must be a table of 'src->dst' entries, got {raw_links!r}")
        links: dict[str | tuple[str, str], LinkSpec] = {
            k: LinkSpec.from_mapping(v, f"links.{k}") for k, v in raw_links.items()
        }
        return cls(links, default=default, seed=seed, t0_s=t0_s)

    def pairs(self) -> list[tuple[str, str]]:
        """Pairs given explicitly, in the order given."""
        return list(self._specs)

    def __contains__(self, pair: object) -> bool:
        return pair in self._specs

    def spec(self, src: str, dst: str) -> LinkSpec:
        """The spec of ``src -> dst`` (the default if not listed).

        Raises:
            ConfigError: not listed and there is no default.
        """
        pair = parse_link_key((src, dst))
        if pair in self._specs:
            return self._specs[pair]
        if self.default is None:
            known = ", ".join(f"{s}->{d}" for s, d in self._specs) or "none"
            raise ConfigError(f"no link {src}->{dst} and no default link; known links: {known}")
        return self.default

    def _new_link(self, src: str, dst: str) -> Link:
        return Link(self.spec(src, dst), link_seed(self.seed, src, dst), self.t0_s, f"{src}->{dst}")

    def link(self, src: str, dst: str) -> Link:
        """The (stateful) link ``src -> dst``, created on first use."""
        pair = (src, dst)
        if pair not in self._links:
            self._links[pair] = self._new_link(src, dst)
        return self._links[pair]

    def transmit(self, src: str, dst: str, t_send_s: float) -> list[float]:
        """Delivery times [s] of a message ``src -> dst`` sent at ``t_send_s`` [s]."""
        return self.link(src, dst).transmit(t_send_s)

    def trace(self, src: str, dst: str, times_s: Iterable[float]) -> NDArray[np.float64]:
        """Delay samples [s] of ``src -> dst`` at ``times_s`` [s], for plots.

        Drawn from a fresh copy of the link, so the live link's draws are untouched.
        """
        fresh = self._new_link(src, dst)
        return np.array([fresh.delay_at(t) for t in times_s], dtype=np.float64)


@dataclass(frozen=True)
class Delivery(Generic[P]):
    """A message arriving over an emulated link."""

    src: str
    dst: str
    t_send_s: float
    """When it was sent [s]."""
    t_deliver_s: float
    """When it arrives [s]."""
    payload: P


class Network(Generic[P]):
    """Messages in flight over a :class:`LinkTable`, delivered by arrival time (sans-IO).

    Args:
        links: the link table.
    """

    def __init__(self, links: LinkTable) -> None:
        self.links = links
        self._in_flight: EventQueue[Delivery[P]] = EventQueue()

    def send(self, src: str, dst: str, payload: P, now: float) -> list[Delivery[P]]:
        """Put a message on the link ``src -> dst`` at time ``now`` [s].

        Returns:
            The deliveries it will make (none if lost, two if duplicated).
        """
        out = [Delivery(src, dst, now, t, payload) for t in self.links.transmit(src, dst, now)]
        for d in out:
            self._in_flight.schedule(d.t_deliver_s, d)
        return out

    def next_delivery_s(self) -> float | None:
        """Arrival time [s] of the next message in flight, or ``None``."""
        return self._in_flight.next_time()

    def deliver_due(self, now: float) -> list[Delivery[P]]:
        """Every message that has arrived by ``now`` [s], in arrival order."""
        return [e.item for e in self._in_flight.pop_due(now)]

    @property
    def in_flight(self) -> int:
        """Number of messages on the wire."""
        return len(self._in_flight)


def delay_trace(
    spec: LinkSpec, times_s: Sequence[float], seed: int = 0, t0_s: float = 0.0
) -> NDArray[np.float64]:
    """Delay samples [s] of a standalone link with ``spec`` at ``times_s`` [s]."""
    link = Link(spec, np.random.SeedSequence(seed), t0_s)
    return np.array([link.delay_at(t) for t in times_s], dtype=np.float64)
