"""Fixtures shared by several test modules (pytest finds them here; helpers live in the plain modules beside)."""

from __future__ import annotations

import numpy as np
import pytest
from static_scene import brute_force_one_uav, static_env

from jaxmec.env import UAVMecEnv


@pytest.fixture(scope="module")
def scene1() -> tuple[UAVMecEnv, object]:
    """The static scene with one UAV (static_scene.py)."""
    return static_env(1)


@pytest.fixture(scope="module")
def scene2() -> tuple[UAVMecEnv, object]:
    """The static scene with two UAVs."""
    return static_env(2)


@pytest.fixture(scope="module")
def brute1(scene1: tuple[UAVMecEnv, object]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`brute_force_one_uav` of ``scene1``."""
    return brute_force_one_uav(scene1)
