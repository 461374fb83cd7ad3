"""Tests for mmteleop.console.rules.roles: Eqs. 20-22 and 27 (Eqs. 12 and 23 run in
mmteleop.console.agent.timing: tests/console/test_timing.py)."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from mmteleop.console.rules.roles import assign_roles, assign_roles_system, classify
from mmteleop.console.rules.threshold import (
    admissible_k_p,
    k_p_bounds,
    k_p_bounds_system,
    tau_threshold,
)
from mmteleop.errors import ConfigError
from mmteleop.messages import GroupRole

# The paper's group 4 (Table 1/2): c1 primary, uplink 2.75 s, c1->c2 3 s, c1->c3 6 s.
G4_TAU_PU_S = 2.75
G4_TAU_P_TO_S = {"c2": 3.0, "c3": 6.0}


# ------------------------------------------------------------------ Eq. 21


def test_tau_threshold_is_k_p_times_uplink() -> None:
    """Eq. 21: tau_T = k_p * tau_p^u."""
    assert tau_threshold(3.0, 2.75) == pytest.approx(8.25)


def test_tau_threshold_rejects_zero_uplink() -> None:
    """A zero uplink delay is refused, naming the value."""
    with pytest.raises(ConfigError, match=r"tau_pu_s .* > 0 s, got 0\.0"):
        tau_threshold(2.0, 0.0)


# ------------------------------------------------------------------ Eq. 20


def test_classify_at_threshold_is_observer() -> None:
    """tau_p^q == tau_T makes q an observer (Eq. 20 is strict)."""
    roles = classify("c1", ["c1", "c2"], {"c2": 6.0}, 6.0)
    assert roles == {"c1": GroupRole.PRIMARY, "c2": GroupRole.OBSERVER}


def test_classify_just_below_threshold_is_auxiliary() -> None:
    """tau_p^q one ulp below tau_T makes q an auxiliary."""
    roles = classify("c1", ["c2"], {"c2": math.nextafter(6.0, 0.0)}, 6.0)
    assert roles["c2"] is GroupRole.AUXILIARY


def test_classify_marks_monitors() -> None:
    """Consoles outside the group are MONITOR."""
    roles = classify("c1", ["c2"], {"c2": 1.0}, 6.0, monitors=["c4"])
    assert roles == {"c1": GroupRole.PRIMARY, "c2": GroupRole.AUXILIARY, "c4": GroupRole.MONITOR}


def test_classify_rejects_missing_delay() -> None:
    """A group console without a primary -> console delay is refused by name."""
    with pytest.raises(ConfigError, match=r"no primary -> console delay for 'c3'"):
        classify("c1", ["c2", "c3"], {"c2": 1.0}, 6.0)


def test_classify_rejects_monitor_in_group() -> None:
    """A console cannot be both in the group and a monitor."""
    with pytest.raises(ConfigError, match=r"'c2' cannot be both in the group"):
        classify("c1", ["c2"], {"c2": 1.0}, 6.0, monitors=["c2"])


def test_classify_rejects_duplicate_console() -> None:
    """A console listed twice is refused."""
    with pytest.raises(ConfigError, match=r"'c2' is listed twice"):
        classify("c1", ["c2", "c2"], {"c2": 1.0}, 6.0)


def test_classify_rejects_negative_delay() -> None:
    """A negative delay is refused, naming the console and the value."""
    with pytest.raises(ConfigError, match=r"tau_p_to_s\['c2'\] .* >= 0 s, got -1\.0"):
        classify("c1", ["c2"], {"c2": -1.0}, 6.0)


# ------------------------------------------------------------------ Eq. 22


def test_k_p_bounds_group4() -> None:
    """Eq. 22 over group 4's auxiliaries: (1, 1 + 6/2.75]."""
    assert k_p_bounds(G4_TAU_PU_S, G4_TAU_P_TO_S) == (1.0, 1.0 + 6.0 / 2.75)


def test_assign_roles_rejects_k_p_one() -> None:
    """k_p == 1 is refused (the lower bound is exclusive), naming value and range."""
    with pytest.raises(ConfigError, match=r"k_p = 1\.0 is outside the Eq\. 22 range \(1, 3\.18"):
        assign_roles("c1", ["c1", "c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 1.0)


def test_assign_roles_accepts_k_p_at_upper_bound() -> None:
    """k_p exactly at the upper bound is accepted (inclusive)."""
    k_p = 1.0 + 6.0 / 2.75
    a = assign_roles("c1", ["c1", "c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, k_p)
    assert a.k_p == k_p


def test_assign_roles_rejects_k_p_above_upper_bound() -> None:
    """k_p just above the upper bound is refused."""
    with pytest.raises(ConfigError, match=r"outside the Eq\. 22 range"):
        k_p = math.nextafter(1.0 + 6.0 / 2.75, 10.0)
        assign_roles("c1", ["c1", "c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, k_p)


def test_assign_roles_rejects_nan_k_p() -> None:
    """A NaN k_p is refused."""
    with pytest.raises(ConfigError, match=r"k_p must be finite and > 0, got nan"):
        assign_roles("c1", ["c1", "c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, math.nan)


def test_k_p_bounds_refuses_empty_auxiliaries() -> None:
    """Eq. 22 with no delays at all would be unbounded, so it is refused."""
    with pytest.raises(ConfigError, match=r"tau_py_s is empty"):
        k_p_bounds(2.75, {})


# ------------------------------------------------------------- assign_roles


def test_assign_roles_group4_both_auxiliary() -> None:
    """Group 4 with tau_T = 8.25 s: c2 and c3 are auxiliaries, as in the paper."""
    a = assign_roles("c1", ["c1", "c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 3.0)
    assert a.auxiliaries == ("c2", "c3")
    assert a.observers == ()
    assert a.tau_T_s == pytest.approx(8.25)


def test_assign_roles_group4_far_console_observer() -> None:
    """Group 4 with tau_T = 5.5 s: c2 is auxiliary, c3 (6 s) an observer."""
    a = assign_roles("c1", ["c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 2.0)
    assert a.roles == {"c1": GroupRole.PRIMARY, "c2": GroupRole.AUXILIARY, "c3": GroupRole.OBSERVER}
    assert a.k_p_bounds == (1.0, 1.0 + 3.0 / 2.75)


def test_assign_roles_bound_uses_auxiliaries_only() -> None:
    """A threshold far beyond what the auxiliaries need violates Eq. 22 over them."""
    # tau_T = 3 s: aux = {c2 @ 0.1 s}, bound 1 + 0.1/1; c3 @ 5 s stays observer.
    with pytest.raises(ConfigError, match=r"over auxiliaries \['c2'\]; admissible k_p"):
        assign_roles("c1", ["c2", "c3"], {"c2": 0.1, "c3": 5.0}, 1.0, 3.0)


def test_assign_roles_no_auxiliary_uses_all_consoles() -> None:
    """With no auxiliary, the bound is Eq. 22 over all other group consoles."""
    a = assign_roles("c1", ["c2", "c3"], {"c2": 10.0, "c3": 20.0}, 2.0, 1.5)
    assert a.auxiliaries == ()
    assert a.observers == ("c2", "c3")
    assert a.k_p_bounds == (1.0, 11.0)


def test_assign_roles_refuses_single_console_group() -> None:
    """A group with only the primary must use Eq. 12 instead."""
    with pytest.raises(ConfigError, match=r"has no other console; .* Eq\. 12"):
        assign_roles("c1", ["c1"], {}, 2.75, 2.0)


def test_assign_roles_is_repeatable_with_new_delays() -> None:
    """Re-evaluating with new delay estimates is just another call."""
    near = assign_roles("c1", ["c2"], {"c2": 3.0}, 2.75, 2.0)
    far = assign_roles("c1", ["c2"], {"c2": 6.0}, 2.75, 2.0)
    assert (near.role_of("c2"), far.role_of("c2")) == (GroupRole.AUXILIARY, GroupRole.OBSERVER)


def test_role_of_unknown_console() -> None:
    """Asking for the role of an unknown console names the known ones."""
    a = assign_roles("c1", ["c2"], {"c2": 3.0}, 2.75, 2.0)
    with pytest.raises(ConfigError, match=r"'c9' has no role; known consoles: \['c1', 'c2'\]"):
        a.role_of("c9")


def test_admissible_k_p_group4() -> None:
    """Group 4: tau_T in (5.75, 6] s is refused (c2 alone caps tau_T at 2.75 + 3)."""
    assert admissible_k_p(G4_TAU_PU_S, G4_TAU_P_TO_S) == [
        (1.0, 1.0 + 3.0 / 2.75),
        (6.0 / 2.75, 1.0 + 6.0 / 2.75),
    ]


def test_assign_roles_group4_gap_refused() -> None:
    """Group 4 with tau_T = 5.9 s: c2 auxiliary, but Eq. 22 over c2 caps k_p at 2.09."""
    with pytest.raises(ConfigError, match=r"outside the Eq\. 22 range \(1, 2\.09091\] over aux"):
        assign_roles("c1", ["c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 5.9 / 2.75)


def test_admissible_k_p_has_gap() -> None:
    """Far-apart consoles leave a gap of k_p that no assignment accepts."""
    assert admissible_k_p(1.0, {"c2": 0.1, "c3": 5.0}) == [(1.0, 1.1), (5.0, 6.0)]


delays_st = st.dictionaries(
    st.sampled_from(["c2", "c3", "c4", "c5"]),
    st.floats(0.0, 30.0, allow_nan=False),
    min_size=1,
)


@given(
    tau_pu_s=st.floats(0.1, 20.0),
    tau_p_to_s=delays_st,
    k_p=st.floats(1.0, 40.0, exclude_min=True),
)
def test_assign_roles_accepts_exactly_admissible_k_p(
    tau_pu_s: float, tau_p_to_s: dict[str, float], k_p: float
) -> None:
    """assign_roles accepts a k_p iff it lies in admissible_k_p (away from endpoints)."""
    intervals = admissible_k_p(tau_pu_s, tau_p_to_s)
    edges = [e for iv in intervals for e in iv] + [d / tau_pu_s for d in tau_p_to_s.values()]
    assume(all(abs(k_p - e) > 1e-9 * max(1.0, e) for e in edges))
    inside = any(lo < k_p <= hi for lo, hi in intervals)
    try:
        assign_roles("c1", list(tau_p_to_s), tau_p_to_s, tau_pu_s, k_p)
    except ConfigError:
        accepted = False
    else:
        accepted = True
    assert accepted == inside


# ------------------------------------------------------------------ Eq. 27


def test_k_p_bounds_system_uses_all_consoles() -> None:
    """Eq. 27 bounds k_p by the primary's delays to all other consoles."""
    assert k_p_bounds_system(6.0, {"c2": 10.0, "c3": 15.0}) == (1.0, 3.5)


def test_assign_roles_system_rejects_k_p_above_bound() -> None:
    """Eq. 27 refuses k_p above 1 + max/tau_pu, naming value and range."""
    with pytest.raises(ConfigError, match=r"k_p = 3\.6 is outside the Eq\. 27 range \(1, 3\.5\]"):
        assign_roles_system("c1", ["c1", "c2", "c3"], {"c2": 10.0, "c3": 15.0}, 6.0, 3.6)


def test_assign_roles_system_group5() -> None:
    """Group 5 (c1 up 6 s, c1->c2 10 s, c1->c3 15 s) with k_p = 3.5: both auxiliary."""
    a = assign_roles_system("c1", ["c1", "c2", "c3"], {"c2": 10.0, "c3": 15.0}, 6.0, 3.5)
    assert a.auxiliaries == ("c2", "c3")
    assert a.tau_T_s == pytest.approx(21.0)


# ------------------------------------------------------------ the margin rule


def test_floor_raises_tau_T_and_the_classification_follows() -> None:
    """A threshold floor (the margin rule) lifts tau_T; Eq. 20 classifies with it."""
    a = assign_roles("c1", ["c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 2.0, floor_s=7.0)
    assert a.tau_T_s == pytest.approx(7.0) and a.k_p == 2.0
    assert a.auxiliaries == ("c2", "c3")  # c3 (6 s) is within the lifted threshold
    low = assign_roles("c1", ["c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 2.0, floor_s=1.0)
    assert low.tau_T_s == pytest.approx(5.5)  # below k_p * tau_u the floor does nothing


def test_floor_does_not_lift_k_p_past_eq_22() -> None:
    """k_p itself is still checked against Eq. 22."""
    with pytest.raises(ConfigError, match=r"Eq\. 22"):
        assign_roles("c1", ["c2", "c3"], G4_TAU_P_TO_S, G4_TAU_PU_S, 9.0, floor_s=7.0)


def test_paper_rule_has_no_floor_and_the_margin_rule_bounds_the_uplink() -> None:
    """The paper's rule is Eq. 21 alone; the margin rule never lets tau_T below the
    recent uplink delays plus DRIFT_FACTOR typical changes."""
    from mmteleop.console.rules.threshold import DRIFT_FACTOR, delay_bound, threshold_floor
    from mmteleop.method import ThresholdRule

    assert threshold_floor(ThresholdRule.PAPER, 3.0, 2.0, 0.5) == 0.0
    assert threshold_floor(ThresholdRule.MARGIN, 3.0, 2.8, 0.5) == pytest.approx(
        2.8 + DRIFT_FACTOR * 0.5
    )
    assert delay_bound(3.0, 2.0, 0.0) == 3.0  # a steady link: the estimate itself
    assert delay_bound(3.0, None, 1.0) == 3.0  # no sample with a send time yet
    with pytest.raises(ConfigError, match="drift_s"):
        delay_bound(3.0, 2.0, -1.0)
