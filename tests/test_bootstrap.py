"""scripts/bootstrap.sh's choice of interpreter (scripts/python_choice.sh) and its probe."""

from __future__ import annotations

import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bash(script: str, stdin: str = "", env: dict[str, str] | None = None) -> str:
    full = f'ROOT="{ROOT}"; source "{ROOT}/scripts/python_choice.sh"\n{script}'
    res = subprocess.run(
        ["bash", "-c", full],
        input=stdin,
        capture_output=True,
        text=True,
        check=True,
        env=env,
        timeout=120,
    )
    return res.stdout


@pytest.mark.parametrize(
    ("lines", "chosen"),
    [
        # The fastest, when it is at least 10 % faster than PATH's python3 (the first).
        ("0.26 /opt/pyenv/bin/python3.11\n0.17 /usr/bin/python3.11\n", "/usr/bin/python3.11"),
        # Less than 10 % faster: PATH's python3 stays.
        ("0.200 /a/python3\n0.185 /b/python3.12\n", "/a/python3"),
        # The fastest of three, not the last one read.
        ("0.30 /a/python3\n0.10 /b/python3\n0.20 /c/python3\n", "/b/python3"),
        # One interpreter: that one. A path with a space in it is kept whole.
        ("0.25 /x y/python3\n", "/x y/python3"),
    ],
)
def test_pick_python_keeps_path_python_unless_another_is_10_percent_faster(
    lines: str, chosen: str
) -> None:
    assert _bash("pick_python", stdin=lines).strip() == chosen


def test_pick_python_fails_without_candidates() -> None:
    with pytest.raises(subprocess.CalledProcessError):
        _bash("pick_python", stdin="")


def test_candidates_time_each_interpreter_once(tmp_path: Path) -> None:
    # PATH offers this interpreter twice under two names; it is timed and listed once.
    (tmp_path / "python3").symlink_to(sys.executable)
    (tmp_path / "python3.11").symlink_to(sys.executable)
    env = {**os.environ, "PATH": f"{tmp_path}:/usr/bin:/bin"}
    rows = [line.split(" ", 1) for line in _bash("candidates", env=env).splitlines()]
    exes = [exe for _, exe in rows]
    assert len(exes) == len(set(exes))
    assert exes[0] == os.path.realpath(sys.executable)  # PATH's python3 comes first
    assert all(float(t) > 0 for t, _ in rows)


def test_pyspeed_workload_is_fixed() -> None:
    probe = runpy.run_path(str(ROOT / "scripts" / "pyspeed.py"))
    assert probe["workload"](2000) == probe["workload"](2000)  # same work every time
    assert probe["probe"](1) > 0
