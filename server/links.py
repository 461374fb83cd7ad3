"""The table of emulated links between parties (the delays of Eqs. 4-9).

Every ordered pair of parties ``(src, dst)`` has a :class:`~mmteleop.server.link.Link` built
from a :class:`~mmteleop.server.link.LinkSpec` (delay model, loss, duplication; see
:mod:`mmteleop.server.link`). :meth:`LinkTable.transmit` gives a message's delivery times;
they need not follow the send order, so messages may reorder. The virtual runner
(docs/architecture.md, "Two runtimes") delivers them by time.

Determinism: each link draws from its own numpy Generators, seeded from the
table's master seed and a hash of ``(src, dst)``, so a run is a function of the
seed alone and adding a link never changes the draws of another.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mmteleop.errors import ConfigError
from mmteleop.server.link import Link, LinkSpec, check_seed, link_seed

__all__ = ["LinkTable", "delay_trace", "parse_link_key"]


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
        check_seed(seed)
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

    def used(self) -> list[Link]:
        """Every link a message has been sent over, in the order first used."""
        return list(self._links.values())

    def transmit(self, src: str, dst: str, t_send_s: float) -> list[float]:
        """Delivery times [s] of a message ``src -> dst`` sent at ``t_send_s`` [s]."""
        return self.link(src, dst).transmit(t_send_s)

    def trace(self, src: str, dst: str, times_s: Iterable[float]) -> NDArray[np.float64]:
        """Delay samples [s] of ``src -> dst`` at ``times_s`` [s], for plots.

        Drawn from a fresh copy of the link, so the live link's draws are untouched.
        """
        fresh = self._new_link(src, dst)
        return np.array([fresh.delay_at(t) for t in times_s], dtype=np.float64)


def delay_trace(
    spec: LinkSpec, times_s: Sequence[float], seed: int = 0, t0_s: float = 0.0
) -> NDArray[np.float64]:
    """Delay samples [s] of a standalone link with ``spec`` at ``times_s`` [s]."""
    link = Link(spec, np.random.SeedSequence(seed), t0_s)
    return np.array([link.delay_at(t) for t in times_s], dtype=np.float64)
