"""The PettingZoo adapter (jaxmec.compat.pettingzoo): PettingZoo's own API and seed tests, the native env's
numbers on the same keys, the action mask, rendering and the errors.

Skipped where PettingZoo is not installed (the ``pettingzoo`` extra; ``jaxmec[test]`` installs it)."""

from __future__ import annotations

import importlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.compat.base import flat_observation
from jaxmec.errors import ConfigError
from jaxmec.sim import lattice
from jaxmec.traces import load

pytest.importorskip("pettingzoo")
from gymnasium import spaces  # noqa: E402
from pettingzoo import ParallelEnv  # noqa: E402
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from jaxmec.compat import pettingzoo as jpz  # noqa: E402

SLOTS = 6  # short episodes: the API test crosses several truncations


@pytest.fixture(scope="module")
def bank():
    return load("grid10")


@pytest.fixture(scope="module")
def pz_env(bank) -> jpz.JaxmecParallelEnv:
    return jpz.make(bank, credit="difference", episode_slots=SLOTS, render_mode="rgb_array")


def test_it_is_a_parallel_env_with_per_agent_spaces(pz_env):
    env = pz_env
    assert isinstance(env, ParallelEnv)
    assert env.possible_agents == [f"uav_{i}" for i in range(5)] and env.num_agents == 5
    assert env.metadata["render_modes"] == ["rgb_array"] and env.metadata["name"] == "jaxmec-custom"
    for a in env.possible_agents:
        space = env.observation_space(a)
        assert isinstance(space, spaces.Box) and space.shape == (11 * 11 * 4 + 5 * 5 * 4 + 6,)
        assert space.dtype == np.float32 and float(space.low.min()) == 0.0
        assert env.action_space(a) == spaces.Discrete(9)
    obs, infos = env.reset(seed=3)
    assert set(obs) == set(infos) == set(env.agents) == set(env.possible_agents)
    assert all(obs[a].dtype == np.float32 and env.observation_space(a).contains(obs[a]) for a in env.agents)
    assert all(infos[a]["action_mask"].dtype == np.int8 and infos[a]["action_mask"].shape == (9,) for a in obs)


def test_pettingzoo_api_test_passes(pz_env):
    parallel_api_test(pz_env, num_cycles=3 * SLOTS)


def test_pettingzoo_seed_test_passes(bank):
    parallel_seed_test(lambda: jpz.make(bank, episode_slots=SLOTS), num_cycles=2 * SLOTS)


def test_observations_rewards_truncations_infos_and_masks_equal_the_native_env(pz_env):
    """The documented keys -> the native env's numbers (reset / step_env), over two episodes after one seed."""
    env = pz_env
    native, params, agents = env.env, env.params, env.possible_agents
    reset_n, step_n = jax.jit(native.reset), jax.jit(native.step_env)
    root, rng = jax.random.PRNGKey(7), np.random.default_rng(0)
    obs, infos = env.reset(seed=7)
    for episode in range(2):
        if episode:
            obs, infos = env.reset()  # no seed: the next episode of the same key sequence
        k_reset, k_slots = jax.random.split(jax.random.fold_in(root, episode))
        obs_n, st_n = reset_n(k_reset, params)
        for t in range(SLOTS):
            flat = np.asarray(flat_observation(obs_n))
            mask = np.asarray(lattice.action_mask(native.config, st_n.uav_cell))
            np.testing.assert_array_equal(mask, np.asarray(obs_n.action_mask))
            for i, a in enumerate(agents):
                np.testing.assert_allclose(obs[a], flat[i], rtol=1e-6, atol=1e-6, err_msg=f"{episode}/{t}")
                np.testing.assert_array_equal(infos[a]["action_mask"], mask[i].astype(np.int8))
            acts = rng.integers(0, native.num_actions, len(agents))
            obs, rew, term, trunc, infos = env.step({a: int(acts[i]) for i, a in enumerate(agents)})
            obs_n, st_n, rew_n, _, trunc_n, info_n = step_n(
                jax.random.fold_in(k_slots, t), st_n, jnp.asarray(acts, jnp.int32), params
            )
            np.testing.assert_allclose([rew[a] for a in agents], np.asarray(rew_n), rtol=1e-5, atol=1e-6)
            assert all(isinstance(rew[a], float) for a in agents)
            assert term == dict.fromkeys(agents, False) and trunc == dict.fromkeys(agents, bool(trunc_n))
            for name in ("mean_mos", "team_reward", "offloading_rate"):
                assert all(infos[a][name] == pytest.approx(float(info_n[name]), rel=1e-5, abs=1e-6) for a in agents)
        assert bool(trunc_n) and env.agents == []
    flat = np.asarray(flat_observation(obs_n))
    np.testing.assert_allclose(np.stack([obs[a] for a in agents]), flat, rtol=1e-6, atol=1e-6)


def test_the_same_seed_gives_the_same_episode_and_team_credit_gives_every_agent_the_team_reward(bank):
    env = jpz.make(bank, episode_slots=SLOTS)
    actions = dict.fromkeys(env.possible_agents, 4)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        out = [env.step(actions) for _ in range(SLOTS)]
        runs.append((obs, out))
    np.testing.assert_array_equal(runs[0][0]["uav_2"], runs[1][0]["uav_2"])
    assert [o[1] for o in runs[0][1]] == [o[1] for o in runs[1][1]]
    for _, rewards, _, _, infos in runs[0][1]:
        assert all(rewards[a] == infos[a]["team_reward"] == infos["uav_0"]["team_reward"] for a in rewards)


def test_render_draws_the_current_slot_as_an_rgb_frame(pz_env):
    pz_env.reset(seed=1)
    first = pz_env.render()
    assert first.shape == (480, 480, 3) and first.dtype == np.uint8 and first.std() > 0
    pz_env.step(dict.fromkeys(pz_env.agents, 1))
    assert pz_env.render().shape == first.shape
    plain = jpz.JaxmecParallelEnv(pz_env.env, pz_env.params)
    plain.reset(seed=1)
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert plain.render() is None


def test_bad_input_is_a_clear_error(bank):
    with pytest.raises(ConfigError, match="unknown keyword.*num_drones"):
        jpz.make(bank, num_drones=3)
    with pytest.raises(ConfigError, match="trace_seeds"):
        jpz.make(bank, trace_seeds="test")
    with pytest.raises(ConfigError, match="num_uavs"):
        jpz.make(bank, num_uavs=0)
    with pytest.raises(ConfigError, match="render_mode.*rgb_array.*human"):
        jpz.make(bank, render_mode="human")
    env = jpz.make(bank, trace_seeds="all", num_uavs=2, episode_slots=2)
    assert env.env.num_trace_seeds == bank.num_seeds and env.possible_agents == ["uav_0", "uav_1"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"uav_0": 0, "uav_1": 0})
    with pytest.raises(RuntimeError, match="reset"):
        jpz.JaxmecParallelEnv(env.env, env.params, render_mode="rgb_array").render()
    with pytest.raises(ValueError, match="agent.*uav_0 .. uav_1.*'uav_2'"):
        env.action_space("uav_2")
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed="one")
    env.reset(seed=0)
    bad = [
        ([0, 0], "expected a dict"),
        ({"uav_0": 0, "uav_1": 0, "uav_7": 0}, r"unknown agent\(s\) \['uav_7'\]"),
        ({"uav_0": 0}, r"missing \['uav_1'\]"),
        ({"uav_0": 0, "uav_1": 9}, r"actions\['uav_1'\].*Discrete\(9\)"),
        ({"uav_0": -1, "uav_1": 0}, r"actions\['uav_0'\]"),
        ({"uav_0": 1.0, "uav_1": 0}, r"actions\['uav_0'\].*integer"),
        ({"uav_0": np.array([1, 2]), "uav_1": 0}, r"actions\['uav_0'\]"),
    ]
    for actions, match in bad:
        with pytest.raises(ValueError, match=match):
            env.step(actions)
    env.step({"uav_0": np.int64(2), "uav_1": np.array([3])})  # NumPy integers and [1] arrays are actions too
    env.step({"uav_0": 0, "uav_1": 0})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="ended after 2 slots"):
        env.step({"uav_0": 0, "uav_1": 0})


def test_a_missing_pettingzoo_names_the_extra_that_installs_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)  # `import pettingzoo` now raises ImportError
    monkeypatch.delitem(sys.modules, "jaxmec.compat.pettingzoo")
    with pytest.raises(ImportError, match=r"install them with: pip install 'jaxmec\[pettingzoo\]'"):
        importlib.import_module("jaxmec.compat.pettingzoo")
