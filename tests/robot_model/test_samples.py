"""A measurement as a state-sample message and back (robot_model/samples.py)."""

from __future__ import annotations

import numpy as np

from mmteleop.messages import StateSample
from mmteleop.robot_model.plant import Measurement, Plant, PlantConfig
from mmteleop.robot_model.samples import measurement_of, sample_of


def _measured() -> Measurement:
    plant = Plant(PlantConfig(seed=3))  # noisy q and dq: the floats are not round numbers
    plant.run(50)
    return plant.measure()


def _same(a: Measurement, b: Measurement) -> None:
    assert a.t_m == b.t_m and a.t_ramp_end == b.t_ramp_end
    for name in ("q", "dq", "q_ref", "dq_ref", "q_goal", "w"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype == np.float64 and not x.flags.writeable
        assert np.array_equal(x, y), name


def test_a_sample_made_here_gives_back_its_measurement() -> None:
    m = _measured()
    s = sample_of("g1", m, "s1", 4)
    assert (s.object_id, s.last_seq_id, s.last_index) == ("g1", "s1", 4)
    assert measurement_of(s) is m  # nothing converted in the same process


def test_a_sample_from_the_wire_converts_to_the_same_floats() -> None:
    m = _measured()
    wire = StateSample.model_validate_json(sample_of("g1", m, None, None).model_dump_json())
    got = measurement_of(wire)
    _same(got, m)
    assert measurement_of(wire) is got  # converted once, then shared


def test_a_sample_without_controller_extras_holds_at_its_time() -> None:
    s = StateSample(object_id="g1", t_m=2.5, q=[0.1, 0.2], dq=[0.0, 0.0], q_ref=[0.1, 0.2],
                    dq_ref=[0.0, 0.0], q_goal=[0.1, 0.2])  # fmt: skip
    m = measurement_of(s)
    assert m.t_ramp_end == 2.5 and m.w.tolist() == [0.0, 0.0]
