"""Tests of the recorded trace and the paper's metrics, on synthetic traces with known answers."""

from __future__ import annotations

import csv
import json
from dataclasses import fields
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mmteleop.errors import ConfigError
from mmteleop.scenarios.schema.trace import ConsoleSample, Trace
from mmteleop.scenarios.schema.trace_frozen import RAD_TO_MDEG, FrozenTrace, Period, load_npz
from mmteleop.scenarios.scoring.metrics import ConsoleMetrics, RunMetrics, compute_metrics
from mmteleop.scenarios.scoring.metrics_io import metrics_tables, metrics_text, write_metrics
from mmteleop.scenarios.scoring.peaks import find_peaks

DT_S = 0.05
NQ = 7
PAPER_CONSOLE_KEYS = {
    "console",
    "R",
    "E_signed_mdeg",
    "E_abs_mdeg",
    "E_ma_abs_mdeg",
    "E_p_mdeg",
    "t_p_s",
    "late",
    "rejected",
    "fused",
    "naive_E_abs_mdeg",
    "noshare_E_abs_mdeg",
}
THREE_PERIODS = ((0.0, 10.0, "c1"), (10.0, 20.0, "c2"), (20.0, 30.0, "c3"))


def _joints(err_mdeg: npt.ArrayLike, nq: int = NQ) -> np.ndarray:
    err = np.asarray(err_mdeg, dtype=np.float64)
    return np.repeat(err[:, None], nq, axis=1) if err.ndim == 1 else err


def _trace(
    err_mdeg: npt.ArrayLike,
    *,
    naive_mdeg: npt.ArrayLike | None = None,
    noshare_mdeg: npt.ArrayLike | None = None,
    predicted: npt.ArrayLike | None = None,
    periods: tuple[tuple[float, float, str | None], ...] = (),
    base_rad: float = 0.3,
) -> Trace:
    """One console c1 predicting g1, with the given per-sample errors [mdeg]."""
    err = _joints(err_mdeg)
    n, nq = err.shape
    naive = None if naive_mdeg is None else _joints(naive_mdeg, nq)
    noshare = None if noshare_mdeg is None else _joints(noshare_mdeg, nq)
    mask = np.ones(n, bool) if predicted is None else np.asarray(predicted, bool)
    trace = Trace("synthetic", 7, max(n * DT_S, DT_S), ["c1", "c2", "c3"], {"g1": nq})
    q = np.linspace(-base_rad, base_rad, nq)
    for k in range(n):
        sample = ConsoleSample(
            "g1",
            q + err[k] / RAD_TO_MDEG if mask[k] else None,
            None if naive is None else q + naive[k] / RAD_TO_MDEG,
            None if noshare is None else q + noshare[k] / RAD_TO_MDEG,
        )
        trace.add_sample(k * DT_S, {"g1": q}, {"c1": sample})
    trace.set_periods(periods)
    return trace


def _c1(trace: Trace, **kwargs: float) -> ConsoleMetrics:
    return compute_metrics(trace.freeze(), **kwargs).console("c1")


def _t(n: int) -> np.ndarray:
    return np.arange(n) * DT_S


def _excursion(t: np.ndarray, t_peak_s: float, peak_mdeg: float, slope_mdeg_s: float) -> np.ndarray:
    """A triangle from 1 mdeg, rising over 2 s to ``peak_mdeg``, falling at ``slope_mdeg_s``."""
    t_end = t_peak_s + (peak_mdeg - 1.0) / slope_mdeg_s
    return np.interp(t, [t_peak_s - 2.0, t_peak_s, t_end], [1.0, peak_mdeg, 1.0])


def _full_trace() -> FrozenTrace:
    """Two consoles, two objects of different joint counts, delays, counts and periods."""
    trace = Trace("full", 3, 1.0, ["c1", "c2"], {"g1": 7, "g2": 6})
    for k in range(20):
        q1 = np.full(7, 0.01 * k)
        q2 = np.full(6, -0.02 * k)
        c1 = ConsoleSample("g1" if k < 10 else "g2", (q1 if k < 10 else q2) + 1e-4, None, None)
        c2 = ConsoleSample("g2", q2 - 2e-4, q2, q2 + 1e-3) if k >= 5 else ConsoleSample()
        trace.add_sample(0.1 * k, {"g1": q1, "g2": q2}, {"c1": c1, "c2": c2})
    trace.add_delay("c1", 0.5, 3.0, 6.0, 11.0)
    trace.add_delay("c1", 1.0, None, 6.0, 11.0)
    trace.add_count("c2", "fused", 4)
    trace.set_periods([(0.0, 1.0, "c1"), Period(1.0, 2.0, "c2")], sequence_starts_s=[0.0, 1.0])
    return trace.freeze()


# --- Trace -----------------------------------------------------------------------


def test_error_is_mean_over_joints_against_the_predicted_object() -> None:
    """err_rad uses the true angles of the object the console predicts at each sample."""
    c1 = _full_trace().console("c1")
    np.testing.assert_allclose(c1.err_rad, 1e-4, rtol=1e-9)
    assert list(c1.object_idx) == [0] * 10 + [1] * 10


def test_missing_prediction_is_nan() -> None:
    """A console without a prediction has NaN errors at that sample."""
    c2 = _full_trace().console("c2")
    assert np.all(np.isnan(c2.err_rad[:5])) and np.all(np.isfinite(c2.err_rad[5:]))


def test_frozen_arrays_are_read_only() -> None:
    """Frozen arrays refuse writes."""
    with pytest.raises(ValueError, match="read-only"):
        _full_trace().console("c1").err_rad[0] = 0.0


def test_non_increasing_time_is_refused() -> None:
    """A sample time that does not increase raises."""
    trace = _trace([1.0, 1.0])
    with pytest.raises(ConfigError, match="must increase"):
        trace.add_sample(0.0, {"g1": np.zeros(NQ)})


def test_off_grid_time_is_refused() -> None:
    """A sample off the fixed grid raises."""
    trace = _trace([1.0, 1.0])
    with pytest.raises(ConfigError, match="off the fixed grid"):
        trace.add_sample(0.2, {"g1": np.zeros(NQ)})


def test_wrong_joint_count_is_refused_and_trace_unchanged() -> None:
    """A q_hat of the wrong length raises and appends nothing."""
    trace = _trace([1.0])
    with pytest.raises(ConfigError, match="joints"):
        trace.add_sample(DT_S, {"g1": np.zeros(NQ)}, {"c1": ConsoleSample("g1", np.zeros(3))})
    assert len(trace) == 1


def test_missing_object_truth_is_refused() -> None:
    """q_true must name every object."""
    trace = Trace("s", 1, 1.0, ["c1"], {"g1": 2, "g2": 2})
    with pytest.raises(ConfigError, match="missing \\['g2'\\]"):
        trace.add_sample(0.0, {"g1": np.zeros(2)})


def test_unknown_console_is_refused() -> None:
    """A sample for a console the trace does not have raises."""
    trace = _trace([1.0])
    with pytest.raises(ConfigError, match="unknown console 'c9'"):
        trace.add_sample(DT_S, {"g1": np.zeros(NQ)}, {"c9": ConsoleSample()})


def test_vector_without_object_is_refused() -> None:
    """A ConsoleSample cannot carry q_hat without an object id."""
    with pytest.raises(ConfigError, match="without object_id"):
        ConsoleSample(None, np.zeros(3))


def test_unknown_counter_is_refused() -> None:
    """Counters are limited to the documented names."""
    with pytest.raises(ConfigError, match="unknown counter 'lost'"):
        _trace([1.0]).add_count("c1", "lost")


def test_negative_delay_is_refused() -> None:
    """A negative measured delay raises."""
    with pytest.raises(ConfigError, match="tau_u_s"):
        _trace([1.0]).add_delay("c1", 0.0, 1.0, -1.0, 1.0)


def test_overlapping_periods_are_refused() -> None:
    """Periods must be sorted and disjoint."""
    with pytest.raises(ConfigError, match="disjoint"):
        _trace([1.0]).set_periods([(0.0, 2.0, "c1"), (1.0, 3.0, "c2")])


def test_joint_count_learned_from_first_sample() -> None:
    """With object ids only, the joint count comes from the first q_true."""
    trace = Trace("s", 1, 1.0, ["c1"], ["g1"])
    trace.add_sample(0.0, {"g1": np.zeros(4)})
    assert trace.freeze().joint_counts["g1"] == 4


def test_npz_round_trip(tmp_path: Path) -> None:
    """save_npz then load_npz gives the same data and the same derived errors."""
    before = _full_trace()
    after = load_npz(before.save_npz(tmp_path / "trace.npz"))
    assert (after.scenario, after.seed, after.duration_s) == ("full", 3, 1.0)
    assert after.consoles == before.consoles and after.objects == before.objects
    assert dict(after.joint_counts) == {"g1": 7, "g2": 6}
    assert after.periods == before.periods
    assert after.sequence_starts_s == (0.0, 1.0)
    np.testing.assert_array_equal(after.t_s, before.t_s)
    for obj in before.objects:
        np.testing.assert_array_equal(after.q_true_rad[obj], before.q_true_rad[obj])
    for cid in before.consoles:
        a, b = after.console(cid), before.console(cid)
        assert dict(a.counts) == dict(b.counts)
        for f in fields(a):
            if f.name not in ("console", "counts"):
                np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
    assert compute_metrics(after) == compute_metrics(before)


def test_load_npz_refuses_other_files(tmp_path: Path) -> None:
    """An npz that is not a trace raises ConfigError."""
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(ConfigError, match="not a readable trace"):
        load_npz(path)


def test_errors_csv_has_a_row_per_console_and_sample(tmp_path: Path) -> None:
    """errors_csv writes mdeg errors, empty where nothing is scored."""
    path = _full_trace().errors_csv(tmp_path / "errors.csv")
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 20
    c2 = [r for r in rows if r["console"] == "c2"]
    assert c2[0]["e_abs_mdeg"] == "" and c2[0]["object"] == ""
    assert float(c2[5]["e_signed_mdeg"]) == pytest.approx(-2e-4 * RAD_TO_MDEG)
    assert float(c2[5]["noshare_abs_mdeg"]) == pytest.approx(1e-3 * RAD_TO_MDEG)


# --- Errors ----------------------------------------------------------------------


def test_constant_error_gives_that_error_everywhere() -> None:
    """A constant 1 mdeg error gives E = 1 signed and absolute and E_ma = 1 in each period."""
    cm = _c1(_trace(np.ones(601), periods=THREE_PERIODS))
    assert cm.e_signed_mdeg == pytest.approx(1.0)
    assert cm.e_abs_mdeg == pytest.approx(1.0)
    assert cm.e_ma_abs_mdeg == pytest.approx((1.0, 1.0, 1.0))
    assert cm.e_ma_signed_mdeg == pytest.approx((1.0, 1.0, 1.0))


def test_opposite_sign_joints_cancel_in_signed_error() -> None:
    """Joints with opposite errors give signed E = 0 and absolute E > 0."""
    err = np.tile([2.0, -2.0], (50, 1))
    cm = _c1(_trace(err))
    assert cm.e_signed_mdeg == pytest.approx(0.0, abs=1e-9)
    assert cm.e_abs_mdeg == pytest.approx(2.0)


def test_per_period_split() -> None:
    """E_ma averages each period separately; the last period takes its end sample."""
    t = _t(601)
    err = np.select([t < 10.0, t < 20.0], [-1.0, 2.0], -3.0)
    cm = _c1(_trace(err, periods=THREE_PERIODS))
    assert cm.e_ma_signed_mdeg == pytest.approx((-1.0, 2.0, -3.0))
    assert cm.e_ma_abs_mdeg == pytest.approx((1.0, 2.0, 3.0))


def test_period_without_samples_is_none() -> None:
    """A period with no scored sample has E_ma None."""
    cm = _c1(_trace(np.ones(10), periods=((0.0, 0.5, "c1"), (100.0, 200.0, "c2"))))
    assert cm.e_ma_abs_mdeg == (pytest.approx(1.0), None)


def test_samples_without_prediction_are_excluded() -> None:
    """Samples before the first prediction do not count."""
    err = np.where(np.arange(200) < 100, 900.0, 2.0)
    cm = _c1(_trace(err, predicted=np.arange(200) >= 100))
    assert cm.e_abs_mdeg == pytest.approx(2.0)
    assert cm.e_p_mdeg == pytest.approx(2.0)
    assert cm.n_samples == 100


def test_warmup_excludes_first_seconds() -> None:
    """warmup_s drops the samples of the first seconds."""
    err = np.where(_t(200) < 2.0, 500.0, 1.0)
    cm = _c1(_trace(err), warmup_s=2.0)
    assert cm.e_abs_mdeg == pytest.approx(1.0)
    assert cm.e_p_mdeg == pytest.approx(1.0)


def test_console_without_samples_has_no_errors() -> None:
    """A console that never predicts has None errors and zero samples."""
    cm = compute_metrics(_trace(np.ones(10)).freeze()).console("c2")
    assert (cm.e_abs_mdeg, cm.e_p_mdeg, cm.t_p_s, cm.n_samples) == (None, None, None, 0)


# --- Peaks -----------------------------------------------------------------------


def test_single_excursion_peak_and_settle_time() -> None:
    """A triangle to 200 mdeg falling at 50 mdeg/s: E_p = 200, t_p = (200-50)/50 s."""
    t = _t(400)
    cm = _c1(_trace(_excursion(t, 5.0, 200.0, 50.0)))
    assert cm.e_p_mdeg == pytest.approx(200.0)
    assert cm.t_p_s == pytest.approx(3.0, abs=DT_S)
    assert cm.n_peaks == 1


def test_large_peak_settles_at_its_fraction() -> None:
    """Above threshold/fraction the settle level is fraction * peak: (1000-100)/100 s."""
    cm = _c1(_trace(_excursion(_t(600), 5.0, 1000.0, 100.0)))
    assert cm.t_p_s == pytest.approx(9.0, abs=DT_S)


def test_two_excursions_give_mean_settle_time() -> None:
    """t_p is the mean of the excursions' settle times (3.0 s and 2.5 s)."""
    t = _t(600)
    err = np.maximum(_excursion(t, 5.0, 200.0, 50.0), _excursion(t, 20.0, 300.0, 100.0))
    cm = _c1(_trace(err))
    assert cm.n_peaks == 2
    assert cm.settle_times_s == pytest.approx((3.0, 2.5), abs=DT_S)
    assert cm.t_p_s == pytest.approx(2.75, abs=DT_S)
    assert cm.e_p_mdeg == pytest.approx(300.0)


def test_no_excursion_gives_no_settle_time() -> None:
    """An error below the threshold has no peaks and t_p None."""
    cm = _c1(_trace(np.full(100, 40.0)))
    assert (cm.n_peaks, cm.t_p_s) == (0, None)


def test_unsettled_excursion_is_counted_not_averaged() -> None:
    """An excursion still up at the end counts as unsettled and gives no t_p."""
    cm = _c1(_trace(np.linspace(1.0, 200.0, 100)))
    assert (cm.n_peaks, cm.n_peaks_unsettled, cm.t_p_s) == (1, 1, None)


def test_peak_threshold_is_a_parameter() -> None:
    """A lower threshold turns a 40 mdeg bump into a peak."""
    err = np.interp(_t(200), [0.0, 2.0, 4.0], [1.0, 40.0, 1.0])
    assert _c1(_trace(err), peak_threshold_mdeg=10.0).n_peaks == 1


def test_find_peaks_interpolates_the_crossing() -> None:
    """The settle crossing is interpolated between the samples around it."""
    (peak,) = find_peaks([0.0, 1.0, 2.0], [100.0, 80.0, 0.0], threshold_mdeg=50.0)
    assert peak.settle_time_s == pytest.approx(1.375)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"peak_threshold_mdeg": 0.0}, "peak_threshold_mdeg"),
        ({"settle_fraction": 1.0}, "settle_fraction"),
        ({"warmup_s": -1.0}, "warmup_s"),
    ],
)
def test_bad_parameters_are_refused(kwargs: dict[str, float], match: str) -> None:
    """Out-of-range metric parameters raise ConfigError."""
    with pytest.raises(ConfigError, match=match):
        compute_metrics(_trace([1.0]).freeze(), **kwargs)


# --- Delays, counts, baselines ---------------------------------------------------


def test_delay_ratio_is_mean_of_ratios() -> None:
    """R is the mean of tau_c / (tau_u + tau_d): (1/2 + 1/4) / 2, not 2/6."""
    trace = _trace([1.0])
    trace.add_delay("c1", 0.0, 1.0, 1.0, 1.0)
    trace.add_delay("c1", 1.0, 1.0, 3.0, 1.0)
    trace.add_delay("c1", 2.0, None, 3.0, 1.0)
    assert _c1(trace).r == pytest.approx(0.375)


def test_no_delay_observation_gives_no_ratio() -> None:
    """Without delay observations R is None."""
    assert _c1(_trace([1.0])).r is None


def test_counts_are_reported() -> None:
    """late, rejected, fused and sent come from the trace's counters."""
    trace = _trace([1.0])
    for name, n in (("late", 2), ("rejected", 3), ("fused", 5), ("sent", 7)):
        trace.add_count("c1", name, n)
    cm = _c1(trace)
    assert (cm.late, cm.rejected, cm.fused, cm.sent) == (2, 3, 5, 7)


def test_baselines_use_the_same_definitions() -> None:
    """naive and no-sharing errors are scored like q_hat."""
    cm = _c1(_trace(np.ones(50), naive_mdeg=np.full(50, 5.0), noshare_mdeg=np.full(50, -3.0)))
    assert (cm.naive_e_abs_mdeg, cm.naive_e_p_mdeg) == (pytest.approx(5.0), pytest.approx(5.0))
    assert cm.noshare_e_abs_mdeg == pytest.approx(3.0)
    assert cm.noshare_e_signed_mdeg == pytest.approx(-3.0)


def test_baselines_are_scored_on_the_consoles_samples() -> None:
    """Baseline samples where the console has no prediction do not count."""
    naive = np.where(np.arange(200) < 100, 100.0, 5.0)
    cm = _c1(_trace(np.ones(200), naive_mdeg=naive, predicted=np.arange(200) >= 100))
    assert cm.naive_e_abs_mdeg == pytest.approx(5.0)


def test_missing_baseline_is_none() -> None:
    """A baseline never recorded gives None."""
    assert _c1(_trace(np.ones(10))).noshare_e_abs_mdeg is None


# --- Output ----------------------------------------------------------------------


def _run_metrics() -> RunMetrics:
    trace = _trace(_excursion(_t(601), 5.0, 200.0, 50.0), periods=THREE_PERIODS)
    trace.add_delay("c1", 1.0, 3.0, 6.0, 11.0)
    return compute_metrics(trace.freeze())


def test_json_has_the_papers_keys() -> None:
    """metrics.json carries every metric of the paper, E_ma one entry per period."""
    doc = _run_metrics().to_json_dict()
    assert {"scenario", "seed", "duration_s", "consoles"} <= set(doc)
    for entry in doc["consoles"]:
        assert set(entry) >= PAPER_CONSOLE_KEYS
        assert len(entry["E_ma_abs_mdeg"]) == 3


def test_json_names_every_field() -> None:
    """Every ConsoleMetrics field has a JSON key."""
    entry = _run_metrics().consoles[0].to_json_dict()
    assert len(entry) == len(fields(ConsoleMetrics))


def test_json_round_trip(tmp_path: Path) -> None:
    """write_metrics then RunMetrics.from_json_dict gives equal metrics, in strict JSON."""
    metrics = _run_metrics()
    json_path, _ = write_metrics(metrics, tmp_path / "out")

    def _refuse(name: str) -> float:
        raise AssertionError(f"non-standard JSON constant {name}")

    doc = json.loads(json_path.read_text(), parse_constant=_refuse)
    assert doc["consoles"][1]["E_abs_mdeg"] is None
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text(encoding="utf-8"))
    assert RunMetrics.from_json_dict(doc) == metrics


def test_csv_round_trip(tmp_path: Path) -> None:
    """metrics.csv has one flat row per console with the JSON's values."""
    metrics = _run_metrics()
    _, csv_path = write_metrics(metrics, tmp_path)
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["console"] for r in rows] == ["c1", "c2", "c3"]
    c1, c2 = rows[0], rows[1]
    cm = metrics.console("c1")
    assert float(c1["E_abs_mdeg"]) == cm.e_abs_mdeg
    assert float(c1["R"]) == cm.r
    assert [float(c1[f"E_ma_{i}"]) for i in (1, 2, 3)] == list(cm.e_ma_abs_mdeg)
    assert float(c1["t_p_s"]) == cm.t_p_s
    assert int(c1["late"]) == 0
    assert c2["E_abs_mdeg"] == "" and c2["E_ma_1"] == ""


def test_metrics_tables_fit_an_80_column_terminal() -> None:
    """The CLI table has a column per console, a row per metric and period, and renders
    in 80 columns without cutting a cell."""
    from rich.console import Console

    (table,) = metrics_tables(_run_metrics())
    assert [str(c.header) for c in table.columns][1:] == ["c1", "c2", "c3"]
    labels = [str(c) for c in table.columns[0]._cells]
    assert "|E| period 2 (c2 primary)" in labels
    con = Console(width=80, record=True, color_system=None)
    con.print(table)
    text = con.export_text()
    assert "…" not in text and max(len(line) for line in text.splitlines()) <= 80


def test_metrics_text_gives_the_json_and_csv_documents() -> None:
    """--format json prints metrics.json; csv prints metrics.csv; others are refused."""
    m = _run_metrics()
    assert json.loads(metrics_text(m, "json"))["consoles"][0]["console"] == "c1"
    assert metrics_text(m, "csv").splitlines()[0].startswith("scenario,seed,duration_s")
    with pytest.raises(ConfigError, match="formats: table, json, csv"):
        metrics_text(m, "yaml")


# --- Properties ------------------------------------------------------------------

_ERRORS = hnp.arrays(
    np.float64,
    st.tuples(st.integers(1, 30), st.integers(1, 7)),
    elements=st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False),
)


@settings(max_examples=40, deadline=None)
@given(_ERRORS)
def test_abs_error_bounds_signed_error(err: np.ndarray) -> None:
    """E_abs >= |E_signed| for any errors."""
    cm = _c1(_trace(err))
    assert cm.e_abs_mdeg is not None and cm.e_signed_mdeg is not None
    assert cm.e_abs_mdeg >= abs(cm.e_signed_mdeg) - 1e-9


@settings(max_examples=40, deadline=None)
@given(_ERRORS, st.floats(0.1, 10.0))
def test_scaling_errors_scales_metrics(err: np.ndarray, k: float) -> None:
    """Scaling every error by k > 0 scales E_signed, E_abs and E_p by k."""
    one = _c1(_trace(err, base_rad=0.0))
    scaled = _c1(_trace(k * err, base_rad=0.0))
    for name in ("e_signed_mdeg", "e_abs_mdeg", "e_p_mdeg"):
        a, b = getattr(one, name), getattr(scaled, name)
        assert b == pytest.approx(k * a, rel=1e-9, abs=1e-9), name


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("as_array", [True, False])
def test_console_sample_refuses_non_finite_vectors(bad: float, as_array: bool) -> None:
    """A NaN or infinite angle is refused whether it comes as a float64 array (the
    runner's predictions, checked without numpy's reduction) or as a list; the
    stored vector is a read-only copy."""
    q = [0.1, 0.2, bad, 0.4]
    with pytest.raises(ConfigError, match="q_hat must be finite"):
        ConsoleSample("g1", np.array(q) if as_array else q, None, None)
    ok = np.array([0.1, 0.2, 0.3])
    s = ConsoleSample("g1", ok, None, None)
    assert s.q_hat is not None and s.q_hat is not ok and not s.q_hat.flags.writeable
    ok[0] = 9.0
    assert s.q_hat[0] == 0.1
