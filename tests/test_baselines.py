"""Baselines: tabular Q-learning, opponent modelling, reference policies, oracle, deployment.

Everything runs on tiny scenes: a *static* synthetic trace (vehicles that never move, all
present) on a 4 x 4 x 1 lattice, where the best UAV positions can be found by brute force.
"""

from __future__ import annotations

import itertools
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.agents import deployment_search as deployment
from jaxmec.agents import om_qlearning as om
from jaxmec.agents import oracle, registry, tabular
from jaxmec.agents import qlearning as ql
from jaxmec.agents import reference as policies
from jaxmec.agents.base import TRAINING_METRICS
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.errors import ConfigError
from jaxmec.experiment.evaluate import add_oracle_references, evaluate_policies
from jaxmec.sim import deployment as sim_deployment
from jaxmec.sim import lattice, physics
from jaxmec.sim.params import make_params
from jaxmec.traces.schema import SCHEMA_VERSION, TraceBank
from jaxmec.traces.synthetic import make_synthetic_trace

AREA = 400.0


def static_trace(num_frames: int = 40) -> TraceBank:
    """One seed, vehicles at fixed positions every frame: a dense cluster, a smaller one, a few strays."""
    rng = np.random.default_rng(0)
    big = np.array([290.0, 110.0]) + rng.normal(0, 15, (10, 2))
    small = np.array([80.0, 320.0]) + rng.normal(0, 15, (5, 2))
    stray = rng.uniform(0, AREA, (3, 2))
    xy = np.clip(np.concatenate([big, small, stray]), 1.0, AREA - 1.0).astype(np.float32)
    m = xy.shape[0]
    pos = np.broadcast_to(xy, (1, num_frames, m, 2)).copy()
    present = np.ones((1, num_frames, m), bool)
    return TraceBank(
        positions=pos, present=present, speeds=np.zeros((1, num_frames, m), np.float32),
        vehicle_ids=np.broadcast_to(np.arange(m, dtype=np.int32), (1, num_frames, m)).copy(),
        block_density=np.zeros((1, num_frames, 1), np.float32),
        block_centres=np.array([[AREA / 2, AREA / 2]], np.float32),
        block_lane_length=np.array([400.0], np.float32), overflow=np.zeros((1,), np.int32),
        area=np.array([AREA, AREA], np.float32), bs_position=np.array([AREA / 2, AREA / 2], np.float32),
        road_segments=np.zeros((1, 2, 2), np.float32), dt_s=10.0,
        meta_json=json.dumps({"schema_version": SCHEMA_VERSION, "scenario": "static-test"}),
    )


def static_env(n: int, **kw) -> tuple[UAVMecEnv, object]:
    cfg = dict(num_uavs=n, lattice_xy=(4, 4), num_altitudes=1, raster_size=4, window_size=3, global_size=2,
               episode_slots=12, reward="mos", deployment="random")
    cfg.update(kw)
    tr = static_trace()
    env = UAVMecEnv(EnvConfig(**cfg), tr)
    params = make_params(tr, num_altitudes=1, altitudes_m=(100.0,), bs_position_m=(10.0, 10.0),
                         coverage_radius_m=150.0)
    return env, params


@pytest.fixture(scope="module")
def scene1():
    return static_env(1)


@pytest.fixture(scope="module")
def scene2():
    return static_env(2)


_TOTAL_FNS: dict = {}


def _all_totals(env, params, cells_batch) -> np.ndarray:
    """Total MOS ``[K]`` of frame 1 for each configuration ``cells_batch [K, N, 3]`` (one jitted vmap per env)."""
    if id(env) not in _TOTAL_FNS:
        def total(c, p):
            return physics.simulate_slot(env.config, jax.random.PRNGKey(0), c, 0, 1, p).metrics["total_mos"]

        _TOTAL_FNS[id(env)] = (env, jax.jit(jax.vmap(total, in_axes=(0, None))))
    return np.asarray(_TOTAL_FNS[id(env)][1](jnp.asarray(cells_batch, jnp.int32), params))


def _total(env, params, cells) -> float:
    return float(_all_totals(env, params, np.asarray(cells)[None])[0])


@pytest.fixture(scope="module")
def brute1(scene1):
    env, params = scene1
    cand = lattice.all_cells(env.config.lattice)
    totals = _all_totals(env, params, cand[:, None, :])
    return cand, totals


# ------------------------------------------------------------------------ helpers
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
            assert np.array_equal(np.asarray(a), np.asarray(jax.jit(algo.policy)(
                algo.policy_params(state), obs, None, None, jax.random.PRNGKey(1))))
            assert "td_error" in algo.loss_names


def test_random_is_legal_and_static_never_moves(scene2, ran):
    env, params = scene2
    assert np.all(np.asarray(ran["static"][4]["move_rate"]) == 0.0)
    assert np.all(np.asarray(ran["random"][4]["move_rate"]) > 0.5)
    # Random from the corners never picks a move off the lattice, and uses every legal one.
    obs, es = jax.jit(env.reset_to)(jax.random.PRNGKey(0), jnp.array([[0, 0, 0], [3, 3, 0]]), 0, 0, params)
    acts = jax.jit(jax.vmap(lambda k: policies.random_policy(None, obs, es, params, k)))(
        jax.random.split(jax.random.PRNGKey(1), 500))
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
    # From every start cell the greedy policy walks to the best cell and stays there.
    paths = jax.jit(jax.vmap(lambda c: ql.greedy_path(env, state.q, c[None], 8)))(jnp.asarray(cand))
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


# ------------------------------------------------------------------------ reference policies
def test_greedy_moves_toward_density(scene1):
    env, params = scene1
    pos, present = params.trace.positions[0, 0], params.trace.present[0, 0]
    # The densest lattice column of the static scene holds the big cluster (around (290, 110) m).
    target = jax.jit(lambda c: policies.greedy_targets(env.config, c, pos, present, params))(jnp.array([[0, 3, 0]]))
    assert target.tolist() == [[2, 1]]

    def walk(cell, _):
        cell = lattice.move(env.config, cell, policies.greedy_actions(env.config, cell, target))
        return cell, ((cell[0, :2] - target[0]) ** 2).sum()

    _, dists = jax.jit(lambda c: jax.lax.scan(walk, c, None, length=5))(jnp.array([[0, 3, 0]]))
    dists = np.asarray(dists).tolist()
    assert dists[0] < 5 and dists[-1] == 0 and all(b <= a for a, b in zip(dists, dists[1:], strict=False))


def test_greedy_two_uavs_split_the_clusters(scene2):
    env, params = scene2
    pos, present = params.trace.positions[0, 0], params.trace.present[0, 0]
    # UAV 1 is nearer the big cluster: it takes it; UAV 0 takes the next densest uncovered cell.
    tgt = jax.jit(lambda c: policies.greedy_targets(env.config, c, pos, present, params))(
        jnp.array([[0, 3, 0], [3, 0, 0]]))
    assert tgt[1].tolist() == [2, 1]
    assert tgt[0].tolist() == [0, 3]


# ------------------------------------------------------------------------ oracle
def test_oracle_equals_brute_force_n1(scene1, brute1):
    env, params = scene1
    cand, totals = brute1
    cells = jax.jit(lambda: oracle.oracle_cells(env.config, jax.random.PRNGKey(0), 0, 1, params))()
    assert np.array_equal(np.asarray(cells[0]), cand[int(np.argmax(totals))])


def test_oracle_n2_is_greedy_sequential_and_duplicates_are_inert(scene1, scene2, brute1):
    env1, p1 = scene1
    env2, p2 = scene2
    cand, totals1 = brute1
    # An exact duplicate UAV serves nobody (max-SNR ties go to the lowest index).
    dup = _all_totals(env2, p2, np.stack([cand, cand], 1))
    np.testing.assert_allclose(dup, totals1, rtol=1e-6)
    first = cand[int(np.argmax(totals1))]
    pairs = np.stack([np.broadcast_to(first, cand.shape), cand], 1)
    second = cand[int(np.argmax(_all_totals(env2, p2, pairs)))]
    cells = np.asarray(jax.jit(lambda: oracle.oracle_cells(env2.config, jax.random.PRNGKey(0), 0, 1, p2))())
    assert np.array_equal(cells, np.stack([first, second]))
    # Compared with every pair by brute force: close to the joint optimum, above BS only and any single UAV.
    all_pairs = np.array([[a, b] for a, b in itertools.product(cand, cand)])
    best_pair = _all_totals(env2, p2, all_pairs).max()
    got = _total(env2, p2, cells)
    assert got >= 0.97 * best_pair and got >= totals1.max()
    bs_total = _total(env2, oracle.bs_only_params(p2), cells)
    assert bs_total < got and _total(env2, oracle.bs_only_params(p2), [[3, 3, 0], [2, 1, 0]]) == bs_total


def test_reference_rollouts_and_share_of_gain(scene2):
    env, params = scene2
    res = evaluate_policies(env, params, {"static": (policies.static_policy, [None, None])}, 3, 0)
    add_oracle_references(env, params, res, 3, 0, 2)
    assert set(res) == {"oracle", "bs_only", "static"}
    mean = {k: v["mean_mos"]["mean"] for k, v in res.items()}
    assert res["bs_only"]["offloading_rate"]["mean"] == 0.0 and res["bs_only"]["uavs_offloading"]["mean"] == 0.0
    assert mean["oracle"] > mean["bs_only"]
    assert mean["bs_only"] <= mean["static"] <= mean["oracle"] + 1e-4
    assert res["oracle"]["share_of_oracle_gain"]["mean"] == pytest.approx(1.0)
    assert res["bs_only"]["share_of_oracle_gain"]["mean"] == pytest.approx(0.0)
    assert float(oracle.share_of_oracle_gain(3.0, 2.0, 4.0)) == pytest.approx(0.5)
    # The oracle's cells each slot are those of oracle_cells for the frame just played.
    from jaxmec.sim import rollout

    _, es = rollout.reset_batch(env, params, jax.random.PRNGKey(5), 1)
    cells, _ = jax.jit(oracle.oracle_placement(env.config, params))(None, None, es, jax.random.PRNGKey(0))
    frame = int(es.start_frame[0]) + 1
    ref = oracle.oracle_cells(env.config, jax.random.PRNGKey(0), int(es.trace_seed[0]), frame, params)
    assert np.array_equal(np.asarray(cells[0]), np.asarray(ref))


# ------------------------------------------------------------------------ deployment
def test_qlearning_deployment_finds_the_best_cell(scene1, brute1):
    env, params = scene1
    cand, totals = brute1
    cfg = deployment.DeploymentConfig(num_envs=8, num_iterations=10, episode_slots=8, action_set="planar9")
    res = deployment.deployment_search(env, params, jax.random.PRNGKey(0), 0, 1, cfg)
    assert np.array_equal(np.asarray(res.cells[0]), cand[int(np.argmax(totals))])
    assert float(res.total_mos) == pytest.approx(totals.max(), rel=1e-6)
    assert float(res.total_mos) >= float(res.initial_total_mos)
    cells = deployment.qlearning_deployment(env, params, jax.random.PRNGKey(0), 0, 1, cfg)  # cached compile
    assert cells.shape == (1, 3) and cells.dtype == jnp.int32
    _, st = jax.jit(env.reset_to)(jax.random.PRNGKey(0), cells, 0, 1, params)
    assert np.array_equal(np.asarray(st.uav_cell), np.asarray(cells))


def test_fixed_deployment_starts_every_episode_at_the_given_cells(scene2):
    _, tr_params = scene2
    env, _ = static_env(2, deployment="fixed")
    cells = [[0, 3, 0], [2, 1, 0]]
    params = make_params(env.trace, num_altitudes=1, altitudes_m=(100.0,), bs_position_m=(10.0, 10.0),
                         deployment_cells=cells)
    env.check_params(params)
    for k in range(3):
        _, st = jax.jit(env.reset)(jax.random.PRNGKey(k), params)
        assert np.asarray(st.uav_cell).tolist() == cells
    with pytest.raises(ConfigError, match=r"deployment_cells.*\[2, 3\]"):
        env.reset(jax.random.PRNGKey(0), tr_params)  # no cells given
    with pytest.raises(ConfigError, match="leave the lattice"):
        env.check_params(tr_params.replace(deployment_cells=jnp.asarray([[0, 4, 0], [0, 0, 0]], jnp.int32)))
    with pytest.raises(ConfigError, match=r"deployment_cells\[0\]\[0\]: expected an integer"):
        make_params(env.trace, num_altitudes=1, deployment_cells=[[0.5, 1, 0]])


def test_qlearning_deployment_averaged_over_frames(scene2):
    env, params = scene2
    cfg = deployment.DeploymentConfig(num_envs=8, num_iterations=6, episode_slots=6, action_set="planar9",
                                      num_frames=3)
    qenv, _ = static_env(2, deployment="qlearning")
    filled, res = deployment.fill_deployment_cells(qenv, params, jax.random.PRNGKey(0), cfg)
    # The search starts from `margin` (the deployment being searched has no cells yet) ...
    margin = sim_deployment.margin_deployment(qenv.config, params)
    assert np.array_equal(np.asarray(res.initial_cells), np.asarray(margin))
    # ... and keeps the best configuration it saw: at least the start, recomputed independently here.
    totals = [_all_totals(env, params, np.asarray(c)[None]) for c in (res.cells, res.initial_cells)]
    assert float(res.total_mos) == pytest.approx(float(totals[0][0]), rel=1e-5)  # static scene: all frames alike
    assert float(res.total_mos) >= float(res.initial_total_mos) - 1e-5
    _, st = jax.jit(qenv.reset)(jax.random.PRNGKey(3), filled)
    assert np.array_equal(np.asarray(st.uav_cell), np.asarray(res.cells))


def test_qlearning_deployment_through_the_cli(tmp_path):
    """`--set env.deployment=qlearning`: the searched cells are saved in config.json and used by eval/resume."""
    from jaxmec.commands import main
    from jaxmec.experiment.config import load_json

    out = tmp_path / "qdep"
    argv = ["train", "--algo", "qlearning", "--scenario", "synthetic", "--uavs", "2", "--envs", "4", "--seeds", "1",
            "--total-steps", "80", "--out", str(out), "--no-progress", "--set", "env.episode_slots=10",
            "--set", "env.deployment=qlearning", "--set", "baselines.deployment.num_iterations=2",
            "--set", "baselines.deployment.num_envs=4", "--set", "baselines.deployment.num_frames=2",
            "--set", "baselines.qlearning.epsilon=0.2", "--set", "updates_per_chunk=1", "--set", "checkpoint_every=1",
            "--stop-after-updates", "1"]
    assert main(argv) == 0
    cfg = load_json(out / "config.json")
    cells = cfg.env_params.deployment_cells
    assert np.asarray(cells).shape == (2, 3)
    assert cfg.baselines.qlearning.epsilon == 0.2
    run = json.loads((out / "run.json").read_text())
    assert run["describe"]["config"]["epsilon"] == 0.2
    resume = argv[:-2] + ["--resume"]  # drop --stop-after-updates 1
    assert main(resume) == 0  # the saved cells do not count as a changed config
    assert main(["eval", "--run", str(out), "--episodes", "2", "--replicates", "1", "--no-oracle"]) == 0
    assert load_json(out / "config.json").env_params.deployment_cells == cells


@pytest.mark.slow
def test_qlearning_learns_on_synthetic_traffic():
    """Moving traffic, N = 3, default lattice: Q-learning ends above random (slow: ~15 s)."""
    tr = make_synthetic_trace(seed=2, num_seeds=2, num_frames=130, num_slots=60)
    env = UAVMecEnv(EnvConfig(num_uavs=3, reward="mos"), tr)
    params = env.default_params()
    algo = ql.build(env, params, 10**6, ql.QLearningConfig(num_envs=256, lr=0.1))
    _, m = jax.jit(algo.make_chunk(20))(algo.init(jax.random.PRNGKey(0), params), params)
    rnd = policies.build(env, params, 10**6, policies.ReferenceConfig(256), "random")
    _, mr = jax.jit(rnd.make_chunk(2))(rnd.init(jax.random.PRNGKey(1), params), params)
    assert float(m["mean_mos"][-3:].mean()) > float(mr["mean_mos"].mean())


@pytest.mark.parametrize("algo", ["qlearning", "om-qlearning", "random", "static", "greedy", "ac"])
def test_every_algorithm_runs_through_train_and_eval_cli(tmp_path, algo):
    """`jaxmec train --algo X` and `jaxmec eval` work for every registered algorithm; each writes its own metric
    schema (the shared training metrics first, then its own, e.g. Q-learning's td_error) to metrics.csv.
    (The reference rows of the evaluation are exercised once, with Q-learning.)"""
    import csv

    from jaxmec.commands import main

    assert algo in registry.names()
    out = tmp_path / algo
    argv = ["train", "--algo", algo, "--scenario", "synthetic", "--uavs", "2", "--envs", "4", "--seeds", "2",
            "--total-steps", "80", "--out", str(out), "--no-progress", "--set", "env.episode_slots=10",
            "--set", "updates_per_chunk=1", "--set", "checkpoint_every=1"]
    if algo == "ac":
        argv += ["--set", "ppo.num_steps=5", "--set", "ppo.num_minibatches=2"]
    assert main(argv) == 0, algo
    with (out / "metrics.csv").open() as f:
        header = next(csv.reader(f))
    refs = [] if algo == "qlearning" else ["--no-references"]
    assert main(["eval", "--run", str(out), "--episodes", "2", "--replicates", "2", "--no-oracle", *refs]) == 0, algo
    res = json.loads((out / "eval.json").read_text())
    assert np.isfinite(res["policies"]["trained"]["mean_mos"]["mean"]), algo
    assert ("random" in res["policies"]) == (algo == "qlearning")
    spec = registry.get(algo)
    assert header[:3] == ["update", "seed", "env_steps"] and header[-2:] == ["sps", "wall_time_s"], algo
    assert header[3:3 + len(TRAINING_METRICS)] == list(TRAINING_METRICS), algo
    assert spec.name == algo
    own = {"qlearning": "td_error", "om-qlearning": "model_entropy", "ac": "policy_loss"}
    if algo in own:
        assert own[algo] in header
    if algo == "greedy":
        assert "policy_loss" not in header
