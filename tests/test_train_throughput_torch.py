"""benchmarks/train_throughput.py's CleanRL-style PyTorch PPO (the ``torch_ppo`` row) runs on the trainer's
config: with the default difference rewards (``[B, N]`` per slot) and with the team reward (``[B]``).

Skipped where PyTorch is not installed (the ``bench`` extra; CI does not install it)."""

from __future__ import annotations

import math
from types import ModuleType

import pytest
from bench_scripts import load_script

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def script() -> ModuleType:
    """benchmarks/train_throughput.py as a module."""
    return load_script("train_throughput")


@pytest.mark.parametrize("credit", ["difference", "team"])
def test_torch_ppo_runs_one_update(script: ModuleType, credit: str) -> None:
    cfg = script.train_config(
        {
            "scenario": "synthetic",
            "num_seeds": 1,
            "total_steps": 10**6,
            "env": {"num_uavs": 3, "episode_slots": 4, "credit": credit},
            "ppo": {"num_envs": 4, "num_steps": 5, "num_minibatches": 2},
            "network": {"embed_dim": 8, "local_features": 8, "gat_head_dim": 4, "head_hidden": [8]},
        }
    )
    assert script.torch_unsupported(cfg) is None
    res = script.torch_ppo(cfg, updates=1, warmup=0)
    assert res["updates_timed"] == 1 and res["seeds"] == 1
    assert math.isfinite(res["sps"]) and res["sps"] > 0
    assert res["parameters"] > 0
