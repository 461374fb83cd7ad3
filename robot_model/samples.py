"""A measurement as a state-sample message, and a sample as the predictor's measurement.

The arm's site sends each :class:`~mmteleop.robot_model.plant.Measurement` as a
:class:`~mmteleop.messages.StateSample` (lists of floats, the wire form); every console
of the group, and the node, turns it back into read-only arrays for its predictor.
One sample reaches several receivers, the last a loop delay after the first, so a
conversion is kept for the latest samples (20 s of 20 Hz samples of several arms),
keyed by identity: an entry holds its sample, so the id cannot be reused while cached.
A sample made in this process by :func:`sample_of` is filed with the measurement it was
made from, whose arrays hold the same floats, so an in-process receiver (the virtual
runtime) converts nothing; a sample decoded from the wire is converted once.
"""

from __future__ import annotations

import threading

from mmteleop.checks import readonly
from mmteleop.messages import StateSample
from mmteleop.robot_model.plant import Measurement

_CONVERTED: dict[int, tuple[StateSample, Measurement]] = {}
_CONVERTED_MAX = 2048
_CONVERTED_LOCK = threading.Lock()


def _remember(s: StateSample, m: Measurement) -> None:
    with _CONVERTED_LOCK:
        if len(_CONVERTED) >= _CONVERTED_MAX:
            del _CONVERTED[next(iter(_CONVERTED))]
        _CONVERTED[id(s)] = (s, m)


def sample_of(
    object_id: str, m: Measurement, last_seq_id: str | None, last_index: int | None
) -> StateSample:
    """Measurement ``m`` of object ``object_id`` as the message its site sends (with the
    last executed command, if any); :func:`measurement_of` of it gives ``m`` back."""
    s = StateSample(
        object_id=object_id,
        t_m=m.t_m,
        q=m.q.tolist(),
        dq=m.dq.tolist(),
        q_ref=m.q_ref.tolist(),
        dq_ref=m.dq_ref.tolist(),
        q_goal=m.q_goal.tolist(),
        t_ramp_end=m.t_ramp_end,
        w=m.w.tolist(),
        last_seq_id=last_seq_id,
        last_index=last_index,
    )
    _remember(s, m)
    return s


def measurement_of(s: StateSample) -> Measurement:
    """The predictor's view of a state sample (read-only arrays, shared between callers)."""
    with _CONVERTED_LOCK:
        hit = _CONVERTED.get(id(s))
    if hit is not None and hit[0] is s:
        return hit[1]
    w = s.w if s.w is not None else [0.0] * len(s.q)
    rows = readonly([s.q, s.dq, s.q_ref, s.dq_ref, s.q_goal, w])  # one conversion, row views
    m = Measurement.of_rows(s.t_m, rows, s.t_ramp_end if s.t_ramp_end is not None else s.t_m)
    _remember(s, m)
    return m
