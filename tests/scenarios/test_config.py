"""Tests of the scenario file schema and loader (mmteleop.scenarios.schema.config)."""

from __future__ import annotations

import copy
import re
import tomllib
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.errors import ConfigError
from mmteleop.messages import SubtaskSchedule
from mmteleop.method import ArbiterMode, ShareRoute
from mmteleop.robot_model.dynamics import Mismatch
from mmteleop.scenarios.schema.config import (
    SCENARIO_DIR,
    Scenario,
    builtin_scenarios,
    load_scenario,
    parse_scenario,
    resolve_scenario,
)
from mmteleop.server.link import DelayDist, LinkSpec
from mmteleop.server.links import LinkTable

SHIPPED = sorted(SCENARIO_DIR.rglob("*.toml"))
PAPER = SCENARIO_DIR / "paper"


def _minimal() -> dict[str, Any]:
    """A small valid scenario table: two consoles share one arm."""
    return {
        "name": "tiny",
        "duration_s": 100.0,
        "objects": [{"id": "g1", "arm": "panda"}],
        "consoles": [{"id": "c1"}, {"id": "c2"}],
        "subtasks": [
            {"t_start": 0.0, "t_end": 50.0, "needs": {"c1": ["g1"], "c2": ["g1"]}},
            {
                "t_start": 50.0,
                "t_end": 100.0,
                "needs": {"c1": ["g1"], "c2": ["g1"]},
                "primaries": {"g1": "c2"},
                "sequence_starts": [50.0, 75.0],
            },
        ],
    }


def _with(**changes: Any) -> dict[str, Any]:
    data = _minimal()
    data.update(copy.deepcopy(changes))
    return data


def _path(text: str) -> str:
    """A regex matching a key path literally."""
    return re.escape(text)


# --- shipped files ---------------------------------------------------------------


def test_shipped_files_are_found() -> None:
    """The default, Fig. 2 and all seven paper scenarios are shipped."""
    names = set(builtin_scenarios())
    assert {"default", "fig2_mmms"} | {f"paper/group{n}" for n in range(1, 8)} <= names
    assert len(SHIPPED) == len(names)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENARIO_DIR).as_posix())
def test_shipped_file_loads(path: Path) -> None:
    """Every shipped scenario file validates."""
    assert isinstance(load_scenario(path), Scenario)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENARIO_DIR).as_posix())
def test_shipped_link_config_builds_a_link_table(path: Path) -> None:
    """link_config() is accepted by LinkTable.from_config and covers every pair in use."""
    scenario = load_scenario(path)
    table = LinkTable.from_config(scenario.link_config(), seed=scenario.seed)
    parties = [*scenario.party_ids, "S"]
    for src in parties:
        for dst in parties:
            if src != dst:
                assert isinstance(table.spec(src, dst), LinkSpec)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENARIO_DIR).as_posix())
def test_shipped_schedule_is_valid(path: Path) -> None:
    """schedule() is a SubtaskSchedule with the file's windows and needs."""
    scenario = load_scenario(path)
    schedule = scenario.schedule()
    assert SubtaskSchedule.model_validate(schedule.model_dump()) == schedule
    windows = [(a.t_start, a.t_end) for a in schedule.assignments]
    assert windows == [(s.t_start, s.t_end) for s in scenario.subtasks]
    assert [a.needs for a in schedule.assignments] == [s.needs for s in scenario.subtasks]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENARIO_DIR).as_posix())
def test_shipped_plant_configs_build(path: Path) -> None:
    """plant_config() builds for every object, at the scenario's command period."""
    scenario = load_scenario(path)
    for obj in scenario.objects:
        plant = scenario.plant_config(obj.id)
        assert (plant.arm, plant.gravity) == (obj.arm, obj.gravity)
        assert plant.period_s == scenario.method.command_period_s


def test_shipped_files_are_package_data() -> None:
    """Every shipped TOML matches a [tool.setuptools.package-data] pattern."""
    pyproject = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["mmteleop.scenarios"]
    for path in SHIPPED:
        rel = path.relative_to(SCENARIO_DIR).as_posix()
        assert any(fnmatch(rel, p) and rel.count("/") == p.count("/") for p in patterns), rel


# --- the paper's groups ----------------------------------------------------------


def test_group4_has_the_table2_delays() -> None:
    """Group 4: up 2.75/6/11, down 6/11/15.5 (fluct 2), tau_c 3/6/10 (fluct 0.5)."""
    links = load_scenario(PAPER / "group4.toml").links
    walk, uniform = DelayDist.RANDOM_WALK, DelayDist.UNIFORM
    expected = {
        ("c1", "g1"): (2.75, 2.0, walk),
        ("c2", "g1"): (6.0, 2.0, walk),
        ("c3", "g1"): (11.0, 2.0, walk),
        ("g1", "c1"): (6.0, 2.0, walk),
        ("g1", "c2"): (11.0, 2.0, walk),
        ("g1", "c3"): (15.5, 2.0, walk),
        ("c1", "c2"): (3.0, 0.5, uniform),
        ("c2", "c1"): (3.0, 0.5, uniform),
        ("c1", "c3"): (6.0, 0.5, uniform),
        ("c3", "c1"): (6.0, 0.5, uniform),
        ("c2", "c3"): (10.0, 0.5, uniform),
        ("c3", "c2"): (10.0, 0.5, uniform),
    }
    assert set(links.directed()) == set(expected)
    for (src, dst), (base, fluct, dist) in expected.items():
        spec = links.spec_of(src, dst)
        assert (spec.base_s, spec.fluct_s, spec.dist) == (base, fluct, dist), (src, dst)


@pytest.mark.parametrize(("n", "non_sharing"), [(6, "c3"), (7, "c2")])
def test_type2_groups_reuse_group4_with_one_non_sharing_console(n: int, non_sharing: str) -> None:
    """Groups 6 and 7 have group 4's links and exactly one console with uses_method false."""
    scenario = load_scenario(PAPER / f"group{n}.toml")
    assert scenario.links == load_scenario(PAPER / "group4.toml").links
    assert [c.id for c in scenario.consoles if not c.uses_method] == [non_sharing]


@pytest.mark.parametrize("n", range(1, 8))
def test_paper_group_shape(n: int) -> None:
    """Each paper group: 3 consoles on one space arm, 700 s, primary c1 -> c2 -> c3."""
    scenario = load_scenario(PAPER / f"group{n}.toml")
    assert scenario.seed == n and scenario.duration_s == 700.0
    assert scenario.console_ids == ["c1", "c2", "c3"] and scenario.object_ids == ["g1"]
    assert scenario.object("g1").gravity is False and scenario.method.k_p == "auto"
    assert [s.primaries for s in scenario.subtasks] == [{"g1": c} for c in ("c1", "c2", "c3")]
    assert [s.starts for s in scenario.subtasks] == [(0.0, 117.0), (233.0,), (466.0, 583.0)]
    assert scenario.method.arbiter is ArbiterMode.NODE
    assert scenario.method.share_route is ShareRoute.DIRECT


@pytest.mark.parametrize("n", range(1, 8))
def test_paper_operators_share_a_seed_with_different_offsets(n: int) -> None:
    """The three operators of a group run the same tour with distinct offsets."""
    consoles = load_scenario(PAPER / f"group{n}.toml").consoles
    assert len({c.behaviour_seed for c in consoles}) == 1
    assert len({c.behaviour_params["offset_rad"] for c in consoles}) == 3


# --- helpers -----------------------------------------------------------------------


def test_bidirectional_key_expands_to_both_directions() -> None:
    """'c1<->c2' gives the same spec to c1->c2 and c2->c1."""
    spec = {"base_s": 3.0, "fluct_s": 0.5, "dist": "uniform"}
    links = parse_scenario(_with(links={"pairs": {"c1<->c2": spec}})).link_config()["links"]
    assert links["c1->c2"] == links["c2->c1"] == LinkSpec(3.0, 0.5, DelayDist.UNIFORM).to_dict()


def test_one_direction_wins_over_bidirectional() -> None:
    """An 'a->b' entry overrides that direction of an 'a<->b' entry."""
    pairs = {"c1<->c2": {"base_s": 3.0}, "c2->c1": {"base_s": 4.0}}
    links = parse_scenario(_with(links={"pairs": pairs})).link_config()["links"]
    assert (links["c1->c2"]["base_s"], links["c2->c1"]["base_s"]) == (3.0, 4.0)


def test_node_default_fills_every_party_to_and_from_s() -> None:
    """links.node fills console<->S and object<->S in both directions."""
    data = _with(links={"node": {"base_s": 0.1}})
    links = parse_scenario(data).link_config()["links"]
    for party in ("c1", "c2", "g1"):
        assert links[f"{party}->S"]["base_s"] == links[f"S->{party}"]["base_s"] == 0.1


def test_explicit_pair_wins_over_node_default() -> None:
    """A pair listed explicitly keeps its own spec instead of links.node."""
    data = _with(links={"node": {"base_s": 0.1}, "pairs": {"c1->S": {"base_s": 0.7}}})
    links = parse_scenario(data).link_config()["links"]
    assert (links["c1->S"]["base_s"], links["S->c1"]["base_s"]) == (0.7, 0.1)


def test_without_node_default_s_links_use_the_default() -> None:
    """With no links.node, S pairs are not listed and fall back to links.default."""
    data = _with(links={"default": {"base_s": 0.3}})
    config = parse_scenario(data).link_config()
    assert "c1->S" not in config["links"]
    assert LinkTable.from_config(config).spec("c1", "S").base_s == 0.3


def test_with_duration_scales_windows_and_starts() -> None:
    """with_duration(10) of a 100 s scenario scales windows and starts by 1/10."""
    short = parse_scenario(_minimal()).with_duration(10.0)
    assert short.duration_s == 10.0
    assert [(s.t_start, s.t_end) for s in short.subtasks] == [(0.0, 5.0), (5.0, 10.0)]
    assert short.subtasks[1].starts == (5.0, 7.5)
    assert short.subtasks[0].starts == (0.0,)


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 10_000.0))
def test_with_duration_always_yields_a_valid_scenario(duration_s: float) -> None:
    """Shortening or stretching group 4 keeps windows ordered and inside the duration."""
    scenario = load_scenario(PAPER / "group4.toml").with_duration(duration_s)
    assert scenario.subtasks[-1].t_end == duration_s
    assert scenario.links == load_scenario(PAPER / "group4.toml").links


def test_with_duration_refuses_a_non_positive_duration() -> None:
    """with_duration(0) raises ConfigError."""
    with pytest.raises(ConfigError, match="duration_s"):
        parse_scenario(_minimal()).with_duration(0.0)


def test_default_sequence_start_is_window_start() -> None:
    """Without sequence_starts a window starts one sequence at t_start."""
    assert parse_scenario(_minimal()).subtasks[0].starts == (0.0,)


def test_plant_seeds_are_deterministic_and_distinct() -> None:
    """Plant seeds depend on the scenario seed and object index only."""
    data = _with(objects=[{"id": "g1", "arm": "panda"}, {"id": "g2", "arm": "ur5"}], seed=3)
    a, b = parse_scenario(data), parse_scenario(copy.deepcopy(data))
    assert a.plant_config("g1").seed == b.plant_config("g1").seed
    assert a.plant_config("g1").seed != a.plant_config("g2").seed
    assert a.plant_config("g1").seed != parse_scenario(_minimal()).plant_config("g1").seed


def test_mismatch_none_gives_an_exact_plant() -> None:
    """mismatch = "none" builds Mismatch.none()."""
    data = _with(objects=[{"id": "g1", "arm": "panda", "mismatch": "none"}])
    assert parse_scenario(data).plant_config("g1").mismatch == Mismatch.none()


def test_behaviour_seed_is_derived_when_not_given() -> None:
    """Consoles without behaviour_seed get distinct seeds derived from the scenario seed."""
    scenario = parse_scenario(_minimal())
    assert scenario.behaviour_seed("c1") != scenario.behaviour_seed("c2")
    assert scenario.behaviour_seed("c1") == parse_scenario(_minimal()).behaviour_seed("c1")


def test_lookup_of_unknown_console_lists_known_ones() -> None:
    """console('c9') raises ConfigError naming the known consoles."""
    with pytest.raises(ConfigError, match=r"'c9'.*c1"):
        parse_scenario(_minimal()).console("c9")


def test_resolve_scenario_by_shipped_name() -> None:
    """'paper/group4' resolves to the shipped file; an unknown name lists the shipped ones."""
    assert resolve_scenario("paper/group4") == PAPER / "group4.toml"
    with pytest.raises(ConfigError, match=r"shipped scenarios: .*default"):
        resolve_scenario("no-such-scenario")


# --- invalid files ---------------------------------------------------------------


def test_unknown_key_is_named_with_valid_keys() -> None:
    """A misspelt console key names its path and lists the valid keys."""
    data = _minimal()
    data["consoles"][1]["weigth"] = 1.0
    with pytest.raises(ConfigError, match=_path("consoles[1].weigth: unknown key") + ".*weight"):
        parse_scenario(data)


def test_unknown_top_level_key_is_refused() -> None:
    """An unknown top-level table is refused."""
    with pytest.raises(ConfigError, match=_path("<dict>: metod: unknown key")):
        parse_scenario(_with(metod={}))


def test_k_p_below_one_is_refused() -> None:
    """k_p = 0.5 names method.k_p and the value."""
    with pytest.raises(ConfigError, match=_path("method.k_p: must be a number > 1") + ".*0.5"):
        parse_scenario(_with(method={"k_p": 0.5}))


def test_k_p_auto_is_accepted() -> None:
    """k_p = "auto" is kept as the string."""
    assert parse_scenario(_with(method={"k_p": "auto"})).method.k_p == "auto"


def test_unknown_arm_lists_available_arms() -> None:
    """An unknown arm names objects[0].arm and the available arms."""
    data = _with(objects=[{"id": "g1", "arm": "kuka"}])
    with pytest.raises(ConfigError, match=_path("objects[0].arm") + ".*panda.*'kuka'"):
        parse_scenario(data)


def test_unknown_behaviour_lists_choices() -> None:
    """An unknown behaviour names the key and the valid choices."""
    data = _minimal()
    data["consoles"][0]["behaviour"] = "dance"
    with pytest.raises(ConfigError, match=_path("consoles[0].behaviour") + ".*'waypoints'.*idle"):
        parse_scenario(data)


def test_unknown_estimator_lists_choices() -> None:
    """An unknown estimator names method.estimator and the valid policies."""
    with pytest.raises(ConfigError, match=_path("method.estimator") + ".*sliding_window_max"):
        parse_scenario(_with(method={"estimator": "mean"}))


def test_overlapping_subtasks_are_refused() -> None:
    """A window starting before the previous one ends names subtasks[1].t_start."""
    data = _minimal()
    data["subtasks"][1]["t_start"] = 40.0
    with pytest.raises(ConfigError, match=_path("subtasks[1].t_start: overlaps")):
        parse_scenario(data)


def test_subtask_past_duration_is_refused() -> None:
    """A window ending after duration_s names subtasks[1].t_end."""
    data = _minimal()
    data["subtasks"][1]["t_end"] = 120.0
    with pytest.raises(ConfigError, match=_path("subtasks[1].t_end") + ".*120"):
        parse_scenario(data)


def test_sequence_start_outside_window_is_refused() -> None:
    """A sequence start outside its window names its index."""
    data = _minimal()
    data["subtasks"][1]["sequence_starts"] = [50.0, 20.0]
    with pytest.raises(ConfigError, match=_path("subtasks[1].sequence_starts[1]")):
        parse_scenario(data)


def test_unknown_console_in_needs_is_refused() -> None:
    """needs naming an unknown console points at that key."""
    data = _minimal()
    data["subtasks"][0]["needs"]["c9"] = ["g1"]
    expected = _path("subtasks[0].needs.c9: unknown console; consoles: c1, c2")
    with pytest.raises(ConfigError, match=expected):
        parse_scenario(data)


def test_unknown_object_in_needs_is_refused() -> None:
    """needs naming an unknown object points at its list index."""
    data = _minimal()
    data["subtasks"][0]["needs"]["c1"] = ["g9"]
    expected = _path("subtasks[0].needs.c1[0]: unknown object") + ".*'g9'"
    with pytest.raises(ConfigError, match=expected):
        parse_scenario(data)


def test_ungroupable_subtask_is_refused() -> None:
    """A primary that does not need its object is refused by the grouping check."""
    data = _minimal()
    data["subtasks"][0]["needs"] = {"c1": ["g1"]}
    data["subtasks"][0]["primaries"] = {"g1": "c2"}
    with pytest.raises(ConfigError, match=_path("subtasks[0]: cannot be grouped")):
        parse_scenario(data)


@pytest.mark.parametrize("key", ["c1-g1", "c1=>g1", "c1->", "c1->c1", "c1 -> g1"])
def test_bad_link_key_is_refused(key: str) -> None:
    """A links.pairs key not of the form a->b / a<->b is named."""
    pattern = _path("links.pairs.") + f'"?{re.escape(key)}"?: link key'
    with pytest.raises(ConfigError, match=pattern):
        parse_scenario(_with(links={"pairs": {key: {}}}))


def test_link_to_unknown_party_is_refused() -> None:
    """A link key naming an unknown party lists the known ones."""
    with pytest.raises(ConfigError, match=_path('links.pairs."c1->g7": unknown party')):
        parse_scenario(_with(links={"pairs": {"c1->g7": {}}}))


def test_bidirectional_pair_given_twice_is_refused() -> None:
    """'c1<->c2' and 'c2<->c1' together are refused."""
    pairs: dict[str, dict[str, float]] = {"c1<->c2": {}, "c2<->c1": {}}
    with pytest.raises(ConfigError, match=_path('links.pairs."c2<->c1": repeats')):
        parse_scenario(_with(links={"pairs": pairs}))


def test_bad_link_spec_value_is_refused() -> None:
    """A link spec error names the pair and the field."""
    pairs = {"c1->g1": {"base_s": 1.0, "dist": "poisson"}}
    with pytest.raises(ConfigError, match=_path('links.pairs."c1->g1".dist') + ".*random_walk"):
        parse_scenario(_with(links={"pairs": pairs}))


def test_duplicate_id_is_refused() -> None:
    """An object id already used by a console is refused."""
    data = _with(objects=[{"id": "c2", "arm": "panda"}])
    with pytest.raises(ConfigError, match=_path("objects[0].id: already used by consoles[1]")):
        parse_scenario(data)


def test_node_id_is_reserved() -> None:
    """A console named 'S' is refused."""
    data = _minimal()
    data["consoles"][1]["id"] = "S"
    with pytest.raises(ConfigError, match=_path("consoles[1].id: 'S' is reserved")):
        parse_scenario(data)


def test_negative_weight_is_refused() -> None:
    """weight < 0 names consoles[0].weight."""
    data = _minimal()
    data["consoles"][0]["weight"] = -1.0
    with pytest.raises(ConfigError, match=_path("consoles[0].weight") + ".*-1.0"):
        parse_scenario(data)


def test_boolean_is_not_a_number() -> None:
    """duration_s = true is refused rather than read as 1."""
    with pytest.raises(ConfigError, match=_path("duration_s") + ".*True"):
        parse_scenario(_with(duration_s=True))


def test_every_error_is_reported() -> None:
    """Two bad keys give two lines, one per key."""
    data = _with(seed=-1, duration_s=-1.0)
    with pytest.raises(ConfigError) as info:
        parse_scenario(data)
    assert len(str(info.value).splitlines()) == 2


def test_error_names_the_file(tmp_path: Path) -> None:
    """load_scenario's errors start with the file path."""
    path = tmp_path / "bad.toml"
    path.write_text('name = "x"\nduration_s = 10.0\n[method]\nk_p = 0.5\n')
    with pytest.raises(ConfigError, match=_path(f"{path}: method.k_p")):
        load_scenario(path)


def test_invalid_toml_is_a_config_error(tmp_path: Path) -> None:
    """A file that is not TOML raises ConfigError naming the file."""
    path = tmp_path / "broken.toml"
    path.write_text("name = \n")
    with pytest.raises(ConfigError, match=_path(f"{path}: not valid TOML")):
        load_scenario(path)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    """A missing file raises ConfigError naming the file."""
    with pytest.raises(ConfigError, match="cannot read scenario file"):
        load_scenario(tmp_path / "nope.toml")
