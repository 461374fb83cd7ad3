"""Building blocks of the scenario schema, its error messages, and the ``[links]`` table.

Error messages: :func:`format_errors` turns a pydantic ``ValidationError`` into one
line per problem, ``<source>: <dotted.key[2].path>: <what is wrong> (got <value>)``.
Validators that know a deeper key than pydantic's location raise
:class:`KeyPathError` with the extra path parts.

``[links]`` has four parts:

- ``default``: the :class:`~mmteleop.server.links.LinkSpec` of every pair not listed;
- ``node``: if given, the spec of every console <-> ``S`` and object <-> ``S`` pair
  that ``pairs`` does not list (both directions);
- ``pairs``: specs per pair, keyed ``"a->b"`` (one direction) or ``"a<->b"`` (both).
  A ``"a->b"`` entry wins over the same direction of an ``"a<->b"`` entry; the
  same pair given twice by ``<->`` entries is an error;
- ``outages``: windows ``[t0_s, t1_s)`` in which links are dark (mode ``drop`` or
  ``hold``, :class:`~mmteleop.server.link.Outage`), each for one ``link`` (``"a->b"`` or
  ``"a<->b"``) or for every link to and from one ``party``. A pair spec may also list
  its own ``outages``. Two windows on one directed link must not overlap.

:meth:`LinksConfig.link_config` turns the table into the exact input of
:meth:`mmteleop.server.links.LinkTable.from_config`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from collections.abc import Iterable, Mapping
from typing import Annotated, Any, Union, get_args, get_origin

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    Strict,
    ValidationError,
    field_validator,
    model_validator,
)

from mmteleop.parties import NODE_ID
from mmteleop.server.link import LinkSpec, Outage, OutageMode, overlap, overlap_message

"""Party id of the mediation node."""

PARTY_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
"""Console and object ids: letters, digits, ``_ - .``, starting with a letter or digit."""

PartyName = Annotated[str, Strict(), Field(min_length=1, max_length=64, pattern=PARTY_PATTERN)]
"""A console or object id."""

Float = Annotated[float, Strict(), Field(allow_inf_nan=False)]
"""A finite number (TOML integers accepted, booleans and strings refused)."""

NonNegative = Annotated[float, Strict(), Field(ge=0.0, allow_inf_nan=False)]
"""A finite number >= 0."""

Positive = Annotated[float, Strict(), Field(gt=0.0, allow_inf_nan=False)]
"""A finite number > 0."""

_PAIR_KEY = re.compile(r"^([A-Za-z0-9][A-Za-z0-9_.-]*?)(<->|->)([A-Za-z0-9][A-Za-z0-9_.-]*)$")


class KeyPathError(ValueError):
    """A validation error about a key below the one being validated.

    Raised inside validators; the loader appends ``parts`` to pydantic's location
    so the message names the exact key (``subtasks[1].needs.c4``).

    Args:
        parts: keys and list indices below the validated value.
        message: what is wrong.
        value: the offending value, shown as ``(got ...)``; omit if none.
    """

    _NO_VALUE: Any = object()

    def __init__(self, parts: Iterable[str | int], message: str, value: Any = _NO_VALUE) -> None:
        super().__init__(message)
        self.parts = tuple(parts)
        self.value = value

    @property
    def has_value(self) -> bool:
        """Whether an offending value was given."""
        return self.value is not KeyPathError._NO_VALUE


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def dotted_path(parts: Iterable[str | int]) -> str:
    """``("consoles", 2, "weight")`` -> ``consoles[2].weight``; odd keys TOML-quoted."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            key = part if _BARE_KEY.match(part) else '"' + part.replace('"', '\\"') + '"'
            out += f".{key}" if out else key
    return out or "<top level>"


def _table_in(annotation: Any) -> type | None:
    """The model or dataclass inside ``X``, ``Annotated[X, ...]`` or ``X | None``; else None."""
    if get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    if isinstance(annotation, type) and (
        issubclass(annotation, BaseModel) or dataclasses.is_dataclass(annotation)
    ):
        return annotation
    if get_origin(annotation) in (Union, types.UnionType):
        for arg in get_args(annotation):
            if (found := _table_in(arg)) is not None:
                return found
    return None


def _keys_of(table: type | None) -> list[str]:
    if table is None:
        return []
    if issubclass(table, BaseModel):
        return list(table.model_fields)
    return [f.name for f in dataclasses.fields(table)]  # type: ignore[arg-type]


def _valid_keys(root: type[BaseModel], loc: tuple[str | int, ...]) -> list[str]:
    """Keys of the table that holds the key at ``loc`` (empty if unknown)."""
    annotation: Any = root
    for part in loc[:-1]:
        if get_origin(annotation) is Annotated:
            annotation = get_args(annotation)[0]
        if get_origin(annotation) in (list, dict):  # part is an index or a table key
            annotation = get_args(annotation)[-1]
            continue
        model = _table_in(annotation)
        if model is None or not issubclass(model, BaseModel) or part not in model.model_fields:
            return []
        annotation = model.model_fields[str(part)].annotation
    return _keys_of(_table_in(annotation))


def strict_table(cls: type) -> BeforeValidator:
    """Validator for a table of a frozen dataclass's fields (``LinkSpec``, ``Mismatch``).

    Pydantic builds the dataclass, so its ``__post_init__`` checks run; this adds
    what lax validation lets through: a number field must get a number (not a bool
    or a string), a bool field a bool.
    """
    kinds = {
        f.name: f.type if isinstance(f.type, str) else f.type.__name__
        for f in dataclasses.fields(cls)
    }

    def check(value: object) -> object:
        if isinstance(value, Mapping):
            for key, item in value.items():
                is_bool = isinstance(item, bool)
                if kinds.get(key) == "float" and (is_bool or not isinstance(item, int | float)):
                    raise KeyPathError([key], "must be a number", item)
                if kinds.get(key) == "bool" and not is_bool:
                    raise KeyPathError([key], "must be true or false", item)
        return value

    return BeforeValidator(check)


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _number_table(value: object) -> object:
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not (_is_number(item) or (isinstance(item, list) and all(map(_is_number, item)))):
                raise KeyPathError([key], "must be a finite number or a list of them", item)
    return value  # not a table: the dict type reports it


NUMBER_TABLE = BeforeValidator(_number_table)
"""Validator of a free-form table of finite numbers or lists of numbers."""


def derive_seed(seed: int, stream: int, index: int) -> int:
    """A 32-bit seed for item ``index`` of ``stream``, a pure function of ``seed``."""
    return int(np.random.SeedSequence(seed, spawn_key=(stream, index)).generate_state(1)[0])


_OUTAGE_KEYS = ("t0_s", "t1_s", "mode")


def _check_outage_item(parts: list[str | int], item: object) -> None:
    """A window table, strictly: known keys, numbers for the times, a known mode."""
    if not isinstance(item, Mapping):
        raise KeyPathError(parts, "must be a table with t0_s, t1_s and mode", item)
    for key, value in item.items():
        if key not in _OUTAGE_KEYS:
            raise KeyPathError(
                [*parts, key], f"unknown key; valid keys are {', '.join(_OUTAGE_KEYS)}"
            )
        if key != "mode" and not _is_number(value):
            raise KeyPathError([*parts, key], "must be a finite number", value)
    for key in ("t0_s", "t1_s"):
        if key not in item:
            raise KeyPathError([*parts, key], "required key is missing")


def _link_outages(value: object) -> object:
    """The ``outages`` of a link spec table, checked with their key paths."""
    if not isinstance(value, Mapping) or "outages" not in value:
        return value
    raw = value["outages"]
    if not isinstance(raw, list | tuple):
        raise KeyPathError(["outages"], "must be a list of windows {t0_s, t1_s, mode}", raw)
    items = []
    for i, item in enumerate(raw):
        _check_outage_item(["outages", i], item)
        try:
            items.append(Outage(**item))
        except ValueError as err:
            raise KeyPathError(["outages", i], str(err)) from None
    clash = overlap(items)
    if clash is not None:
        a, b = clash
        raise KeyPathError(["outages", b], overlap_message(items[b], items[a], f"outages[{a}]"))
    return value


LinkSpecTable = Annotated[LinkSpec, strict_table(LinkSpec), BeforeValidator(_link_outages)]
"""A link's settings: the fields of :class:`mmteleop.server.links.LinkSpec`."""


def format_errors(err: ValidationError, source: str, root: type[BaseModel]) -> str:
    """One line per error: source, dotted key path, problem, bad value."""
    lines = []
    for e in err.errors(include_url=False):
        loc = tuple(p for p in e["loc"] if p != "[key]")
        cause = e.get("ctx", {}).get("error")
        value, show_value = e.get("input"), not isinstance(e.get("input"), dict)
        if isinstance(cause, KeyPathError):
            loc, msg = loc + cause.parts, str(cause)
            value, show_value = cause.value, cause.has_value
        elif isinstance(cause, Exception):
            msg = str(cause)
        elif e["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
            valid = _valid_keys(root, loc)
            msg = f"unknown key; valid keys are {', '.join(valid)}" if valid else "unknown key"
        elif e["type"] == "enum":
            msg = f"unknown value; valid choices are {e.get('ctx', {}).get('expected')}"
        elif e["type"] == "string_pattern_mismatch":
            msg = "must be an id of letters, digits, '_', '-', '.', starting with a letter or digit"
        elif e["type"] == "missing":
            msg, show_value = "required key is missing", False
        else:
            msg = e["msg"]
        if "[key]" in e["loc"]:
            msg = f"bad key: {msg}"
        line = f"{source}: {dotted_path(loc)}: {msg}"
        lines.append(f"{line} (got {value!r})" if show_value else line)
    return "\n".join(lines)


class ConfigModel(BaseModel):
    """Base of every scenario-file model: frozen, unknown keys refused."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


def parse_pair_key(key: str) -> tuple[str, str, bool]:
    """``"a->b"`` -> ``("a", "b", False)``; ``"a<->b"`` -> ``("a", "b", True)``.

    Raises:
        ValueError: not of either form, or a party linked to itself.
    """
    match = _PAIR_KEY.match(key)
    if match is None:
        raise ValueError(
            f"link key {key!r} must be 'a->b' (one direction) or 'a<->b' (both), "
            "with party ids of letters, digits, '_', '-', '.', e.g. 'c1->g1' or 'c1<->c2'"
        )
    src, arrow, dst = match.groups()
    if src == dst:
        raise ValueError(f"link key {key!r} links party {src!r} to itself")
    return src, dst, arrow == "<->"


class OutageConfig(ConfigModel):
    """One ``[[links.outages]]`` entry: a dark window of one link or of one party's links."""

    link: str | None = None
    """``"a->b"`` (one direction) or ``"a<->b"`` (both)."""
    party: PartyName | None = None
    """Every link to and from this party (consoles, objects and ``S``)."""
    t0_s: NonNegative
    """Start of the window [s] (send time)."""
    t1_s: NonNegative
    """End of the window [s]: the link is up again from here."""
    mode: OutageMode = OutageMode.DROP
    """``drop``: nothing gets through; ``hold``: messages wait and arrive in order after."""

    @model_validator(mode="after")
    def _check(self) -> OutageConfig:
        if (self.link is None) == (self.party is None):
            raise ValueError("give exactly one of link ('a->b' or 'a<->b') and party")
        if self.link is not None:
            try:
                parse_pair_key(self.link)
            except ValueError as err:
                raise KeyPathError(["link"], str(err), self.link) from None
        if not self.t1_s > self.t0_s:
            raise KeyPathError(["t1_s"], f"must be after t0_s = {self.t0_s}", self.t1_s)
        return self

    @property
    def window(self) -> Outage:
        """The window as the link model takes it."""
        return Outage(self.t0_s, self.t1_s, self.mode)

    def pairs(self, parties: Iterable[str]) -> list[tuple[str, str]]:
        """The directed pairs it darkens, given every party (``S`` included)."""
        if self.link is not None:
            src, dst, both = parse_pair_key(self.link)
            return [(src, dst), (dst, src)] if both else [(src, dst)]
        p = str(self.party)
        return [pair for other in parties if other != p for pair in ((p, other), (other, p))]


class LinksConfig(ConfigModel):
    """The ``[links]`` table: default spec, node default, per-pair specs and outages."""

    default: LinkSpecTable = LinkSpec()
    """Spec of every pair not listed (default: no delay)."""
    node: LinkSpecTable | None = None
    """Spec of every console/object <-> S pair not listed in ``pairs``."""
    pairs: dict[str, LinkSpecTable] = {}
    """Specs keyed ``"a->b"`` or ``"a<->b"``."""

    outages: list[OutageConfig] = []
    """Dark windows of links or of parties (module docstring)."""

    @field_validator("pairs")
    @classmethod
    def _pair_keys(cls, pairs: dict[str, LinkSpec]) -> dict[str, LinkSpec]:
        both: dict[frozenset[str], str] = {}
        for key in pairs:
            try:
                src, dst, bidirectional = parse_pair_key(key)
            except ValueError as err:
                raise KeyPathError([key], str(err)) from None
            if bidirectional:
                pair = frozenset((src, dst))
                if pair in both:
                    raise KeyPathError([key], f"repeats {both[pair]!r}; give each '<->' pair once")
                both[pair] = key
        return pairs

    def check_parties(self, parties: Iterable[str]) -> None:
        """Raise unless every party named in ``pairs`` is one of ``parties`` or ``S``.

        Raises:
            KeyPathError: located at ``pairs.<key>``.
        """
        known = [*parties, NODE_ID]
        for key in self.pairs:
            src, dst, _ = parse_pair_key(key)
            for party in (src, dst):
                if party not in known:
                    raise KeyPathError(
                        ["pairs", key],
                        f"unknown party {party!r}; known parties are {', '.join(known)}",
                    )
        for i, out in enumerate(self.outages):
            named = [out.party] if out.party is not None else parse_pair_key(str(out.link))[:2]
            for party in named:
                if party not in known:
                    raise KeyPathError(
                        ["outages", i, "party" if out.party is not None else "link"],
                        f"unknown party {party!r}; known parties are {', '.join(known)}",
                        party,
                    )
        self.dark_specs(parties)

    def dark_specs(self, parties: Iterable[str]) -> dict[tuple[str, str], LinkSpec]:
        """Per directed pair with an outage, its spec with every window it gets.

        Raises:
            KeyPathError: two windows overlap on one directed link (at ``outages[i]``).
        """
        everyone = [*parties, NODE_ID]
        out: dict[tuple[str, str], LinkSpec] = {}
        source: dict[tuple[str, str], list[tuple[Outage, str]]] = {}
        for (src, dst), spec in self.directed().items():
            source[(src, dst)] = [(o, f'pairs."{src}->{dst}".outages') for o in spec.outages]
        for i, entry in enumerate(self.outages):
            window = entry.window
            for pair in entry.pairs(everyone):
                known = source.setdefault(pair, [])
                for other, name in known:
                    if window.t0_s < other.t1_s and other.t0_s < window.t1_s:
                        raise KeyPathError(
                            ["outages", i],
                            f"on link {pair[0]}->{pair[1]}: {overlap_message(window, other, name)}",
                        )
                known.append((window, f"outages[{i}]"))
                spec = out.get(pair) or self.spec_of(*pair)
                out[pair] = spec.with_outages((window,))
        return out

    def directed(self) -> dict[tuple[str, str], LinkSpec]:
        """Per directed pair, the spec ``pairs`` gives it (``<->`` expanded)."""
        out: dict[tuple[str, str], LinkSpec] = {}
        singles: dict[tuple[str, str], LinkSpec] = {}
        for key, spec in self.pairs.items():
            src, dst, bidirectional = parse_pair_key(key)
            if bidirectional:
                out[(src, dst)] = spec
                out[(dst, src)] = spec
            else:
                singles[(src, dst)] = spec
        out.update(singles)  # one direction given explicitly wins over '<->'
        return out

    def link_config(self, parties: Iterable[str]) -> dict[str, Any]:
        """The table for :meth:`mmteleop.server.links.LinkTable.from_config`.

        Args:
            parties: consoles and objects; each gets ``node`` links to and from ``S``
                unless ``pairs`` lists them.
        """
        parties = list(parties)
        links = {f"{src}->{dst}": spec.to_dict() for (src, dst), spec in self.directed().items()}
        if self.node is not None:
            node = self.node.to_dict()
            for party in parties:
                links.setdefault(f"{party}->{NODE_ID}", dict(node))
                links.setdefault(f"{NODE_ID}->{party}", dict(node))
        for (src, dst), spec in self.dark_specs(parties).items():
            links[f"{src}->{dst}"] = spec.to_dict()
        return {"default": self.default.to_dict(), "links": links}

    def spec_of(self, src: str, dst: str) -> LinkSpec:
        """The spec ``src -> dst`` gets: its pair entry, else the node default, else ``default``."""
        spec = self.directed().get((src, dst))
        if spec is None and self.node is not None and NODE_ID in (src, dst):
            spec = self.node
        return spec or self.default
