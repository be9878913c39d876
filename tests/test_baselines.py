"""Baselines: tabular Q-learning and opponent modelling, their shared interface; the reference policies,
the oracle and deployment search are in test_oracle_and_references.py.

The scenes are in static_scene.py, their module-scoped fixtures (``scene1``, ``scene2``, ``brute1``) in
conftest.py.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.agents import deployment_search as deployment
from jaxmec.agents import om_qlearning as om
from jaxmec.agents import qlearning as ql
from jaxmec.agents import reference as policies
from jaxmec.agents import registry, tabular
from jaxmec.agents.base import TRAINING_METRICS
from jaxmec.env import EnvConfig
from jaxmec.errors import ConfigError
from jaxmec.sim import lattice


# ------------------------------------------------------------------------ helpers
def deterministic_path(env, q, cell, steps):
    """Cells ``[steps + 1, N, 3]`` visited by the deterministic policy of ``q`` (the argmax move, ties to ``stay``)
    from ``cell [N, 3]``."""
    ecfg = env.config
    rows = jnp.arange(env.num_agents, dtype=jnp.int32)

    def body(c, _):
        a = lattice.first_max_index(q[rows, lattice.cell_to_state(c, ecfg.lattice)], lattice.action_mask(ecfg, c))
        nxt = lattice.move(ecfg, c, a)
        return nxt, nxt

    _, path = jax.lax.scan(body, jnp.asarray(cell, jnp.int32), None, length=steps)
    return jnp.concatenate([jnp.asarray(cell, jnp.int32)[None], path], axis=0)


def test_state_index_roundtrip_and_decode(scene1):
    env, params = scene1
    lat = (5, 3, 4)
    cells = lattice.all_cells(lat)
    s = lattice.cell_to_state(cells, lat)
    assert np.array_equal(np.asarray(s), np.arange(5 * 3 * 4))
    assert np.array_equal(np.asarray(lattice.state_to_cell(s, lat)), cells)
    # Decoding positions inverts lattice.cell_positions_m.
    lat1 = env.config.lattice
    cells1 = jnp.asarray(lattice.all_cells(lat1))
    xyz = lattice.cell_positions_m(env.config, cells1, params)
    dec = lattice.cells_from_positions(xyz, params.trace.area, params.altitudes_m, lat1)
    assert np.array_equal(np.asarray(dec), np.asarray(cells1))


def test_batched_td_step_rules():
    table = jnp.zeros((2, 3))
    idx = jnp.array([0, 0, 0, 4])
    td = jnp.array([1.0, 2.0, 3.0, -1.0])
    mean = tabular.batched_td_step(table, idx, td, 0.1, "mean").reshape(-1)
    np.testing.assert_allclose(np.asarray(mean), [0.2, 0, 0, 0, -0.1, 0], rtol=1e-6)
    vis = tabular.batched_td_step(table, idx, td, 0.1, "visits").reshape(-1)
    np.testing.assert_allclose(np.asarray(vis), [(1 - 0.9**3) * 2.0, 0, 0, 0, -0.1, 0], rtol=1e-5)
    half = tabular.batched_td_step(table, idx, td, 0.1, "mean", scale=0.5).reshape(-1)
    np.testing.assert_allclose(np.asarray(half), np.asarray(mean) * 0.5, rtol=1e-6)


def test_epsilon_greedy_respects_mask():
    key = jax.random.PRNGKey(0)
    mask = jax.random.uniform(key, (2000, 9)) < 0.4
    mask = mask.at[:, 0].set(True)
    values = jax.random.normal(jax.random.PRNGKey(1), (2000, 9))
    eg = jax.jit(tabular.epsilon_greedy, static_argnums=4)
    for eps in (0.0, 0.5, 1.0):
        a = eg(jax.random.PRNGKey(2), values, mask, eps, False)
        assert bool(jnp.take_along_axis(mask, a[:, None], 1).all())
    g = eg(key, values, mask, 0.0, True)
    best = np.where(np.asarray(mask), np.asarray(values), -np.inf).argmax(-1)
    assert np.array_equal(np.asarray(g), best)


def test_configs_validate_and_name_the_field():
    with pytest.raises(ConfigError, match="lr"):
        ql.QLearningConfig(lr=0.0)
    with pytest.raises(ConfigError, match="gamma"):
        ql.QLearningConfig(gamma=1.0)
    with pytest.raises(ConfigError, match="batch_rule"):
        ql.QLearningConfig(batch_rule="sum")
    with pytest.raises(ConfigError, match="num_envs"):
        om.OMQLearningConfig(num_envs=0)
    with pytest.raises(ConfigError, match="freq_prior"):
        om.OMQLearningConfig(freq_prior=0.0)
    with pytest.raises(ConfigError, match="policy"):
        policies.make_policy(EnvConfig(), "smart")
    with pytest.raises(ConfigError, match="num_envs"):
        policies.ReferenceConfig(num_envs=0)
    with pytest.raises(ConfigError, match="action_set"):
        deployment.DeploymentConfig(action_set="hex")
    with pytest.raises(ConfigError, match="shared_table"):
        om.OMQLearningConfig(shared_table=True)
    with pytest.raises(ConfigError, match="algo"):
        registry.get("dqn")
    assert tabular.iterations_for(5000, 1024) == 5  # 5000 episodes / 1024 envs, rounded up
    assert tabular.iterations_for(5000, 1) == 5000
    assert (ql.QLearningConfig().lr, ql.QLearningConfig().gamma, ql.QLearningConfig().epsilon) == (0.01, 0.9, 0.1)


# ------------------------------------------------------------------------ interface
CHUNK = 2
STEPS = 10 * 8 * 12  # 10 updates of 8 envs x 12 slots


def _algos():
    return [
        ("qlearning", (ql.QLearningConfig(num_envs=8),)),
        ("om-qlearning", (om.OMQLearningConfig(num_envs=8, lr=0.1),)),
        ("random", (policies.ReferenceConfig(8),)),
        ("static", (policies.ReferenceConfig(8),)),
        ("greedy", (policies.ReferenceConfig(8),)),
    ]


@pytest.fixture(scope="module")
def ran(scene2):
    """Every algorithm: two jitted chunks (the second with new param values) on the N = 2 static scene."""
    env, params = scene2
    out = {}
    for name, tables in _algos():
        algo = registry.get(name).build(env, params, STEPS, *tables)
        chex.clear_trace_counter()
        run = jax.jit(chex.assert_max_traces(algo.make_chunk(CHUNK), n=1))
        state = algo.init(jax.random.PRNGKey(0), params)
        state, m1 = run(state, params)
        state, m2 = run(state, params.replace(uav_power_w=jnp.float32(2.0)))  # new values: must not retrace
        out[name] = (algo, tables[0], state, m1, m2)
    chex.clear_trace_counter()
    return out


def test_every_algorithm_reports_its_metrics_and_compiles_once(scene2, ran):
    env, params = scene2
    obs, es = jax.jit(env.reset)(jax.random.PRNGKey(3), params)
    for name, (algo, cfg, state, m1, m2) in ran.items():
        assert algo.name == name and algo.num_updates == 10 and algo.steps_per_update == 8 * 12
        assert algo.metric_names[: len(TRAINING_METRICS)] == TRAINING_METRICS
        assert set(m1) == set(algo.metric_names), name
        for k, v in m2.items():
            assert v.shape == (CHUNK,) and v.dtype == jnp.float32, (name, k)
            assert np.isfinite(np.asarray(v)).all(), (name, k)
        assert np.all(np.asarray(m2["episodes_finished"]) == cfg.num_envs)
        assert int(state.update) == 2 * CHUNK
        # The policy: legal int32 actions with the one signature (policy_params, obs, env_state, env_params, key).
        pol = jax.jit(algo.policy)
        a = pol(algo.policy_params(state), obs, es, params, jax.random.PRNGKey(1))
        assert a.shape == (env.num_agents,) and a.dtype == jnp.int32
        assert bool(obs.action_mask[jnp.arange(env.num_agents), a].all())
        if name in ("qlearning", "om-qlearning"):  # the learners read the observation alone
            assert np.array_equal(
                np.asarray(a),
                np.asarray(jax.jit(algo.policy)(algo.policy_params(state), obs, None, None, jax.random.PRNGKey(1))),
            )
            assert "td_error" in algo.loss_names


def test_random_is_legal_and_static_never_moves(scene2, ran):
    env, params = scene2
    assert np.all(np.asarray(ran["static"][4]["move_rate"]) == 0.0)
    assert np.all(np.asarray(ran["random"][4]["move_rate"]) > 0.5)
    # Random from the corners never picks a move off the lattice, and uses every legal one.
    obs, es = jax.jit(env.reset_to)(jax.random.PRNGKey(0), jnp.array([[0, 0, 0], [3, 3, 0]]), 0, 0, params)
    acts = jax.jit(jax.vmap(lambda k: policies.random_policy(None, obs, es, params, k)))(
        jax.random.split(jax.random.PRNGKey(1), 500)
    )
    assert bool(jnp.take_along_axis(obs.action_mask[None], acts[..., None], -1).all())
    assert len(np.unique(np.asarray(acts[:, 0]))) == 4  # stay + the 3 moves into the lattice
    # Static is always "stay".
    assert policies.static_policy(None, obs, es, params, jax.random.PRNGKey(0)).tolist() == [0, 0]


# ------------------------------------------------------------------------ qlearning
def test_qlearning_converges_to_brute_force_best(scene1, brute1):
    env, params = scene1
    cand, totals = brute1
    best = cand[int(np.argmax(totals))]
    # The scene must be non-trivial: the best cell is strictly better than any other.
    assert np.sort(totals)[-1] > np.sort(totals)[-2] + 1e-3
    algo = ql.build(env, params, STEPS, ql.QLearningConfig(num_envs=32, lr=0.3, epsilon=0.3))
    state, m = jax.jit(algo.make_chunk(40))(algo.init(jax.random.PRNGKey(0), params), params)
    assert float(m["td_error"][-1]) < float(m["td_error"][0])
    assert float(m["mean_mos"][-1]) > float(m["mean_mos"][0])
    # From every start cell the deterministic policy walks to the best cell and stays there.
    paths = jax.jit(jax.vmap(lambda c: deterministic_path(env, state.q, c[None], 8)))(jnp.asarray(cand))
    paths = np.asarray(paths)[:, :, 0]  # [starts, steps + 1, 3]
    for start, path in zip(cand, paths, strict=True):
        assert np.array_equal(path[-1], best) and np.array_equal(path[-2], best), (start, path)


def test_qlearning_shared_table_shape(scene2):
    env, params = scene2
    st = ql.make_init(env, ql.QLearningConfig(num_envs=8, shared_table=True))(jax.random.PRNGKey(0), params)
    assert st.q.shape == (1, 16, 9)
    st = ql.make_init(env, ql.QLearningConfig(num_envs=8))(jax.random.PRNGKey(0), params)
    assert st.q.shape == (2, 16, 9)


# ------------------------------------------------------------------------ om-qlearning
def test_om_qlearning_frequencies_are_distributions(scene2, ran):
    env, params = scene2
    _, cfg, state, _, m = ran["om-qlearning"]
    assert state.q.shape == (2, 1, 16, 9, 9) and state.counts.shape == (2, 1, 16, 9)
    f = np.asarray(om.frequencies(state.counts))
    assert (f >= 0).all()
    np.testing.assert_allclose(f.sum(-1), 1.0, rtol=1e-5)
    # Every slot of every env adds exactly one observed opponent action per (agent, opponent).
    added = np.asarray(state.counts).sum((2, 3)) - cfg.freq_prior * 16 * 9
    np.testing.assert_allclose(added, 2 * CHUNK * cfg.num_envs * env.config.episode_slots)
    assert np.isfinite(np.asarray(m["model_entropy"])).all()
    # Expected values are the documented contraction of Q and f.
    ev = np.asarray(om.expected_values(state.q, state.counts))
    ev_ref = np.einsum("nksab,nksb->nsa", np.asarray(state.q), f)
    np.testing.assert_allclose(ev, ev_ref, rtol=1e-4, atol=1e-5)
    assert om.opponents(3).tolist() == [[1, 2], [0, 2], [0, 1]]
    assert om.opponents(1).tolist() == [[0]]
