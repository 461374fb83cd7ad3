"""Shared fixtures: each robot model is loaded once per test session."""

from __future__ import annotations

import pytest

from mmteleop.robot_model.model import ArmModel, load_arm


@pytest.fixture(scope="session")
def panda() -> ArmModel:
    """The default arm, loaded once."""
    return load_arm("panda")
