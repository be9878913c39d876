"""The benchmark's batched NumPy baseline (benchmarks/numpy_env.py) computes what the JAX env computes."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.traces import default_trace_path, load

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from numpy_env import BatchedNumpyEnv  # noqa: E402

B, N, SLOTS = 8, 5, 5
TOL = {"rtol": 1e-4, "atol": 1e-4}
OBS_FIELDS = ("local", "global_map", "vector", "action_mask", "uav_positions_m")
METRICS = ("mean_mos", "total_mos", "offloading_rate", "uavs_offloading", "outage_share", "short_blocks")


@pytest.fixture(scope="module")
def setup():
    env = UAVMecEnv(EnvConfig(num_uavs=N), load(default_trace_path("grid10")))
    params = env.default_params()
    reset_to = jax.jit(jax.vmap(env.reset_to, in_axes=(0, 0, 0, 0, None)))
    step_env = jax.jit(jax.vmap(env.step_env, in_axes=(0, 0, 0, None)))
    return env, params, reset_to, step_env


def _start(env, rng):
    gx, gy = env.config.lattice_xy
    cells = np.stack(
        [rng.integers(0, gx, (B, N)), rng.integers(0, gy, (B, N)), rng.integers(0, env.config.num_altitudes, (B, N))],
        -1,
    ).astype(np.int32)
    cells[0, 1] = cells[0, 0]  # two UAVs stacked: the tie goes to the lower index in both
    seeds = rng.integers(0, env.num_trace_seeds, B).astype(np.int32)
    frames = rng.integers(0, env.num_frames - env.config.episode_slots, B).astype(np.int32)
    return cells, seeds, frames


def _assert_obs(jax_obs, np_obs, where: str) -> None:
    for f in OBS_FIELDS:
        want, got = np.asarray(getattr(jax_obs, f)), np_obs[f]
        assert got.shape == want.shape and got.dtype == want.dtype, (where, f)
        if want.dtype == bool:
            np.testing.assert_array_equal(got, want, err_msg=f"{where}: {f}")
        else:
            np.testing.assert_allclose(got, want, **TOL, err_msg=f"{where}: {f}")


def test_matches_the_jax_env_over_random_slots(setup):
    env, params, reset_to, step_env = setup
    rng = np.random.default_rng(7)
    cells, seeds, frames = _start(env, rng)
    keys = jax.random.split(jax.random.PRNGKey(0), B)
    jax_obs, jax_state = reset_to(keys, jnp.asarray(cells), jnp.asarray(seeds), jnp.asarray(frames), params)
    npe = BatchedNumpyEnv(env.config, params, chunk=3)  # several chunks, the last one short
    np_obs, np_state = npe.reset_to(cells, seeds, frames)
    _assert_obs(jax_obs, np_obs, "reset")
    served = 0.0
    for s in range(SLOTS):
        acts = rng.integers(0, env.num_actions, (B, N)).astype(np.int32)
        jax_obs, jax_state, jax_r, _, jax_trunc, info = step_env(keys, jax_state, jnp.asarray(acts), params)
        np_obs, np_state, np_r, np_trunc, metrics = npe.step(np_state, acts)
        _assert_obs(jax_obs, np_obs, f"slot {s + 1}")
        np.testing.assert_allclose(np_r, np.asarray(jax_r), **TOL, err_msg=f"slot {s + 1}: reward")
        for k in METRICS:
            np.testing.assert_allclose(metrics[k], np.asarray(info[k]), **TOL, err_msg=f"slot {s + 1}: {k}")
        np.testing.assert_array_equal(np_state.uav_cell, np.asarray(jax_state.uav_cell))
        np.testing.assert_array_equal(np_state.t, np.asarray(jax_state.t))
        np.testing.assert_array_equal(np_trunc, np.asarray(jax_trunc))
        served += float(metrics["offloading_rate"].sum())
    assert served > 0  # the UAVs do serve vehicles: the UAV links are exercised


def test_chunking_does_not_change_results(setup):
    env, params, _, _ = setup
    cells, seeds, frames = _start(env, np.random.default_rng(3))
    one, _ = BatchedNumpyEnv(env.config, params, chunk=B).reset_to(cells, seeds, frames)
    many, _ = BatchedNumpyEnv(env.config, params, chunk=3).reset_to(cells, seeds, frames)
    for f in OBS_FIELDS:
        np.testing.assert_array_equal(one[f], many[f], err_msg=f)


def test_automatic_reset_starts_the_episodes_the_jax_env_would(setup):
    env, params, reset_to, _ = setup
    short_cfg = EnvConfig(num_uavs=N, episode_slots=2)
    npe = BatchedNumpyEnv(short_cfg, params, seed=1)
    _, state = npe.reset(np.random.default_rng(0), B)
    jax_cells = jax.jit(env.reset)(jax.random.PRNGKey(0), params)[1].uav_cell  # the margin deployment
    np.testing.assert_array_equal(state.uav_cell, np.broadcast_to(np.asarray(jax_cells), state.uav_cell.shape))
    acts = np.zeros((B, N), np.int32)
    _, state, _, truncated, _ = npe.step(state, acts)
    assert not truncated.any()
    obs, state, _, truncated, _ = npe.step(state, acts)
    assert truncated.all() and (state.t == 0).all()
    assert (state.start_frame <= env.num_frames - short_cfg.episode_slots - 1).all()
    # The observation after the reset is the first of the new episodes (t = 0, so T does not enter it).
    keys = jax.random.split(jax.random.PRNGKey(1), B)
    want, _ = reset_to(
        keys, jnp.asarray(state.uav_cell), jnp.asarray(state.trace_seed), jnp.asarray(state.start_frame), params
    )
    _assert_obs(want, obs, "after the automatic reset")


@pytest.mark.parametrize(
    "field,value",
    [
        ("reward", "paper"),
        ("credit", "difference"),
        ("los_model", "al-hourani"),
        ("activation", "shortage"),
        ("observe_others", False),
        ("deployment", "kmeans"),
        ("shadowing", True),
    ],
)
def test_unsupported_configurations_are_refused(setup, field, value):
    env, params, _, _ = setup
    with pytest.raises(ValueError, match=field):
        BatchedNumpyEnv(EnvConfig(num_uavs=N, **{field: value}), params)
