"""The functional environment: API, semantics, NumPy-reference agreement, validation."""

from __future__ import annotations

import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from small_env import small_env, small_trace

from jaxmec.env import METRIC_NAMES, EnvConfig, EnvState, Observation, UAVMecEnv
from jaxmec.errors import ConfigError
from jaxmec.sim import deployment, lattice, observation
from jaxmec.sim.config import ACTION_SETS
from jaxmec.sim.params import make_params
from jaxmec.sim.reference.env_np import NumpyUAVMecEnv
from jaxmec.traces.synthetic import make_synthetic_trace


@pytest.fixture(scope="module")
def trace():
    return small_trace()


_env = small_env


def test_shapes_and_types(trace):
    env, params = _env(trace)
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    assert isinstance(obs, Observation) and isinstance(state, EnvState)
    n, a = env.num_agents, env.num_actions
    assert obs.local.shape == (n, 11, 11, 4) and obs.local.dtype == jnp.float32
    assert obs.global_map.shape == (n, 5, 5, 4)
    assert obs.vector.shape == (n, 6)
    assert obs.action_mask.shape == (n, a) and obs.action_mask.dtype == jnp.bool_
    assert obs.uav_positions_m.shape == (n, 3)
    out = jax.jit(env.step)(jax.random.PRNGKey(1), state, jnp.zeros(n, jnp.int32), params)
    obs2, state2, reward, term, trunc, info = out
    assert reward.shape == () and reward.dtype == jnp.float32
    assert term.dtype == jnp.bool_ and trunc.dtype == jnp.bool_
    for k in METRIC_NAMES:
        assert info[k].shape == ()
    assert isinstance(info["final_obs"], Observation)


def test_step_compiles_once(trace):
    env, params = _env(trace)
    calls = {"n": 0}

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(key, state, actions, params):
        calls["n"] += 1
        return env.step(key, state, actions, params)

    chex.clear_trace_counter()
    _, state = env.reset(jax.random.PRNGKey(0), params)
    for i in range(5):
        _, state, *_ = step(jax.random.PRNGKey(i), state, jnp.full((env.num_agents,), i % 9, jnp.int32), params)
    # A different parameter *value* (same shapes) must not retrace either.
    params2 = params.replace(uav_power_w=jnp.float32(2.0))
    step(jax.random.PRNGKey(9), state, jnp.zeros(env.num_agents, jnp.int32), params2)
    assert calls["n"] == 1


def test_determinism_and_independence(trace):
    env, params = _env(trace, deployment="random")
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(7), 16)
    o1, s1 = reset(keys, params)
    o2, s2 = reset(keys, params)
    chex.assert_trees_all_equal(o1, o2)
    chex.assert_trees_all_equal(s1, s2)
    # Distinct keys draw different traffic / deployments.
    assert len({(int(a), int(b)) for a, b in zip(s1.trace_seed, s1.start_frame, strict=True)}) > 4
    # An env's trajectory does not depend on the other envs in the batch.
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    acts = jax.random.randint(jax.random.PRNGKey(1), (16, env.num_agents), 0, env.num_actions)
    skeys = jax.random.split(jax.random.PRNGKey(2), 16)
    batch = step(skeys, s1, acts, params)
    single = jax.jit(env.step)(skeys[5], jax.tree.map(lambda x: x[5], s1), acts[5], params)
    chex.assert_trees_all_close(jax.tree.map(lambda x: x[5], batch), single, rtol=1e-5, atol=1e-5)


def test_truncation_and_auto_reset(trace):
    env, params = _env(trace, episode_slots=5)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    step = jax.jit(env.step)
    for i in range(5):
        obs, state_new, _, term, trunc, info = step(jax.random.PRNGKey(i + 1), state, jnp.zeros(5, jnp.int32), params)
        assert not bool(term)
        assert bool(trunc) == (i == 4)
        if i < 4:
            assert int(state_new.t) == i + 1
            chex.assert_trees_all_equal(obs, info["final_obs"])
        state = state_new
    assert int(state.t) == 0  # reset happened
    # The final observation is the last slot's (t = T), not the reset one.
    assert np.allclose(np.asarray(info["final_obs"].vector[:, 3]), 1.0)
    assert np.allclose(np.asarray(obs.vector[:, 3]), 0.0)


@pytest.mark.parametrize("action_set", sorted(ACTION_SETS))
def test_moves_are_clipped_and_masked(trace, action_set):
    env, params = _env(trace, action_set=action_set, lattice_xy=(4, 3), raster_size=12, window_size=5, global_size=4)
    corner = jnp.array([[0, 0, 0]] * env.num_agents, jnp.int32)
    mask = lattice.action_mask(env.config, corner)
    deltas = ACTION_SETS[action_set]
    expected = (deltas >= 0).all(-1)
    assert np.array_equal(np.asarray(mask[0]), expected)
    for a in range(env.num_actions):
        moved = lattice.move(env.config, corner, jnp.full((env.num_agents,), a, jnp.int32))
        assert (np.asarray(moved) >= 0).all()
        assert (np.asarray(moved) <= np.array([3, 2, 3])).all()
    assert bool(mask[:, 0].all())  # "stay" is always legal


def test_margin_deployment_spreads_over_boundary(trace):
    env, params = _env(trace, num_uavs=4)
    cells = np.asarray(deployment.initial_cells(env.config, jax.random.PRNGKey(0), 0, 0, params))
    # BS at the centre of a square area: the four corners are farthest and spread.
    assert {tuple(c[:2]) for c in cells} == {(0, 0), (0, 9), (9, 0), (9, 9)}
    assert (cells[:, 2] == 1).all()  # 100 m level


def test_kmeans_deployment_is_near_vehicles(trace):
    env, params = _env(trace, deployment="kmeans", num_uavs=3)
    cells = np.asarray(deployment.initial_cells(env.config, jax.random.PRNGKey(0), 0, 0, params))
    assert cells.shape == (3, 3)
    assert (cells[:, :2] >= 0).all() and (cells[:, :2] <= 9).all()


def test_obs_channels_are_consistent(trace):
    env, params = _env(trace)
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    c = env.config.window_size // 2
    assert np.allclose(np.asarray(obs.local[:, c, c, 3]), 1.0)
    assert np.allclose(np.asarray(obs.local[..., 3]).sum((1, 2)), 1.0)
    # Global map: total vehicle mass equals present vehicles * scale / R^2 * ... (average pool).
    present = float(params.trace.present[state.trace_seed, state.start_frame].sum())
    scale = env.config.raster_size**2 / env.num_slots_m
    g_sum = float(obs.global_map[0, ..., 0].sum()) * (env.config.raster_size // env.config.global_size) ** 2
    assert np.isclose(g_sum, present * scale, rtol=1e-5)
    # Poor-QoE vehicles are a subset of vehicles.
    assert (np.asarray(obs.local[..., 1]) <= np.asarray(obs.local[..., 0]) + 1e-6).all()


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"reward": "paper"},
        {"reward": "mos", "activation": "shortage"},
        {"credit": "difference", "num_uavs": 4},
        {"credit": "difference", "reward": "paper", "activation": "shortage", "observe_others": False},
        {"credit": "difference", "reward": "monitoring", "num_uavs": 3},
        {"reward": "monitoring", "monitoring_density_weight": True, "action_set": "full27"},
        {"los_model": "al-hourani", "bs_model": "paper", "action_set": "axis7", "num_uavs": 3},
        {"los_model": "3gpp-uma", "action_set": "axis7", "num_uavs": 3},
        {"los_model": "3gpp-umi", "action_set": "full27", "num_uavs": 2},
        {"los_model": "3gpp-rma", "action_set": "cube9", "num_uavs": 3},
        {"action_set": "cube9", "num_uavs": 7, "lattice_xy": (8, 6)},
    ],
)
def test_matches_numpy_reference(trace, kw):
    """Random rollouts of the JAX env equal the NumPy reference (obs, reward, metrics)."""
    env, params = _env(trace, **kw)
    ref = NumpyUAVMecEnv(env.config, params)
    b = 4
    rng = np.random.default_rng(0)
    seeds = rng.integers(0, trace.num_seeds, b)
    frames = rng.integers(0, trace.num_frames - env.config.episode_slots, b)
    gx, gy = env.config.lattice_xy
    cells = np.stack(
        [
            rng.integers(0, gx, (b, env.num_agents)),
            rng.integers(0, gy, (b, env.num_agents)),
            rng.integers(0, env.config.num_altitudes, (b, env.num_agents)),
        ],
        -1,
    )
    reset_to = jax.jit(jax.vmap(env.reset_to, in_axes=(0, 0, 0, 0, None)))
    step = jax.jit(jax.vmap(env.step_env, in_axes=(0, 0, 0, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    obs, state = reset_to(keys, jnp.asarray(cells), jnp.asarray(seeds), jnp.asarray(frames), params)
    robs, rstate = ref.reset_to(cells, seeds, frames)
    _compare_obs(obs, robs)
    for _ in range(env.config.episode_slots):
        acts = rng.integers(0, env.num_actions, (b, env.num_agents))
        obs, state, reward, _, trunc, info = step(keys, state, jnp.asarray(acts, jnp.int32), params)
        robs, rstate, rreward, rtrunc, rinfo = ref.step(rstate, acts)
        _compare_obs(obs, robs)
        np.testing.assert_allclose(np.asarray(reward), rreward, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(np.asarray(trunc), rtrunc)
        for k in (*METRIC_NAMES, "team_reward"):
            np.testing.assert_allclose(np.asarray(info[k]), rinfo[k], rtol=2e-4, atol=2e-4, err_msg=k)


def _compare_obs(obs, robs) -> None:
    for name in ("local", "global_map", "vector", "uav_positions_m"):
        np.testing.assert_allclose(np.asarray(getattr(obs, name)), robs[name], rtol=1e-4, atol=1e-4, err_msg=name)
    np.testing.assert_array_equal(np.asarray(obs.action_mask), robs["action_mask"])


def test_margin_matches_numpy_reference(trace):
    for n in (1, 3, 5, 10):
        env, params = _env(trace, num_uavs=n)
        ref = NumpyUAVMecEnv(env.config, params)
        cells = deployment.initial_cells(env.config, jax.random.PRNGKey(0), 0, 0, params)
        np.testing.assert_array_equal(np.asarray(cells), ref.margin_cells())


def test_params_sweep_vmaps_without_recompiling(trace):
    env, params = _env(trace)
    powers = jnp.array([0.1, 1.0, 10.0], jnp.float32)
    sweep = jax.tree.map(lambda x: x, params).replace(uav_power_w=powers)
    axes = jax.tree.map(lambda _: None, params).replace(uav_power_w=0)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    out = jax.jit(jax.vmap(env.step, in_axes=(None, None, None, axes)))(
        jax.random.PRNGKey(1), state, jnp.zeros(5, jnp.int32), sweep
    )
    offl = np.asarray(out[5]["offloading_rate"])
    assert offl.shape == (3,)
    assert offl[0] <= offl[1] <= offl[2]  # more UAV power -> more vehicles prefer UAVs


def test_large_random_rollout_runs(trace):
    """4096 envs x 100 slots of random actions in one jitted scan (seconds on 2 cores)."""
    tr = make_synthetic_trace(seed=0, num_seeds=2, num_frames=101, num_slots=100)
    env = UAVMecEnv(EnvConfig(episode_slots=100), tr)
    params = env.default_params()
    b = 4096

    @jax.jit
    def rollout(key):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, b), params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            acts = jax.random.randint(ka, (b, env.num_agents), 0, env.num_actions)
            _, state, r, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(ks, b), state, acts, params
            )
            return state, info["mean_mos"].mean()

        return jax.lax.scan(body, state, jax.random.split(key, 100))[1]

    mos = np.asarray(rollout(jax.random.PRNGKey(0)))
    assert mos.shape == (100,) and np.isfinite(mos).all() and (mos >= 1).all() and (mos <= 4.5).all()


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"num_uavs": 0}, "num_uavs"),
        ({"num_uavs": 2.5}, "num_uavs"),
        ({"window_size": 10}, "window_size"),
        ({"window_size": 99}, "window_size"),
        ({"raster_size": 20, "global_size": 3}, "global_size"),
        ({"lattice_xy": (30, 10)}, "lattice_xy[0]"),
        ({"action_set": "hex6"}, "action_set"),
        ({"reward": "profit"}, "reward"),
        ({"activation": "never"}, "activation"),
        ({"deployment": "grid"}, "deployment"),
        ({"episode_slots": 0}, "episode_slots"),
    ],
)
def test_config_errors_name_the_field(kw, field):
    with pytest.raises(ConfigError, match="^" + re.escape(field)):
        EnvConfig(**kw)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"uav_power_w": -1.0}, "uav_power_w"),
        ({"bs_bandwidth_hz": 0.0}, "bs_bandwidth_hz"),
        ({"coverage_radius_m": float("nan")}, "coverage_radius_m"),
        ({"warp_factor": 9.0}, "unknown environment parameter"),
        ({"los_preset": "lunar"}, "los_preset"),
        ({"altitudes_m": (100.0, 50.0, 150.0, 200.0)}, "altitudes_m"),
        ({"bs_position_m": (1e6, 0.0)}, r"bs_position_m\[0\]"),
    ],
)
def test_param_errors_name_the_field(trace, kw, field):
    with pytest.raises(ConfigError, match=field):
        make_params(trace, **kw)


def test_episode_longer_than_trace_is_refused(trace):
    with pytest.raises(ConfigError, match="episode_slots"):
        UAVMecEnv(EnvConfig(episode_slots=trace.num_frames), trace)


def test_step_batch_equals_vmapped_step(trace):
    env, params = _env(trace, episode_slots=3, deployment="random")
    b = 6
    keys = jax.random.split(jax.random.PRNGKey(0), b)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    # Desynchronise the episodes so that only some envs end in a given slot.
    state = state.replace(t=jnp.arange(b, dtype=jnp.int32) % 3)
    vstep = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    bstep = jax.jit(env.step_batch)
    s1 = s2 = state
    for i in range(4):
        k = jax.random.split(jax.random.PRNGKey(i + 1), b)
        acts = jax.random.randint(jax.random.PRNGKey(100 + i), (b, env.num_agents), 0, env.num_actions)
        out1 = vstep(k, s1, acts, params)
        out2 = bstep(k, s2, acts, params)
        chex.assert_trees_all_close(out1, out2, rtol=1e-6, atol=1e-6)
        s1, s2 = out1[1], out2[1]


def test_numpy_vectorised_observation_equals_loop_version(trace):
    env, params = _env(trace, num_uavs=4, action_set="full27")
    ref = NumpyUAVMecEnv(env.config, params)
    rng = np.random.default_rng(1)
    cells = np.stack([rng.integers(0, 10, (3, 4)), rng.integers(0, 10, (3, 4)), rng.integers(0, 4, (3, 4))], -1)
    res = ref.evaluate(cells, np.array([0, 1, 2]), np.array([0, 5, 9]))
    t = np.array([0, 3, 7])
    slow, fast = ref.observe(res, cells, t), ref.observe_vectorised(res, cells, t)
    for key in slow:
        np.testing.assert_allclose(fast[key], slow[key], atol=1e-12, err_msg=key)


def test_raster_binning_is_robust_to_one_ulp_at_cell_boundaries(trace):
    """A vehicle exactly on a cell boundary lands in the same cell whether ``x / area * R`` rounds up or
    down by one ulp (two compiled programs, e.g. 1 vs 2 devices, may differ there)."""
    env, params = _env(trace, num_uavs=2)
    area = np.asarray(params.trace.area, np.float32)
    cell = area[0] / env.config.raster_size
    on = np.float32(5 * cell)
    xy = np.array([[on, on], [np.nextafter(on, np.float32(0)), np.nextafter(on, np.float32(1e9))]], np.float32)
    cells = np.asarray(observation.raster_cells(env.config, jnp.asarray(xy), params))
    assert (cells == 5).all(), cells
    ref = NumpyUAVMecEnv(env.config, params)
    assert (ref.raster_cell(xy.astype(np.float64)) == cells).all()
    mid = np.array([[np.float32(5.5 * cell)] * 2], np.float32)  # cell interiors are untouched
    assert (np.asarray(observation.raster_cells(env.config, jnp.asarray(mid), params)) == 5).all()


def test_mos_is_the_default_reward_everywhere(trace):
    """The env and training share one default reward: the dense mean MOS (the paper's Eq. 12 is ``paper``)."""
    from jaxmec.experiment.config import TrainConfig

    assert EnvConfig().reward == TrainConfig().env.reward == "mos"
    env, params = _env(trace)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    _, _, reward, _, _, info = jax.jit(env.step)(jax.random.PRNGKey(1), state, jnp.zeros(5, jnp.int32), params)
    assert float(reward) == pytest.approx(float(info["mean_mos"]))


def test_difference_rewards_credit_each_uav_with_its_marginal_contribution(trace):
    """A UAV stacked on another adds nothing (ties go to the lower index): its difference reward is 0; a UAV
    alone over vehicles earns a positive one; the team reward stays in info."""
    env, params = _env(trace, credit="difference", num_uavs=3)
    _, state = env.reset(jax.random.PRNGKey(0), params)
    state = state.replace(uav_cell=state.uav_cell.at[1].set(state.uav_cell[0]))
    _, _, reward, _, _, info = jax.jit(env.step_env)(jax.random.PRNGKey(1), state, jnp.zeros(3, jnp.int32), params)
    assert reward.shape == (3,) and reward.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(reward[:2]), 0.0, atol=1e-6)
    team_env, _ = _env(trace, num_uavs=3)
    _, _, team, _, _, _ = jax.jit(team_env.step_env)(jax.random.PRNGKey(1), state, jnp.zeros(3, jnp.int32), params)
    assert float(info["team_reward"]) == pytest.approx(float(team))
    # Removing every UAV but one, one at a time, never raises the total MOS: rewards are >= 0 for `mos`.
    for seed in range(4):
        _, st = env.reset(jax.random.PRNGKey(seed), params)
        r = jax.jit(env.step_env)(jax.random.PRNGKey(seed), st, jnp.zeros(3, jnp.int32), params)[2]
        assert (np.asarray(r) >= -1e-6).all()


def test_partial_observation_hides_the_other_uavs(trace):
    env, params = _env(trace, observe_others=False)
    full, _ = _env(trace)
    key = jax.random.PRNGKey(0)
    obs, state = jax.jit(env.reset)(key, params)
    obs_full, _ = jax.jit(full.reset)(key, params)
    assert float(jnp.abs(obs.local[..., 2]).sum()) == 0.0 and float(jnp.abs(obs.global_map[..., 2]).sum()) == 0.0
    assert float(jnp.abs(obs_full.local[..., 2]).sum()) + float(jnp.abs(obs_full.global_map[..., 2]).sum()) > 0
    np.testing.assert_array_equal(np.asarray(obs.local[..., :2]), np.asarray(obs_full.local[..., :2]))
    # Beyond the sensing range the global map is blank; a range covering the area shows everything.
    wide = params.replace(sensing_range_m=jnp.float32(1e6))
    obs_wide, _ = jax.jit(env.reset)(key, wide)
    np.testing.assert_array_equal(np.asarray(obs_wide.global_map[..., :2]), np.asarray(obs_full.global_map[..., :2]))
    assert float(obs.global_map[..., 0].sum()) < float(obs_wide.global_map[..., 0].sum())
