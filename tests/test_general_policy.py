"""The shipped ``general`` policy: found by name, recorded with its training command, and flying maps of any
size and fleets of any size in the metric frame."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmec
from jaxmec.commands import main
from jaxmec.env import UAVMecEnv
from jaxmec.errors import ConfigError
from jaxmec.experiment.policyfile import policy_source, shipped_policies
from jaxmec.traces.synthetic import make_synthetic_trace


@pytest.fixture(scope="module")
def general():
    return jaxmec.load_policy("general")


def test_general_ships_with_its_training_command(general) -> None:
    assert "general" in shipped_policies()
    assert Path(general.path).name == "general.policy"
    training = general.manifest["training"]
    assert training["commands"] and training["commands"][0].startswith("jaxmec train ")
    assert general.env_config.frame == "metric" and len(general.env_config.fleet_sizes) > 1
    assert general.algo == "magcdrl"


@pytest.mark.parametrize(("area", "n"), [((700.0, 1300.0), 3), ((2400.0, 500.0), 8), ((1000.0, 1000.0), 12)])
def test_general_flies_any_map_and_fleet(general, area: tuple[float, float], n: int) -> None:
    bank = make_synthetic_trace(seed=2, num_seeds=1, num_frames=20, num_slots=60, area_m=area)
    cfg = dataclasses.replace(general.env_config, num_uavs=n, fleet_sizes=(), episode_slots=8)
    env = UAVMecEnv(cfg, bank)
    params = env.default_params(general.physical)
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    step = jax.jit(env.step)
    for t in range(4):
        actions = general.act(obs)
        legal = np.take_along_axis(np.asarray(obs.action_mask), np.asarray(actions)[:, None], 1)
        assert actions.shape == (n,) and legal.all()
        obs, state, *_ = step(jax.random.PRNGKey(t), state, jnp.asarray(actions), params)


def test_eval_policy_general_on_a_map_of_another_size(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["eval", "--policy", "general", "--scenario", "synthetic:4", "--uavs", "4", "--episodes", "1"]
    assert main([*args, "--replicates", "1", "--no-references", "--no-oracle"]) == 0
    result = json.loads((tmp_path / "general_eval_synthetic-4_n4.json").read_text())
    assert result["num_uavs"] == 4 and result["policies"]["trained"]["mean_mos"]["mean"] > 1.0


def test_an_unknown_policy_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError, match="shipped policies: general"):
        policy_source("generalist")
    with pytest.raises(ConfigError, match="not found"):
        jaxmec.load_policy("missing/general.policy")
