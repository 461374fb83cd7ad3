"""Scenario files: the schema of ``scenarios/*.toml`` and its loader.

A scenario fixes everything one run needs: the objects (simulated arms), the
consoles (operators and how they behave), the method's settings, the emulated
links (Eqs. 4-9) and the sub-task schedule (Eqs. 1-3). All times are seconds in the
common time base. The tables are :mod:`mmteleop.scenarios.schema.config_tables` and
:mod:`mmteleop.scenarios.schema.config_links`; :class:`Scenario` is the whole file.

:func:`load_scenario` reads a TOML file, :func:`parse_scenario` a table already in
memory. Both validate with the frozen pydantic models and turn any problem
into one :class:`~mmteleop.errors.ConfigError` whose lines each give the source,
the dotted key path (``consoles[2].weight``), what is wrong and the bad value;
unknown keys list the valid keys and enum values the valid choices. Cross-key
rules (unique ids, known parties, ordered sub-task windows, sub-tasks that
``mmteleop.grouping`` can partition, plant settings) are checked at load time.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import Field, StrictInt, ValidationError, model_validator

from mmteleop.errors import ConfigError
from mmteleop.grouping import group
from mmteleop.messages import SubtaskSchedule
from mmteleop.method import ArbiterMode
from mmteleop.parties import NODE_ID
from mmteleop.robot_model.plant import PlantConfig
from mmteleop.scenarios.schema.config_links import (
    ConfigModel,
    KeyPathError,
    LinksConfig,
    Positive,
    derive_seed,
    format_errors,
)
from mmteleop.scenarios.schema.config_tables import (
    LOSSY_COPIES,
    ConsoleConfig,
    MethodConfig,
    ObjectConfig,
    SubtaskConfig,
)
from mmteleop.server.links import LinkTable

SCENARIO_DIR = Path(str(files("mmteleop.scenarios")))
"""Folder of the scenario files shipped with the package (package data, found with
:mod:`importlib.resources`; a wheel installs it as a folder)."""

_PLANT_STREAM, _BEHAVIOUR_STREAM = 1, 2  # seed streams derived from the scenario seed


class Scenario(ConfigModel):
    """A whole scenario file. Build with :func:`load_scenario` or :func:`parse_scenario`."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    seed: Annotated[StrictInt, Field(ge=0)] = 0
    duration_s: Positive
    objects: Annotated[list[ObjectConfig], Field(min_length=1)]
    consoles: Annotated[list[ConsoleConfig], Field(min_length=1)]
    method: MethodConfig = MethodConfig()
    links: LinksConfig = LinksConfig()
    subtasks: Annotated[list[SubtaskConfig], Field(min_length=1)]
    repeat: bool = False
    """The sub-task windows (and the scripted tours) start over every ``duration_s``
    without end: the session never ends (``up --loop``,
    :mod:`mmteleop.scenarios.schema.looping`)."""

    @model_validator(mode="after")
    def _cross_checks(self) -> Scenario:
        ids = [("consoles", i, c.id) for i, c in enumerate(self.consoles)]
        seen: dict[str, str] = {}
        for kind, i, party in ids + [("objects", i, o.id) for i, o in enumerate(self.objects)]:
            if party == NODE_ID:
                raise KeyPathError([kind, i, "id"], "'S' is reserved for the node", party)
            if party in seen:
                raise KeyPathError([kind, i, "id"], f"already used by {seen[party]}", party)
            seen[party] = f"{kind}[{i}]"
        try:
            self.links.check_parties(self.party_ids)
        except KeyPathError as err:
            raise KeyPathError(["links", *err.parts], str(err)) from None
        for i, sub in enumerate(self.subtasks):
            self._check_subtask(i, sub)
        if self.method.arbiter is ArbiterMode.PRIMARY and (
            len(self.objects) != 1
            or any(sum(1 for objs in st.needs.values() if objs) < 2 for st in self.subtasks)
        ):
            raise KeyPathError(
                ["method", "arbiter"],
                "'primary' is the MM/SS system mode (Eqs. 25-27): one object shared by "
                "several consoles in every sub-task",
                "primary",
            )
        for i, obj in enumerate(self.objects):
            try:
                self.plant_config(obj.id)
            except ConfigError as err:
                raise KeyPathError(["objects", i], str(err)) from None
        return self

    def _check_subtask(self, i: int, sub: SubtaskConfig) -> None:
        if i and sub.t_start < self.subtasks[i - 1].t_end:
            prev = self.subtasks[i - 1]
            raise KeyPathError(
                ["subtasks", i, "t_start"],
                f"overlaps subtasks[{i - 1}] = [{prev.t_start}, {prev.t_end}); windows must "
                "be sorted and not overlap",
                sub.t_start,
            )
        if sub.t_end > self.duration_s:
            raise KeyPathError(
                ["subtasks", i, "t_end"], f"is after duration_s ({self.duration_s})", sub.t_end
            )
        consoles, objects = self.console_ids, self.object_ids
        refs: list[tuple[list[str | int], str, str]]
        refs = [(["needs", c], c, "console") for c in sub.needs]
        for c, objs in sub.needs.items():
            refs += [(["needs", c, k], o, "object") for k, o in enumerate(objs)]
        refs += [(["primaries", o], o, "object") for o in sub.primaries]
        refs += [(["primaries", o], c, "console") for o, c in sub.primaries.items()]
        for parts, party, kind in refs:
            known = consoles if kind == "console" else objects
            if party not in known:
                raise KeyPathError(
                    ["subtasks", i, *parts], f"unknown {kind}; {kind}s: {', '.join(known)}", party
                )
        try:
            group(sub.assignment(), consoles, objects, subtask_index=i)
        except ConfigError as err:
            raise KeyPathError(["subtasks", i], f"cannot be grouped: {err}") from None

    @property
    def console_ids(self) -> list[str]:
        """Console ids in file order."""
        return [c.id for c in self.consoles]

    @property
    def object_ids(self) -> list[str]:
        """Object ids in file order."""
        return [o.id for o in self.objects]

    @property
    def party_ids(self) -> list[str]:
        """Consoles then objects, in file order (the node ``S`` is not included)."""
        return self.console_ids + self.object_ids

    def console(self, console_id: str) -> ConsoleConfig:
        """The console ``console_id``. Raises ConfigError listing the known ones."""
        for c in self.consoles:
            if c.id == console_id:
                return c
        raise ConfigError(f"unknown console {console_id!r}; consoles: {self.console_ids}")

    def object(self, object_id: str) -> ObjectConfig:
        """The object ``object_id``. Raises ConfigError listing the known ones."""
        for o in self.objects:
            if o.id == object_id:
                return o
        raise ConfigError(f"unknown object {object_id!r}; objects: {self.object_ids}")

    def link_config(self) -> dict[str, Any]:
        """The ``[links]`` table as :meth:`mmteleop.server.links.LinkTable.from_config` takes it."""
        return self.links.link_config(self.party_ids)

    def link_table(self) -> LinkTable:
        """A fresh :class:`~mmteleop.server.links.LinkTable` seeded with the scenario seed."""
        return LinkTable.from_config(self.link_config(), seed=self.seed)

    @property
    def copies(self) -> int:
        """How many times each critical message is sent: ``method.copies``, or for
        ``"auto"`` :data:`~mmteleop.scenarios.schema.config_tables.LOSSY_COPIES` when any link of
        the scenario may lose, duplicate or go dark, else 1 (ideal links stay as they were)."""
        if self.method.copies != "auto":
            return int(self.method.copies)
        table = self.link_table()
        specs = [s for s in (table.default, *(table.spec(a, b) for a, b in table.pairs())) if s]
        imperfect = any(s.loss > 0 or s.duplicate > 0 or s.outages for s in specs)
        return LOSSY_COPIES if imperfect else 1

    def schedule(self) -> SubtaskSchedule:
        """The sub-tasks as a :class:`~mmteleop.messages.SubtaskSchedule` (repeating
        every ``duration_s`` if :attr:`repeat`)."""
        return SubtaskSchedule(
            assignments=[s.assignment() for s in self.subtasks],
            period_s=self.duration_s if self.repeat else None,
        )

    @property
    def end_s(self) -> float:
        """When the session ends [s]: ``duration_s``, or never (``inf``) if :attr:`repeat`."""
        return math.inf if self.repeat else self.duration_s

    def plant_config(self, object_id: str) -> PlantConfig:
        """The simulated arm of ``object_id``; its seed derives from the scenario seed."""
        obj = self.object(object_id)
        return PlantConfig(
            arm=obj.arm,
            gravity=obj.gravity,
            gains=obj.controller,
            mismatch=obj.mismatch,
            noise_q=obj.noise_q,
            noise_dq=obj.noise_dq,
            period_s=self.method.command_period_s,
            seed=derive_seed(self.seed, _PLANT_STREAM, self.object_ids.index(object_id)),
            engine=obj.plant,
        )

    def behaviour_seed(self, console_id: str) -> int:
        """The console's ``behaviour_seed``, or one derived from the scenario seed."""
        console = self.console(console_id)
        if console.behaviour_seed is not None:
            return console.behaviour_seed
        return derive_seed(self.seed, _BEHAVIOUR_STREAM, self.console_ids.index(console_id))

    def with_duration(self, duration_s: float) -> Scenario:
        """A copy lasting ``duration_s`` [s], sub-task windows scaled by new/old."""
        if not duration_s > 0 or not np.isfinite(duration_s):
            raise ConfigError(f"duration_s must be a finite number > 0, got {duration_s!r}")
        old = self.duration_s

        def scale(t: float) -> float:
            return duration_s if t == old else min(t * duration_s / old, duration_s)

        data = self.model_dump(mode="json", exclude_unset=True)
        data["duration_s"] = float(duration_s)
        for sub in data["subtasks"]:
            sub["t_start"], sub["t_end"] = scale(sub["t_start"]), scale(sub["t_end"])
            if sub.get("sequence_starts") is not None:
                sub["sequence_starts"] = [scale(t) for t in sub["sequence_starts"]]
        return parse_scenario(data, source=f"{self.name} (duration {duration_s} s)")


def parse_scenario(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario table.

    Args:
        data: the parsed TOML (or an equivalent dict).
        source: where it came from, named in error messages.

    Raises:
        ConfigError: every problem, one per line, with key path and bad value.
    """
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_errors(err, source, Scenario)) from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises:
        ConfigError: unreadable file, bad TOML, or an invalid scenario.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except OSError as err:
        raise ConfigError(f"{path}: cannot read scenario file: {err.strerror}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    return parse_scenario(data, source=str(path))


def builtin_scenarios() -> dict[str, Path]:
    """Shipped scenario files by name (``"default"``, ``"paper/group4"``, ...)."""
    files = sorted(SCENARIO_DIR.glob("*.toml")) + sorted(SCENARIO_DIR.glob("paper/*.toml"))
    return {p.relative_to(SCENARIO_DIR).with_suffix("").as_posix(): p for p in files}


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A scenario file from a path or a shipped name (see :func:`builtin_scenarios`).

    Raises:
        ConfigError: neither an existing file nor a shipped name; lists the names.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = builtin_scenarios()
    name = str(name_or_path).removesuffix(".toml")
    if name in shipped:
        return shipped[name]
    raise ConfigError(
        f"scenario {str(name_or_path)!r} is not a file or a shipped scenario; "
        f"shipped scenarios: {', '.join(shipped)}"
    )
