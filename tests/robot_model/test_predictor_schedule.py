"""The fast predictor's setpoint schedule: batched inserts/removals keep its order."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.robot_model.dynamics import Mismatch
from mmteleop.robot_model.plant import Plant, PlantConfig
from mmteleop.robot_model.predictor import FastPredictor
from mmteleop.robot_model.predictor_data import Schedule

NQ = 2

# One operation: ("add", tick), ("extend", [ticks]) or ("remove", [key numbers]).
ops = st.lists(
    st.one_of(
        st.tuples(st.just("add"), st.integers(0, 40)),
        st.tuples(st.just("extend"), st.lists(st.integers(0, 40), max_size=6)),
        st.tuples(st.just("remove"), st.lists(st.integers(0, 30), max_size=4)),
    ),
    max_size=25,
)


@settings(max_examples=200, deadline=None)
@given(ops)
def test_schedule_matches_a_sorted_list_model(seq: list[tuple[str, object]]) -> None:
    """Whatever the mix of single adds, batch inserts and batch removals, the arrays
    stay ordered by (tick, insertion) and agree with a plain list model."""
    sched = Schedule(NQ)
    model: list[tuple[int, int, int]] = []  # (tick, insertion no, key)
    n_keys = 0
    order = 0
    for op, arg in seq:
        if op == "add":
            tick = int(arg)  # type: ignore[call-overload]
            sched.add(n_keys, tick, np.full(NQ, float(n_keys)))
            model.append((tick, order, n_keys))
            n_keys += 1
            order += 1
        elif op == "extend":
            ticks = list(arg)  # type: ignore[call-overload]
            keys = list(range(n_keys, n_keys + len(ticks)))
            goals = np.array([[float(k)] * NQ for k in keys]).reshape(len(keys), NQ)
            first = sched.extend(keys, np.array(ticks, dtype=np.int64), goals)
            assert first == (min(ticks) if ticks else None)
            for t, k in zip(ticks, keys, strict=True):
                model.append((t, order, k))
                order += 1
            n_keys += len(ticks)
        else:
            known = {k for _, _, k in model}
            gone = sched.remove_many(arg)  # type: ignore[arg-type]
            want = sorted(t for t, _, k in model if k in set(arg))  # type: ignore[call-overload]
            assert sorted(gone) == want
            model = [m for m in model if m[2] not in set(arg)]  # type: ignore[call-overload]
            assert len(model) == len(known) - len(want)
        model.sort()
        assert len(sched) == len(model)
        assert sched.ticks.tolist() == [t for t, _, _ in model]
        assert sched.goals[:, 0].tolist() == [float(k) for _, _, k in model]
        assert sched.keys_after(-1) == [k for _, _, k in model]


def test_extend_skips_known_and_repeated_keys() -> None:
    sched = Schedule(NQ)
    sched.add("a", 5, np.zeros(NQ))
    first = sched.extend(["a", "b", "b"], np.array([1, 3, 2]), np.ones((3, NQ)))
    assert first == 3
    assert sched.ticks.tolist() == [3, 5]
    assert sched.keys_after(-1) == ["b", "a"]


def test_batched_replace_equals_one_by_one() -> None:
    """replace_setpoints (own guesses -> shared commands, some guesses missing) gives
    the same prediction as replacing one setpoint at a time."""
    cfg = PlantConfig(mismatch=Mismatch.none(), noise_q=0.0, noise_dq=0.0)
    home = np.array(Plant(cfg).q)
    m0 = Plant(cfg).measure()
    own = [(0.05 * k, home + 0.002 * k) for k in range(1, 30)]
    shared = [(0.05 * k, home + 0.0025 * k) for k in range(10, 40)]  # overlaps, extends
    a, b = FastPredictor(cfg), FastPredictor(cfg)
    for fp in (a, b):
        fp.update(m0)
        fp.add_setpoints((("own", k + 1), t, q) for k, (t, q) in enumerate(own))
        fp.state_at(3.0)  # build part of the base first
    rows = [(("own", round(t / 0.05)), ("fused", round(t / 0.05)), t, q) for t, q in shared]
    a.replace_setpoints(rows)
    for old, new, t, q in rows:
        b.replace_setpoint(old, new, t, q)
    times = np.arange(0.0, 3.0, 0.05)
    np.testing.assert_allclose(a.predict(times).q, b.predict(times).q, atol=1e-12)
    assert a.schedule.keys_after(-1) == b.schedule.keys_after(-1)
    assert len(a.schedule) == 39  # 9 own guesses kept, 30 shared


def test_pruning_old_setpoints_changes_no_prediction(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A long stream of setpoints and measurements: the predictor drops executed
    setpoints (bounded schedule) and predicts exactly what an unpruned one does."""
    import mmteleop.robot_model.predictor as pred_mod
    from mmteleop.robot_model.executor import Executor

    cfg = PlantConfig()
    plant = Plant(cfg)
    ex = Executor(plant)
    home = np.array(plant.q)
    t = 0.05 * np.arange(1, 1201)
    items = [(float(tt), home + 0.2 * np.sin(tt / 3.0)) for tt in t]
    ex.submit("s", "c1", items, now=0.0)
    pruned, full = FastPredictor(cfg), FastPredictor(cfg)
    m0 = plant.measure()
    for fp in (pruned, full):
        fp.update(m0)
        fp.add_setpoints(((("s", i), tt, q) for i, (tt, q) in enumerate(items)))
    for k in range(1, 1100):
        ex.advance_to(0.05 * k)
        m = plant.measure()
        pruned.update(m)
        pruned.state_at(m.t_m)  # updates are lazy: anchor now
        monkeypatch.setattr(pred_mod, "PRUNE_AT", 10**9)
        full.update(m)
        full.state_at(m.t_m)
        monkeypatch.setattr(pred_mod, "PRUNE_AT", 256)
        if k % 50 == 0:
            ahead = m.t_m + np.array([0.0, 0.5, 2.0, 5.0])
            np.testing.assert_allclose(pruned.predict(ahead).q, full.predict(ahead).q, atol=1e-12)
    assert len(full.schedule) == 1200
    assert len(pruned.schedule) < 1200 - 800  # executed setpoints were dropped
