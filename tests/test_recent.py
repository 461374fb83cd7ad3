"""The memory of what was touched lately (mmteleop/recent.py)."""

from __future__ import annotations

import pytest

from mmteleop.errors import ConfigError
from mmteleop.recent import Recent


def test_a_key_untouched_for_keep_s_is_forgotten_one_in_use_stays() -> None:
    r: Recent[str, list[int]] = Recent(keep_s=10.0, cap=100)
    r.touch("old", 0.0, list).append(1)
    r.touch("busy", 0.0, list).append(1)
    for t in range(1, 30):
        r.touch("busy", float(t), list).append(t)  # touched every second: stays
    assert "old" not in r and r.get("old") is None
    busy = r.get("busy")
    assert busy is not None and busy[0] == 1 and len(busy) == 30  # the same value, kept whole


def test_exactly_keep_s_old_is_still_remembered() -> None:
    r: Recent[str, int] = Recent(keep_s=10.0, cap=100)
    r.touch("a", 0.0, int)
    r.forget(10.0)
    assert "a" in r
    r.forget(10.001)
    assert "a" not in r and len(r) == 0


def test_at_most_cap_keys_the_least_recently_touched_go() -> None:
    r: Recent[int, int] = Recent(keep_s=1e9, cap=3)
    for k in range(3):
        r.touch(k, 0.0, int)
    r.touch(0, 1.0, int)  # 0 is now the most recent
    r.touch(3, 2.0, int)
    assert sorted(k for k in range(4) if k in r) == [0, 2, 3]
    assert len(r) == 3


@pytest.mark.parametrize(("keep_s", "cap"), [(0.0, 1), (-1.0, 1), (float("nan"), 1), (1.0, 0)])
def test_bad_bounds_are_refused(keep_s: float, cap: int) -> None:
    with pytest.raises(ConfigError, match="keep_s"):
        Recent(keep_s, cap)
