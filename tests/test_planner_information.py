"""benchmarks/planner_information.py's constant-velocity prediction: frame ``f`` of the predicted trace holds what
is known at frame ``f - 1`` moved one slot ahead, per vehicle id, and nothing of frame ``f`` itself."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import jax
import numpy as np
import pytest

from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.traces import default_trace_path, load

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "planner_information.py"


@pytest.fixture(scope="module")
def script() -> ModuleType:
    """The benchmark script as a module (its folder on ``sys.path`` for its ``_common`` import)."""
    sys.path.insert(0, str(SCRIPT.parent))
    spec = importlib.util.spec_from_file_location("planner_information_under_test", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_prediction_is_the_last_displacement_per_vehicle(script: ModuleType) -> None:
    env = UAVMecEnv(EnvConfig(num_uavs=2), load(default_trace_path("berlin")))
    params = env.default_params()
    tr = params.trace
    p, pr, vid = (np.asarray(tr.positions), np.asarray(tr.present), np.asarray(tr.vehicle_ids))
    pred = script.extrapolated_trace_params(params).trace
    q, qpr = np.asarray(pred.positions), np.asarray(pred.present)
    area = np.asarray(tr.area)
    np.testing.assert_array_equal(q[:, 0], p[:, 0])
    np.testing.assert_array_equal(qpr[:, 1:], pr[:, :-1])  # who is known: the vehicles of the frame before
    rng = np.random.default_rng(0)
    moving = stayed = 0
    for _ in range(400):
        s, f, m = int(rng.integers(p.shape[0])), int(rng.integers(2, p.shape[1])), int(rng.integers(p.shape[2]))
        if not pr[s, f - 1, m]:
            continue
        if pr[s, f - 2, m] and vid[s, f - 2, m] == vid[s, f - 1, m]:
            want = np.clip(2 * p[s, f - 1, m] - p[s, f - 2, m], 0, area)
            moving += 1
        else:  # a vehicle seen once (or a slot taken over by another vehicle) stays where it was seen
            want = p[s, f - 1, m]
            stayed += 1
        np.testing.assert_allclose(q[s, f, m], want, rtol=0, atol=1e-4)
    assert moving > 50
    # the prediction is not the frame it predicts (vehicles turn and change speed)
    both = pr[:, 2:] & qpr[:, 2:]
    assert np.abs(q[:, 2:] - p[:, 2:])[both].max() > 1.0
    assert jax.tree.structure(pred) == jax.tree.structure(tr)
