"""Reference policies (greedy heuristic), the oracle and deployment search; the learners are in test_baselines.py.

The scenes are in static_scene.py, their module-scoped fixtures (``scene1``, ``scene2``, ``brute1``) in
conftest.py.
"""

from __future__ import annotations

import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from static_scene import all_totals, static_env, total_mos

from jaxmec.agents import deployment_search as deployment
from jaxmec.agents import oracle, registry
from jaxmec.agents import qlearning as ql
from jaxmec.agents import reference as policies
from jaxmec.agents.base import TRAINING_METRICS
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.errors import ConfigError
from jaxmec.experiment.evaluate import add_oracle_references, evaluate_policies
from jaxmec.sim import deployment as sim_deployment
from jaxmec.sim import lattice
from jaxmec.sim.params import make_params
from jaxmec.traces.synthetic import make_synthetic_trace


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
        jnp.array([[0, 3, 0], [3, 0, 0]])
    )
    assert tgt[1].tolist() == [2, 1]
    assert tgt[0].tolist() == [0, 3]


def greedy_targets_np(
    gx: int, gy: int, area: np.ndarray, uav_cell: np.ndarray, pos: np.ndarray, present: np.ndarray, r_cov: float
) -> np.ndarray:
    """The greedy heuristic's targets as its docstring states them, one pick after the other (float32)."""
    f32 = np.float32
    col = np.stack(
        [
            np.clip(np.floor(pos[:, 0] / area[0] * f32(gx)), 0, gx - 1),
            np.clip(np.floor(pos[:, 1] / area[1] * f32(gy)), 0, gy - 1),
        ],
        -1,
    ).astype(np.int64)
    covered = np.zeros(len(pos), bool)
    assigned = np.zeros(len(uav_cell), bool)
    target = uav_cell[:, :2].copy()
    r2 = f32(r_cov) ** 2
    for _ in range(len(uav_cell)):
        counts = np.zeros((gx, gy), np.int64)
        np.add.at(counts, (col[:, 0], col[:, 1]), present & ~covered)
        if counts.max() == 0:
            break  # nothing left uncovered: the UAVs without a target keep their position
        g = int(np.argmax(counts.reshape(-1)))  # first maximum, row-major over (x, y)
        tgt = np.array([g // gy, g % gy])
        d2 = ((uav_cell[:, :2] - tgt) ** 2).sum(-1).astype(float)
        d2[assigned] = np.inf
        u = int(np.argmin(d2))  # nearest UAV without a target, lowest index on ties
        target[u], assigned[u] = tgt, True
        cx, cy = (f32(tgt[0]) + f32(0.5)) * (area[0] / f32(gx)), (f32(tgt[1]) + f32(0.5)) * (area[1] / f32(gy))
        covered |= (pos[:, 0] - cx) ** 2 + (pos[:, 1] - cy) ** 2 <= r2
    return target


@pytest.mark.parametrize("scenario,n,r_cov", [("grid10", 5, None), ("berlin", 10, None), ("berlin", 3, 420.0)])
def test_greedy_equals_a_numpy_reference_on_real_frames(scenario, n, r_cov):
    from jaxmec.traces import default_trace_path, load

    env = UAVMecEnv(EnvConfig(num_uavs=n), load(default_trace_path(scenario)))
    params = env.default_params() if r_cov is None else env.default_params(coverage_radius_m=r_cov)
    gx, gy = env.config.lattice_xy
    rng = np.random.default_rng(0)
    seeds = rng.integers(0, params.trace.positions.shape[0], 48)
    frames = rng.integers(0, params.trace.positions.shape[1], 48)
    cells = np.stack(
        [
            rng.integers(0, gx, (48, n)),
            rng.integers(0, gy, (48, n)),
            rng.integers(0, env.config.num_altitudes, (48, n)),
        ],
        -1,
    ).astype(np.int32)
    pos, present = params.trace.positions[seeds, frames], params.trace.present[seeds, frames]
    targets = jax.jit(jax.vmap(lambda c, p, m: policies.greedy_targets(env.config, c, p, m, params)))(
        jnp.asarray(cells), pos, present
    )
    area = np.asarray(params.trace.area, np.float32)
    for i in range(48):
        ref = greedy_targets_np(
            gx, gy, area, cells[i], np.asarray(pos[i]), np.asarray(present[i]), float(params.coverage_radius_m)
        )
        np.testing.assert_array_equal(np.asarray(targets[i]), ref, err_msg=f"{scenario} sample {i}")


# ------------------------------------------------------------------------ oracle
def test_oracle_equals_brute_force_n1(scene1, brute1):
    env, params = scene1
    cand, totals = brute1
    cells = jax.jit(lambda: oracle.oracle_cells(env.config, jax.random.PRNGKey(0), 0, 1, params))()
    assert np.array_equal(np.asarray(cells[0]), cand[int(np.argmax(totals))])


def test_oracle_n2_is_sequential_and_duplicates_are_inert(scene1, scene2, brute1):
    env1, p1 = scene1
    env2, p2 = scene2
    cand, totals1 = brute1
    # An exact duplicate UAV serves nobody (max-SNR ties go to the lowest index).
    dup = all_totals(env2, p2, np.stack([cand, cand], 1))
    np.testing.assert_allclose(dup, totals1, rtol=1e-6)
    first = cand[int(np.argmax(totals1))]
    pairs = np.stack([np.broadcast_to(first, cand.shape), cand], 1)
    second = cand[int(np.argmax(all_totals(env2, p2, pairs)))]
    cells = np.asarray(jax.jit(lambda: oracle.oracle_cells(env2.config, jax.random.PRNGKey(0), 0, 1, p2))())
    assert np.array_equal(cells, np.stack([first, second]))
    # Compared with every pair by brute force: close to the joint optimum, above BS only and any single UAV.
    all_pairs = np.array([[a, b] for a, b in itertools.product(cand, cand)])
    best_pair = all_totals(env2, p2, all_pairs).max()
    got = total_mos(env2, p2, cells)
    assert got >= 0.97 * best_pair and got >= totals1.max()
    bs_total = total_mos(env2, oracle.bs_only_params(p2), cells)
    assert bs_total < got and total_mos(env2, oracle.bs_only_params(p2), [[3, 3, 0], [2, 1, 0]]) == bs_total


def test_reference_rollouts_and_share_of_gain(scene2):
    env, params = scene2
    res = evaluate_policies(env, params, {"static": (policies.static_policy, [None, None])}, 3, 0)
    add_oracle_references(env, params, res, 3, 0, 2)
    assert set(res) == {"oracle", "lookahead", "bs_only", "static"}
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


def oracle_by_definition(cfg, params, seed, frame):
    """The oracle written from its definition: a whole slot simulated per candidate, the UAVs not yet placed
    put on the candidate."""
    from jaxmec.sim import physics

    cand = oracle.candidate_cells(cfg, params)
    n = cfg.num_uavs
    score = jax.jit(
        jax.vmap(
            lambda cc: physics.simulate_slot(cfg, jax.random.PRNGKey(0), cc, seed, frame, params).metrics["total_mos"]
        )
    )
    cells = np.zeros((n, 3), np.int32)
    for k in range(n):
        trial = np.repeat(cells[None], len(cand), 0)
        trial[:, k:] = np.asarray(cand)[:, None, :]
        cells[k] = np.asarray(cand)[int(np.argmax(np.asarray(score(jnp.asarray(trial)))))]
    return cells


@pytest.mark.parametrize(
    "scenario,kw",
    [
        ("grid10", {"num_uavs": 5}),
        ("berlin", {"num_uavs": 3}),
        ("grid10", {"num_uavs": 4, "activation": "shortage"}),
        ("berlin", {"num_uavs": 2, "bs_model": "paper"}),
    ],
)
def test_oracle_equals_its_definition_on_real_frames(scenario, kw):
    """The oracle's split form (every candidate's links once, each association ``O(M)``) places the UAVs where
    a whole-slot simulation per candidate places them (the lowest candidate index on ties)."""
    from jaxmec.traces import default_trace_path, load

    env = UAVMecEnv(EnvConfig(**kw), load(default_trace_path(scenario)))
    params = env.default_params()
    rng = np.random.default_rng(2)
    run = jax.jit(lambda s, f: oracle.oracle_cells(env.config, jax.random.PRNGKey(0), s, f, params))
    for i in range(3):
        seed = int(rng.integers(0, params.trace.positions.shape[0]))
        frame = int(rng.integers(0, params.trace.positions.shape[1]))
        np.testing.assert_array_equal(
            np.asarray(run(seed, frame)),
            oracle_by_definition(env.config, params, seed, frame),
            err_msg=f"{scenario} {kw} sample {i}",
        )


def lookahead_by_definition(env, params, cells, seed, frame, tie_target):
    """The lookahead planner written from its definition: a whole slot simulated per candidate move."""
    from jaxmec.sim import physics

    cfg = env.config
    deltas = np.asarray(lattice.action_deltas(cfg))
    legal = np.asarray(lattice.action_mask(cfg, jnp.asarray(cells)))
    top = np.asarray(lattice.lattice_max(cfg))
    score = jax.jit(
        lambda c: jax.vmap(
            lambda cc: physics.simulate_slot(cfg, jax.random.PRNGKey(0), cc, seed, frame, params).metrics["total_mos"]
        )(c)
    )
    chosen, actions = np.array(cells), []
    for k in range(cfg.num_uavs):
        cand = np.clip(cells[k][None] + deltas, 0, top)
        trial = np.repeat(chosen[None], len(deltas), 0)
        trial[:, k] = cand
        s = np.asarray(score(jnp.asarray(trial)))
        tied = legal[k] & (s == s[legal[k]].max())
        d2 = ((cand[:, :2] - tie_target[k][None]) ** 2).sum(-1)
        a = int(np.flatnonzero(tied & (d2 == d2[tied].min()))[0])
        chosen[k] = cand[a]
        actions.append(a)
    return np.array(actions)


@pytest.mark.parametrize("scenario,n", [("grid10", 5), ("berlin", 3)])
def test_lookahead_equals_its_definition_on_real_frames(scenario, n):
    """One coordinate-ascent pass on the slot's true total MOS: the incremental form (the other UAVs' links computed
    once) picks the moves a whole-slot simulation per candidate picks, stacked UAVs (exact SNR ties) included."""
    from jaxmec.traces import default_trace_path, load

    env = UAVMecEnv(EnvConfig(num_uavs=n), load(default_trace_path(scenario)))
    params = env.default_params()
    gx, gy = env.config.lattice_xy
    rng = np.random.default_rng(1)
    run = jax.jit(lambda c, s, f, t: oracle.lookahead_actions(env.config, jax.random.PRNGKey(0), c, s, f, params, t))
    for i in range(6):
        seed = int(rng.integers(0, params.trace.positions.shape[0]))
        frame = int(rng.integers(1, params.trace.positions.shape[1]))
        cells = np.stack(
            [rng.integers(0, gx, n), rng.integers(0, gy, n), rng.integers(0, env.config.num_altitudes, n)], -1
        ).astype(np.int32)
        if i % 2:
            cells[1:] = cells[0]  # stacked: every UAV but the first wins nothing where it stands
        tie_target = np.stack([rng.integers(0, gx, n), rng.integers(0, gy, n)], -1).astype(np.int32)
        got = np.asarray(run(jnp.asarray(cells), seed, frame, jnp.asarray(tie_target)))
        ref = lookahead_by_definition(env, params, cells, seed, frame, tie_target)
        np.testing.assert_array_equal(got, ref, err_msg=f"{scenario} sample {i}")


def test_lookahead_never_lowers_the_slot_and_beats_greedy(scene2):
    """Each UAV's step may stay, so the pass never lowers the slot's total MOS; played as a policy it is a
    privileged mover that lands between the greedy heuristic and the oracle (which ignores the movement limit)."""
    from jaxmec.sim import physics, rollout

    env, params = scene2
    obs, es = rollout.reset_batch(env, params, jax.random.PRNGKey(3), 16)
    act = jax.jit(jax.vmap(oracle.make_lookahead_policy(env.config), in_axes=(None, 0, 0, None, None)))(
        None, obs, es, params, jax.random.PRNGKey(0)
    )
    assert bool(jnp.all(jnp.take_along_axis(lattice.action_mask(env.config, es.uav_cell), act[..., None], -1)))
    frame = es.start_frame + 1
    total = jax.jit(
        jax.vmap(
            lambda c, s, f: physics.simulate_slot(env.config, jax.random.PRNGKey(0), c, s, f, params).metrics[
                "total_mos"
            ]
        )
    )
    moved = total(lattice.move(env.config, es.uav_cell, act), es.trace_seed, frame)
    stayed = total(es.uav_cell, es.trace_seed, frame)
    assert bool(jnp.all(moved >= stayed - 1e-4)) and bool(jnp.any(moved > stayed + 1e-3))
    res = evaluate_policies(env, params, {"greedy": (policies.make_greedy_policy(env.config), [None, None])}, 4, 0)
    add_oracle_references(env, params, res, 4, 0, 2)
    mean = {k: v["mean_mos"]["mean"] for k, v in res.items()}
    assert mean["greedy"] < mean["lookahead"] <= mean["oracle"] + 1e-4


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
    params = make_params(
        env.trace, num_altitudes=1, altitudes_m=(100.0,), bs_position_m=(10.0, 10.0), deployment_cells=cells
    )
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
    cfg = deployment.DeploymentConfig(num_envs=8, num_iterations=6, episode_slots=6, action_set="planar9", num_frames=3)
    qenv, _ = static_env(2, deployment="qlearning")
    filled, res = deployment.fill_deployment_cells(qenv, params, jax.random.PRNGKey(0), cfg)
    # The search starts from `margin` (the deployment being searched has no cells yet) ...
    margin = sim_deployment.margin_deployment(qenv.config, params)
    assert np.array_equal(np.asarray(res.initial_cells), np.asarray(margin))
    # ... and keeps the best configuration it saw: at least the start, recomputed independently here.
    totals = [all_totals(env, params, np.asarray(c)[None]) for c in (res.cells, res.initial_cells)]
    assert float(res.total_mos) == pytest.approx(float(totals[0][0]), rel=1e-5)  # static scene: all frames alike
    assert float(res.total_mos) >= float(res.initial_total_mos) - 1e-5
    _, st = jax.jit(qenv.reset)(jax.random.PRNGKey(3), filled)
    assert np.array_equal(np.asarray(st.uav_cell), np.asarray(res.cells))


def test_qlearning_deployment_through_the_cli(tmp_path):
    """`--set env.deployment=qlearning`: the searched cells are saved in config.json and used by eval/resume."""
    from jaxmec.commands import main
    from jaxmec.experiment.config import load_json

    out = tmp_path / "qdep"
    argv = [
        "train",
        "--algo",
        "qlearning",
        "--scenario",
        "synthetic",
        "--uavs",
        "2",
        "--envs",
        "4",
        "--seeds",
        "1",
        "--total-steps",
        "80",
        "--out",
        str(out),
        "--no-progress",
        "--set",
        "env.episode_slots=10",
        "--set",
        "env.deployment=qlearning",
        "--set",
        "baselines.deployment.num_iterations=2",
        "--set",
        "baselines.deployment.num_envs=4",
        "--set",
        "baselines.deployment.num_frames=2",
        "--set",
        "baselines.qlearning.epsilon=0.2",
        "--set",
        "updates_per_chunk=1",
        "--set",
        "checkpoint_every=1",
        "--stop-after-updates",
        "1",
    ]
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
    argv = [
        "train",
        "--algo",
        algo,
        "--scenario",
        "synthetic",
        "--uavs",
        "2",
        "--envs",
        "4",
        "--seeds",
        "2",
        "--total-steps",
        "80",
        "--out",
        str(out),
        "--no-progress",
        "--set",
        "env.episode_slots=10",
        "--set",
        "updates_per_chunk=1",
        "--set",
        "checkpoint_every=1",
    ]
    if algo == "ac":  # the CLI path of a PPO learner; imitation (its expert's compile) is tested in test_ppo.py
        argv += ["--set", "ppo.num_steps=5", "--set", "ppo.num_minibatches=2", "--set", "ppo.imitation_coef=0"]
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
    assert header[3 : 3 + len(TRAINING_METRICS)] == list(TRAINING_METRICS), algo
    assert spec.name == algo
    own = {"qlearning": "td_error", "om-qlearning": "model_entropy", "ac": "policy_loss"}
    if algo in own:
        assert own[algo] in header
    if algo == "greedy":
        assert "policy_loss" not in header
