"""Tests for mmteleop.messages: models, validation and the JSON codec."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from mmteleop.errors import MessageError, MMTeleopError
from mmteleop.messages import (
    MESSAGE_TYPES,
    Assignment,
    BaseMessage,
    Command,
    CommandSequence,
    DelayEcho,
    DelayProbe,
    DelayRow,
    Deny,
    DenyReason,
    ExecutionReport,
    ExecutionStatus,
    Grant,
    Group,
    GroupKind,
    GroupRoles,
    GroupTable,
    OperationRequest,
    Permission,
    PredictedTrajectory,
    Queued,
    Rejection,
    RejectReason,
    Release,
    Released,
    ReleaseReason,
    StateSample,
    SubtaskSchedule,
    decode,
    decode_as,
    encode,
    message_schema,
)

Q7 = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]


def _state() -> StateSample:
    return StateSample(
        object_id="g1",
        t_m=12.5,
        q=Q7,
        dq=[0.0] * 7,
        q_ref=Q7,
        dq_ref=[0.0] * 7,
        q_goal=Q7,
        t_ramp_end=12.55,
        last_seq_id="c1-3",
        last_index=4,
    )


def _sequence() -> CommandSequence:
    return CommandSequence(
        seq_id="c1-3",
        origin="c1",
        object_id="g1",
        commands=[
            Command(index=0, q=Q7, t_e=10.0, t_s=1.0, t_r=3.8, t_E=10.0, t_E_stable=10.4),
            Command(index=1, q=Q7, t_e=10.05),
        ],
        fused_from=["c2", "c3"],
        shared=True,
    )


def _assignment() -> Assignment:
    return Assignment(
        t_start=0.0, t_end=200.0, needs={"c1": ["g1"], "c2": ["g1"]}, primaries={"g1": "c1"}
    )


def _group() -> Group:
    return Group(
        group_id="G1",
        group_kind=GroupKind.MM_SS,
        consoles=["c1", "c2"],
        objects=["g1"],
        primary="c1",
    )


def _samples() -> list[BaseMessage]:
    """One populated instance of every message model."""
    probe = DelayProbe(sender="S", receiver="c1", probe_id=7, t_send=3.0)
    return [
        Command(index=3, q=Q7, t_e=2.0, t_s=0.5),
        _sequence(),
        _state(),
        PredictedTrajectory(
            console_id="c1",
            object_id="g1",
            seq_id="c1-3",
            t=[1.0, 1.05],
            q=[Q7, Q7],
            t_s=1.0,
            t_E_stable_pred=12.0,
        ),
        ExecutionReport(
            object_id="g1",
            seq_id="c1-3",
            index=0,
            status=ExecutionStatus.STABLE,
            t_r=3.8,
            t_E=10.0,
            t_E_stable=10.4,
        ),
        OperationRequest(console_id="c1", group_id="G1", object_ids=["g1"], t_s=0.2),
        Grant(
            console_id="c1",
            group_id="G1",
            object_ids=["g1"],
            t_s=2.0,
            lease_s=30.0,
            states=[_state()],
        ),
        Deny(
            console_id="c3",
            group_id="G1",
            reason=DenyReason.OBSERVER,
            detail="c3 observes G1",
            t_s=2.0,
        ),
        Queued(console_id="c2", group_id="G1", position=1, t_s=2.0),
        Release(console_id="c1", group_id="G1", t_s=50.0),
        Released(console_id="c1", group_id="G1", reason=ReleaseReason.LEASE_EXPIRED, t_s=51.0),
        Permission(object_id="g1", consoles=["c1"], t_s=2.0, serial=3),
        GroupRoles(
            group_id="G1",
            primary="c1",
            roles={"c1": "primary", "c2": "auxiliary"},
            k_p=2.0,
            tau_T_s=5.5,
            t_s=3.0,
        ),
        _group(),
        GroupTable(
            subtask_index=0,
            t_start=0.0,
            t_end=200.0,
            groups=[_group()],
            unhonoured=[("c3", "g1")],
        ),
        _assignment(),
        SubtaskSchedule(
            assignments=[
                _assignment(),
                Assignment(t_start=200.0, t_end=400.0, needs={"c2": ["g1"]}),
            ]
        ),
        probe,
        DelayEcho.answer(probe, t_recv=5.5, t_reply=5.6),
        DelayRow(
            console_id="c1",
            t_m=20.0,
            to_consoles={"c2": 3.0},
            to_objects={"g1": 2.75},
            from_objects={"g1": 6.0},
            to_node=0.5,
        ),
        Rejection(
            rejected_by="g1",
            console_id="c1",
            rejected_kind="command_sequence",
            seq_id="c1-3",
            index=1,
            reason=RejectReason.LATE,
            detail="arrived 0.2 s after t_e",
            late_by_s=0.2,
            t_s=10.25,
        ),
    ]


def _with(msg: BaseMessage, **changes: object) -> str:
    """JSON of ``msg`` with top-level fields replaced or added."""
    data = json.loads(encode(msg))
    data.update(changes)
    return json.dumps(data)


# ------------------------------------------------------------------ codec


def test_samples_cover_every_message_type() -> None:
    """The round-trip samples include every model of the union."""
    assert {type(m) for m in _samples()} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("msg", _samples(), ids=lambda m: type(m).__name__)
def test_round_trip(msg: BaseMessage) -> None:
    """decode(encode(m)) gives back an equal message of the same type."""
    back = decode(encode(msg))
    assert type(back) is type(msg)
    assert back == msg


@pytest.mark.parametrize("msg", _samples(), ids=lambda m: type(m).__name__)
def test_encoded_has_version_and_kind(msg: BaseMessage) -> None:
    """Every encoded message carries version 1 and its kind."""
    data = json.loads(encode(msg))
    assert data["version"] == 1
    assert data["kind"] == type(msg).model_fields["kind"].default


@given(
    q=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=9),
    t_e=st.floats(allow_nan=False, allow_infinity=False),
)
def test_command_floats_round_trip_exactly(q: list[float], t_e: float) -> None:
    """Any finite joint vector and time survive encode/decode bit for bit."""
    cmd = Command(index=0, q=q, t_e=t_e)
    assert decode(encode(cmd)) == cmd


@pytest.mark.parametrize("msg", _samples(), ids=lambda m: type(m).__name__)
def test_extra_field_rejected(msg: BaseMessage) -> None:
    """A field the model does not define is refused, naming it."""
    with pytest.raises(MessageError, match=r"surprise: Extra inputs are not permitted") as info:
        decode(_with(msg, surprise=1))
    assert info.value.field == "surprise"
    assert info.value.error_type == "extra_forbidden"


def test_unknown_kind_rejected() -> None:
    """A kind that no model has is refused, naming the kind field."""
    with pytest.raises(MessageError, match=r"kind: Input tag 'teleport'") as info:
        decode(_with(_state(), kind="teleport"))
    assert info.value.field == "kind"


def test_wrong_kind_for_fields_rejected() -> None:
    """A valid kind on another model's fields is refused, naming a missing field."""
    with pytest.raises(MessageError, match=r"invalid release: group_id: Field required"):
        decode(_with(_state(), kind="release"))


def test_missing_kind_rejected() -> None:
    """A message without a kind is refused, naming the kind field."""
    data = json.loads(encode(_state()))
    del data["kind"]
    with pytest.raises(MessageError, match=r"kind: Unable to extract tag"):
        decode(json.dumps(data))


def test_other_version_rejected() -> None:
    """A message of another schema version is refused, naming the version field."""
    with pytest.raises(MessageError, match=r"invalid state_sample: version: Input should be 1"):
        decode(_with(_state(), version=2))


def test_not_json_rejected() -> None:
    """Text that is not JSON is refused without a field."""
    with pytest.raises(MessageError, match=r"not valid JSON") as info:
        decode("{kind: command")
    assert info.value.field is None


def test_nan_in_nested_joint_vector_rejected_naming_field() -> None:
    """A NaN inside a sequence's command is refused with the full field path."""
    text = encode(_sequence()).replace("-0.3", "NaN", 1)
    with pytest.raises(MessageError, match=r"commands\[0\]\.q\[1\]: Input should be a finite"):
        decode(text)


def test_infinite_time_rejected_naming_field() -> None:
    """An infinite time stamp is refused, naming the field."""
    text = _with(Command(index=0, q=[0.0], t_e=1.0), t_e=float("inf"))
    with pytest.raises(MessageError, match=r"invalid command: t_e: Input should be a finite"):
        decode(text)


@pytest.mark.parametrize("field", ["q", "dq", "q_ref", "dq_ref", "q_goal"])
def test_nan_in_state_vector_rejected_on_construction(field: str) -> None:
    """Constructing a state sample with a NaN joint value fails, naming the field."""
    values = {name: list(Q7) for name in ("q", "dq", "q_ref", "dq_ref", "q_goal")}
    values[field][2] = math.nan
    with pytest.raises(ValidationError, match=rf"{field}\.2\n  Input should be a finite"):
        StateSample.model_validate({"object_id": "g1", "t_m": 0.0, **values})


def test_nan_in_predicted_row_rejected_on_construction() -> None:
    """A NaN in a predicted trajectory row fails, naming row and joint."""
    with pytest.raises(ValidationError, match=r"q\.1\.0\n  Input should be a finite"):
        PredictedTrajectory(
            console_id="c1",
            object_id="g1",
            seq_id="s",
            t=[0.0, 1.0],
            q=[[0.0], [math.nan]],
            t_s=0.0,
            t_E_stable_pred=1.0,
        )


def test_decode_error_is_project_and_value_error() -> None:
    """MessageError derives from the project root and from ValueError."""
    with pytest.raises(MessageError) as info:
        decode("[]")
    assert isinstance(info.value, MMTeleopError)
    assert isinstance(info.value, ValueError)


def test_encode_refuses_non_message() -> None:
    """encode refuses an object that is not a message model."""
    with pytest.raises(MessageError, match=r"cannot encode dict"):
        encode({"kind": "command"})  # type: ignore[arg-type]


def test_decode_as_checks_the_kind() -> None:
    """decode_as refuses a valid message of another kind."""
    with pytest.raises(MessageError, match=r"kind: expected 'grant', got 'state_sample'"):
        decode_as(encode(_state()), Grant)


def test_decode_as_returns_the_model() -> None:
    """decode_as returns the message when the kind matches."""
    assert decode_as(encode(_state()), StateSample) == _state()


def test_schema_lists_every_kind() -> None:
    """The JSON schema's discriminator maps every model's kind."""
    mapping = message_schema()["discriminator"]["mapping"]
    assert set(mapping) == {t.model_fields["kind"].default for t in MESSAGE_TYPES}


# ------------------------------------------------------------------ models


def test_models_are_frozen() -> None:
    """Assigning to a field of a message fails."""
    cmd = Command(index=0, q=[0.0], t_e=1.0)
    with pytest.raises(ValidationError, match="frozen"):
        cmd.t_e = 2.0


def test_sequence_needs_increasing_t_e() -> None:
    """A sequence whose t_e does not strictly increase is refused, naming the command."""
    with pytest.raises(ValidationError, match=r"commands\[1\]\.t_e \(1\.0\) is not after"):
        CommandSequence(
            seq_id="s",
            origin="c1",
            object_id="g1",
            commands=[Command(index=0, q=[0.0], t_e=1.0), Command(index=1, q=[0.0], t_e=1.0)],
            shared=False,
        )


def test_sequence_needs_commands() -> None:
    """An empty sequence is refused."""
    with pytest.raises(ValidationError, match=r"commands\n  List should have at least 1 item"):
        CommandSequence(seq_id="s", origin="c1", object_id="g1", commands=[], shared=False)


def test_sequence_needs_same_joint_count() -> None:
    """Commands of one sequence must have the same number of joints."""
    with pytest.raises(ValidationError, match=r"commands\[1\]\.q has 2 joints but commands\[0\]"):
        CommandSequence(
            seq_id="s",
            origin="c1",
            object_id="g1",
            commands=[Command(index=0, q=[0.0], t_e=1.0), Command(index=1, q=[0, 0], t_e=2.0)],
            shared=False,
        )


def test_state_vectors_need_same_length() -> None:
    """A state sample whose vectors differ in length is refused, naming the field."""
    with pytest.raises(ValidationError, match=r"dq has 1 joints but q has 7"):
        StateSample(object_id="g1", t_m=0.0, q=Q7, dq=[0.0], q_ref=Q7, dq_ref=Q7, q_goal=Q7)
    with pytest.raises(ValidationError, match=r"w has 2 joints but q has 7"):
        StateSample(
            object_id="g1", t_m=0.0, q=Q7, dq=Q7, q_ref=Q7, dq_ref=Q7, q_goal=Q7, w=[0.0, 0.0]
        )


def test_trajectory_needs_one_row_per_time() -> None:
    """A predicted trajectory with more times than rows is refused."""
    with pytest.raises(ValidationError, match=r"q has 1 rows but t has 2 entries"):
        PredictedTrajectory(
            console_id="c1",
            object_id="g1",
            seq_id="s",
            t=[0.0, 1.0],
            q=[[0.0]],
            t_s=0.0,
            t_E_stable_pred=1.0,
        )


def test_stable_report_needs_stable_stamp() -> None:
    """A 'stable' execution report without t_E_stable is refused."""
    with pytest.raises(ValidationError, match=r"status 'stable' needs t_E_stable"):
        ExecutionReport(
            object_id="g1", seq_id="s", index=0, status=ExecutionStatus.STABLE, t_r=1.0, t_E=2.0
        )


def test_party_id_must_be_plain() -> None:
    """A party id with spaces is refused."""
    with pytest.raises(ValidationError, match=r"console_id\n  String should match pattern"):
        Release(console_id="c 1", group_id="G1", t_s=0.0)


def test_group_kind_must_fit_sizes() -> None:
    """An SM/SS group with two objects is refused, naming the rule."""
    with pytest.raises(ValidationError, match=r"group_kind SM/SS does not fit 1 console"):
        Group(group_id="G1", group_kind=GroupKind.SM_SS, consoles=["c1"], objects=["g1", "g2"])


def test_mm_ss_group_needs_member_primary() -> None:
    """An MM/SS group whose primary is not a member is refused."""
    with pytest.raises(ValidationError, match=r"primary 'c9' of an MM/SS group must be one of"):
        Group(
            group_id="G1",
            group_kind=GroupKind.MM_SS,
            consoles=["c1", "c2"],
            objects=["g1"],
            primary="c9",
        )


def test_group_table_groups_must_be_disjoint() -> None:
    """A group table with an object in two groups is refused."""
    g1 = Group(group_id="G1", group_kind=GroupKind.SM_SS, consoles=["c1"], objects=["g1"])
    g2 = Group(group_id="G2", group_kind=GroupKind.SM_SS, consoles=["c2"], objects=["g1"])
    with pytest.raises(ValidationError, match=r"groups' objects lists 'g1' twice"):
        GroupTable(subtask_index=0, t_start=0.0, t_end=1.0, groups=[g1, g2])


def test_group_table_lookups() -> None:
    """GroupTable finds the group of a console and of an object."""
    table = GroupTable(subtask_index=0, t_start=0.0, t_end=1.0, groups=[_group()])
    assert table.group_of_console("c2") == _group()
    assert table.group_of_object("g1") == _group()
    assert table.group_of_console("c3") is None


def test_schedule_overlap_names_index() -> None:
    """Overlapping sub-task windows are refused, naming the bad index."""
    with pytest.raises(ValidationError, match=r"assignments\[2\] starts at 150\.0 before"):
        SubtaskSchedule(
            assignments=[
                Assignment(t_start=0.0, t_end=100.0, needs={"c1": ["g1"]}),
                Assignment(t_start=100.0, t_end=200.0, needs={"c1": ["g1"]}),
                Assignment(t_start=150.0, t_end=300.0, needs={"c1": ["g1"]}),
            ]
        )


def test_schedule_finds_subtask_at_time() -> None:
    """index_at returns the sub-task whose half-open window holds the time."""
    schedule = SubtaskSchedule(
        assignments=[
            Assignment(t_start=0.0, t_end=100.0, needs={"c1": ["g1"]}),
            Assignment(t_start=100.0, t_end=200.0, needs={"c2": ["g1"]}),
        ]
    )
    assert [schedule.index_at(t) for t in (0.0, 99.9, 100.0, 200.0)] == [0, 0, 1, None]


def test_assignment_window_must_be_positive() -> None:
    """An assignment whose window ends before it starts is refused."""
    with pytest.raises(ValidationError, match=r"t_end \(1\.0\) must be after t_start \(2\.0\)"):
        Assignment(t_start=2.0, t_end=1.0, needs={"c1": ["g1"]})


def test_echo_carries_probe_and_forward_delay() -> None:
    """An echo built from a probe copies it and gives the one-way delay."""
    probe = DelayProbe(sender="c1", receiver="g1", probe_id=3, t_send=10.0)
    echo = DelayEcho.answer(probe, t_recv=12.75, t_reply=12.8)
    assert (echo.sender, echo.receiver, echo.probe_id) == ("c1", "g1", 3)
    assert echo.forward_delay_s == pytest.approx(2.75)
    assert echo.return_delay_s(18.8) == pytest.approx(6.0)


def test_delay_row_refuses_negative_delay() -> None:
    """A negative delay in a delay row is refused, naming the entry."""
    with pytest.raises(ValidationError, match=r"to_objects\.g1\n  Input should be greater"):
        DelayRow(console_id="c1", t_m=0.0, to_objects={"g1": -1.0})


def test_late_rejection_needs_late_by() -> None:
    """A LATE rejection must say how late."""
    with pytest.raises(ValidationError, match=r"reason 'late' needs late_by_s"):
        Rejection(
            rejected_by="g1", console_id="c1", reason=RejectReason.LATE, detail="late", t_s=1.0
        )


def test_late_by_only_for_late() -> None:
    """late_by_s on a non-LATE rejection is refused."""
    with pytest.raises(ValidationError, match=r"late_by_s is only for reason 'late'"):
        Rejection(
            rejected_by="S",
            console_id="c1",
            reason=RejectReason.OBSERVER,
            detail="observer",
            late_by_s=1.0,
            t_s=1.0,
        )


def test_grant_lease_must_be_positive() -> None:
    """A grant with a zero lease is refused."""
    with pytest.raises(ValidationError, match=r"lease_s\n  Input should be greater than 0"):
        Grant(console_id="c1", group_id="G1", object_ids=["g1"], t_s=0.0, lease_s=0.0)


def test_queue_position_is_one_based() -> None:
    """Queue position 0 is refused."""
    with pytest.raises(ValidationError, match=r"position\n  Input should be greater than or"):
        Queued(console_id="c1", group_id="G1", position=0, t_s=0.0)


def test_request_object_ids_unique() -> None:
    """An operation request naming an object twice is refused."""
    with pytest.raises(ValidationError, match=r"object_ids lists 'g1' twice"):
        OperationRequest(console_id="c1", group_id="G1", object_ids=["g1", "g1"], t_s=0.0)


def test_group_roles_name_group_roles_only() -> None:
    """A role announcement names primary/auxiliary/observer, the primary as primary."""
    ok = {"group_id": "G1", "primary": "c1", "k_p": 2.0, "tau_T_s": 5.5, "t_s": 3.0}
    with pytest.raises(ValidationError, match="monitor"):
        GroupRoles(roles={"c1": "primary", "c2": "monitor"}, **ok)
    with pytest.raises(ValidationError, match="must have role 'primary'"):
        GroupRoles(roles={"c1": "auxiliary"}, **ok)
    with pytest.raises(ValidationError):
        GroupRoles(roles={"c1": "primary", "c2": "boss"}, **ok)
