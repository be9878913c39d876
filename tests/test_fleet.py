"""Absent UAVs: fleet sizes drawn per episode (padding) and failures, against the unpadded env."""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from small_env import small_env, small_trace

from jaxmec.agents import oracle, reference
from jaxmec.agents.network import ActorCritic, NetworkConfig, init_params
from jaxmec.agents.ppo_loss import agent_mean_fn, normalise_advantages
from jaxmec.errors import ConfigError
from jaxmec.sim.config import EnvConfig, failure_spec

N_PAD, N_FLY = 6, 3


@pytest.fixture(scope="module")
def trace():
    return small_trace()


@pytest.fixture(scope="module")
def pair(trace):
    """The same 3-UAV fleet in an env of 3 and, padded, in an env of 6 (agents 3..5 absent)."""
    env3, p3 = small_env(trace, num_uavs=N_FLY)
    env6, p6 = small_env(trace, num_uavs=N_PAD, fleet_sizes=(N_FLY, N_PAD))
    cells3 = jnp.array([[1, 2, 1], [7, 7, 1], [4, 8, 1]], jnp.int32)
    cells6 = jnp.concatenate([cells3, jnp.array([[5, 5, 1], [1, 2, 1], [9, 0, 1]], jnp.int32)])
    alive = jnp.arange(N_PAD) < N_FLY
    key = jax.random.PRNGKey(4)
    o3, s3 = env3.reset_to(key, cells3, jnp.int32(1), jnp.int32(5), p3)
    o6, s6 = env6.reset_to(key, cells6, jnp.int32(1), jnp.int32(5), p6, alive)
    return (env3, p3, o3, s3), (env6, p6, o6, s6)


# ---------------------------------------------------------------- config
@pytest.mark.parametrize(
    "kw, field",
    [
        ({"num_uavs": 5, "fleet_sizes": (3, 3, 5)}, "fleet_sizes"),
        ({"num_uavs": 8, "fleet_sizes": (3, 5)}, "fleet_sizes"),
        ({"num_uavs": 5, "fleet_sizes": (0, 5)}, "fleet_sizes"),
        ({"failures": "slot:0"}, "failures"),
        ({"failures": "slot:100"}, "failures"),
        ({"failures": "rate:1.5"}, "failures"),
        ({"failures": "sometimes"}, "failures"),
        ({"num_uavs": 30, "lattice_xy": (5, 5)}, "num_uavs"),
    ],
)
def test_bad_fleet_config_names_the_field(kw, field):
    with pytest.raises(ConfigError, match=f"^{field}"):
        EnvConfig(**kw)


def test_failure_spec_parses():
    assert failure_spec("none", 100) == ("none", 0.0)
    assert failure_spec("slot:40", 100) == ("slot", 40.0)
    assert failure_spec("rate:0.01", 100) == ("rate", 0.01)
    assert not EnvConfig().masks_agents and EnvConfig(failures="rate:0.1").masks_agents


# ---------------------------------------------------------------- env
def test_padded_fleet_plays_like_the_smaller_env(pair):
    (env3, p3, o3, s3), (env6, p6, o6, s6) = pair
    for f in ("local", "global_map", "vector", "action_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(o6, f))[:N_FLY], np.asarray(getattr(o3, f)))
    assert not np.asarray(o6.action_mask)[N_FLY:].any()
    acts3 = jnp.array([1, 4, 6], jnp.int32)
    acts6 = jnp.concatenate([acts3, jnp.array([2, 3, 5], jnp.int32)])
    key = jax.random.PRNGKey(9)
    r3 = env3.step_env(key, s3, acts3, p3)
    r6 = env6.step_env(key, s6, acts6, p6)
    for m in ("mean_mos", "offloading_rate", "uavs_offloading", "total_mos"):
        assert float(r6[5][m]) == pytest.approx(float(r3[5][m]), rel=1e-6), m
    np.testing.assert_array_equal(np.asarray(r6[1].uav_cell)[N_FLY:], np.asarray(s6.uav_cell)[N_FLY:])  # absent: still
    np.testing.assert_array_equal(np.asarray(r6[0].local)[:N_FLY], np.asarray(r3[0].local))


def test_reset_draws_every_fleet_size(trace):
    env, p = small_env(trace, num_uavs=5, fleet_sizes=(2, 3, 5))
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    _, st = jax.vmap(env.reset, in_axes=(0, None))(keys, p)
    counts = np.asarray(st.alive).sum(-1)
    assert set(counts.tolist()) == {2, 3, 5}
    # the flying agents are always the first n
    alive = np.asarray(st.alive)
    assert (alive == (np.arange(5)[None, :] < counts[:, None])).all()


def test_slot_failure_strikes_once_before_its_slot(trace):
    k = 7
    env, p = small_env(trace, num_uavs=4, failures=f"slot:{k}")
    obs, st = env.reset(jax.random.PRNGKey(1), p)
    step = jax.jit(env.step_env)
    flying = []
    for t in range(1, 12):
        prev = st
        obs, st, *_ = step(jax.random.PRNGKey(t), st, jnp.full((4,), 1, jnp.int32), p)
        flying.append(int(np.asarray(st.alive).sum()))
        if int(st.t) == k - 1:  # the observation the policy acts on for slot k already shows the failure
            assert int(np.asarray(obs.action_mask).any(-1).sum()) == 3
        if int(st.t) >= k:
            gone = ~np.asarray(prev.alive)
            np.testing.assert_array_equal(np.asarray(st.uav_cell)[gone], np.asarray(prev.uav_cell)[gone])
    assert flying == [4] * (k - 2) + [3] * (11 - (k - 2))


def test_rate_failures_only_remove_uavs(trace):
    env, p = small_env(trace, num_uavs=5, failures="rate:0.2")
    _, st = env.reset(jax.random.PRNGKey(2), p)
    step = jax.jit(env.step_env)
    seen = [np.asarray(st.alive)]
    for t in range(15):
        _, st, *_ = step(jax.random.PRNGKey(t), st, jnp.zeros((5,), jnp.int32), p)
        seen.append(np.asarray(st.alive))
    for a, b in zip(seen, seen[1:], strict=False):
        assert not (b & ~a).any()
    assert seen[-1].sum() < 5


# ---------------------------------------------------------------- references
def test_references_ignore_absent_uavs(pair):
    (env3, p3, o3, s3), (env6, p6, o6, s6) = pair
    for make in (reference.make_greedy_policy, oracle.make_lookahead_policy):
        a3 = make(env3.config)(None, o3, s3, p3, jax.random.PRNGKey(0))
        a6 = make(env6.config)(None, o6, s6, p6, jax.random.PRNGKey(0))
        np.testing.assert_array_equal(np.asarray(a6)[:N_FLY], np.asarray(a3))
    c3 = oracle.oracle_cells(env3.config, jax.random.PRNGKey(0), jnp.int32(1), jnp.int32(6), p3)
    c6 = oracle.oracle_cells(env6.config, jax.random.PRNGKey(0), jnp.int32(1), jnp.int32(6), p6, None, s6.alive)
    np.testing.assert_array_equal(np.asarray(c6)[:N_FLY], np.asarray(c3))


# ---------------------------------------------------------------- network and loss
@pytest.mark.parametrize("critic", ["local", "central"])
def test_network_leaves_absent_agents_out(pair, critic):
    (env3, _, o3, _), (_, _, o6, _) = pair
    net = ActorCritic(env3.num_actions, NetworkConfig(critic=critic))
    params = init_params(net, jax.random.PRNGKey(0), o3)
    l3, v3 = net.apply_obs(params, o3)
    l6, v6 = net.apply_obs(params, o6)  # the same weights run N = 6
    np.testing.assert_allclose(np.asarray(l6)[:N_FLY], np.asarray(l3), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(v6)[:N_FLY], np.asarray(v3), rtol=1e-5, atol=1e-5)


def test_agent_mean_and_masked_advantage_normalisation_by_hand():
    x = jnp.array([[1.0, 2.0, 100.0], [3.0, 4.0, -50.0]])
    present = jnp.array([[True, True, False], [True, True, False]])
    mean = agent_mean_fn(present)
    assert float(mean(x)) == pytest.approx(2.5)
    a = normalise_advantages(x, mean)
    # mean 2.5, population std sqrt(1.25) over the four present entries
    np.testing.assert_allclose(np.asarray(a)[:, :2], (np.array([[1, 2], [3, 4]]) - 2.5) / (np.sqrt(1.25) + 1e-8))
    np.testing.assert_allclose(np.asarray(normalise_advantages(x)), (x - x.mean()) / (x.std() + 1e-8))
    assert float(agent_mean_fn(jnp.zeros((2, 3), bool))(x)) == 0.0  # nobody present: 0, not NaN


# ---------------------------------------------------------------- CLI
def test_uavs_flag_parsing():
    from jaxmec.commands.train import parse_uavs, train_overrides

    assert parse_uavs("8,3,5") == [3, 5, 8]
    for bad, msg in (("0", "at least one"), ("3,3", "twice"), ("a", "positive integer"), ("-2", "positive integer")):
        with pytest.raises(ConfigError, match=f"^--uavs: .*{msg}"):
            parse_uavs(bad)
    with pytest.raises(ConfigError, match="one fleet size"):
        parse_uavs("3,5", several=False)
    args = argparse.Namespace(
        algo=None, scenario=None, uavs="3,5,8", envs=None, seeds=None, total_steps=None, seed=None, set=None
    )
    assert train_overrides(args)["env"] == {"num_uavs": 8, "fleet_sizes": [3, 5, 8]}


def test_tabular_learners_refuse_absent_uavs():
    from jaxmec.experiment.config import train_config

    with pytest.raises(ConfigError, match="^env.fleet_sizes: qlearning"):
        train_config({"algo": "qlearning", "env": {"num_uavs": 5, "fleet_sizes": [3, 5]}})
    with pytest.raises(ConfigError, match="^env.failures: om-qlearning"):
        train_config({"algo": "om-qlearning", "env": {"failures": "slot:5"}})


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--uavs", "0"], "--uavs"),
        (["--uavs", "3,5,3"], "--uavs"),
        (["--uavs", "101"], "num_uavs"),
        (["--uavs", "30", "--set", "env.lattice_xy=[5, 5]"], "num_uavs"),
        (["--set", "env.failures=slot:100"], "env.failures"),
        (["--algo", "qlearning", "--uavs", "3,5"], "env.fleet_sizes"),
    ],
)
def test_bad_fleet_flags_write_nothing(tmp_path, capsys, argv, flag):
    from jaxmec.commands import main

    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *argv]) == 2
    assert flag in capsys.readouterr().err
    assert not out.exists()
