"""Training across maps (``--scenario a,b``): combining banks, the map view, the map draw, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.agents import oracle
from jaxmec.agents.qlearning import policy_area
from jaxmec.agents.reference import make_greedy_policy
from jaxmec.errors import ConfigError, TraceError
from jaxmec.experiment.config import train_config
from jaxmec.experiment.experiment import Experiment, make_env
from jaxmec.experiment.memory import estimate_memory
from jaxmec.experiment.render import rollout_episode
from jaxmec.sim import deployment, lattice
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import map_view
from jaxmec.sim.rollout import batch_policy, episode_rollout
from jaxmec.traces.io import save
from jaxmec.traces.multimap import MapSet, combine_banks, held_out_map_seeds, load_maps, split_maps
from jaxmec.traces.scenarios import load_scenario, scenario_names
from jaxmec.traces.synthetic import make_synthetic_trace

# Two maps of different seeds, frames, vehicle slots, blocks and areas (the BS sits off-centre in b).
BANK_A = dict(seed=1, num_seeds=3, num_frames=40, num_slots=60, area_m=(600.0, 800.0))
BANK_B = dict(seed=2, num_seeds=2, num_frames=50, num_slots=90, area_m=(1000.0, 900.0), block_m=200.0)
CELLS = np.array([[1, 2, 1], [3, 3, 1], [5, 0, 2], [9, 9, 1], [0, 0, 1]], np.int32)


@pytest.fixture(scope="module")
def banks():
    a = make_synthetic_trace(**BANK_A)
    b = make_synthetic_trace(**BANK_B)
    b = b.replace(bs_position=np.array([300.0, 650.0], np.float32))
    return a, b


@pytest.fixture(scope="module")
def maps(banks) -> MapSet:
    return combine_banks(banks, ["a", "b"])


def test_combining_pads_masks_and_indexes_the_seeds(banks, maps):
    a, b = banks
    bank = maps.bank
    assert bank.positions.shape == (5, 40, 90, 2) and bank.block_density.shape == (5, 40, a.num_blocks)
    assert b.num_blocks < a.num_blocks and bank.num_blocks == a.num_blocks
    assert maps.seed_map.tolist() == [0, 0, 0, 1, 1]
    assert maps.seed_start.tolist() == [0, 3] and maps.seed_count.tolist() == [3, 2]
    assert maps.num_slots.tolist() == [60, 90] and maps.map_of_seed(4) == 1
    # Map a's seeds: its own data in the first 60 slots, padding beyond.
    np.testing.assert_array_equal(bank.positions[:3, :, :60], a.positions)
    np.testing.assert_array_equal(bank.present[:3, :, :60], a.present)
    assert not bank.present[:3, :, 60:].any() and (bank.positions[:3, :, 60:] == 0).all()
    assert (bank.speeds[:3, :, 60:] == 0).all() and (bank.vehicle_ids[:3, :, 60:] == -1).all()
    # Map b's seeds: frames truncated to a's 40, its blocks then zero density.
    np.testing.assert_array_equal(bank.positions[3:], b.positions[:, :40])
    np.testing.assert_array_equal(bank.vehicle_ids[3:], b.vehicle_ids[:, :40])
    np.testing.assert_array_equal(bank.block_density[3:, :, : b.num_blocks], b.block_density[:, :40])
    assert (bank.block_density[3:, :, b.num_blocks :] == 0).all()
    np.testing.assert_array_equal(bank.overflow, np.concatenate([a.overflow, b.overflow]))
    # Per-map geometry with a leading map axis.
    np.testing.assert_array_equal(maps.area, np.stack([a.area, b.area]))
    np.testing.assert_array_equal(maps.bs_position, np.stack([a.bs_position, b.bs_position]))
    assert maps.block_mask.sum(1).tolist() == [a.num_blocks, b.num_blocks]
    np.testing.assert_array_equal(maps.block_centres[1, : b.num_blocks], b.block_centres)
    assert (maps.block_lane_length[1, b.num_blocks :] == 0).all()
    assert bank.meta["frames_per_map"] == [40, 50] and bank.meta["maps"] == ["a", "b"]


def test_held_out_split_is_per_map(banks, maps):
    a, b = banks
    train, ev = split_maps(maps, 1)
    assert train.seed_count.tolist() == [2, 1] and ev.seed_count.tolist() == [1, 1]
    assert train.bank.positions.shape[1:] == maps.bank.positions.shape[1:]  # same padded shapes
    np.testing.assert_array_equal(ev.bank.positions[0, :, :60], a.positions[2])  # each map's last seed
    np.testing.assert_array_equal(ev.bank.positions[1], b.positions[1, :40])
    np.testing.assert_array_equal(train.bank.positions[2], b.positions[0, :40])
    assert held_out_map_seeds(maps, 1) == 2
    # Map b has only 2 seeds: holding out 2 keeps it whole on both sides (split_trace's rule), a holds out 2.
    train2, ev2 = split_maps(maps, 2)
    assert train2.seed_count.tolist() == [1, 2] and ev2.seed_count.tolist() == [2, 2]
    assert held_out_map_seeds(maps, 2) == 2


def _native(banks, p: int, cfg: EnvConfig, **over):
    env = UAVMecEnv(cfg, banks[p])
    return env, env.default_params(**over)


def _assert_close(x, y, what: str) -> None:
    for path, u, v in zip(jax.tree_util.tree_leaves_with_path(x), jax.tree.leaves(x), jax.tree.leaves(y), strict=True):
        u, v = np.asarray(u), np.asarray(v)
        if u.dtype.kind in "biu":
            np.testing.assert_array_equal(u, v, err_msg=f"{what} {path[0]}")
        else:
            np.testing.assert_allclose(u, v, rtol=2e-5, atol=2e-6, err_msg=f"{what} {path[0]}")


@pytest.mark.parametrize(
    "kw",
    [
        dict(reward="mos", credit="difference"),
        dict(reward="monitoring", observe_others=False, activation="shortage", action_set="cube9"),
    ],
)
def test_combined_env_plays_each_map_like_its_own_env(banks, maps, kw):
    """reset_to / step on the 2-map env at a seed of each map equal the map's own env at the same seed."""
    cfg = EnvConfig(num_uavs=3, episode_slots=6, **kw)
    env = UAVMecEnv(cfg, maps)
    params = env.default_params(shortage_density=0.005)
    reset_to, step = jax.jit(env.reset_to), jax.jit(env.step_env)
    for p, (global_seed, local_seed) in enumerate([(1, 1), (4, 1)]):
        nenv, nparams = _native(banks, p, cfg, shortage_density=0.005)
        key = jax.random.PRNGKey(10 + p)
        o1, s1 = reset_to(key, jnp.asarray(CELLS[:3]), global_seed, 7, params)
        o2, s2 = jax.jit(nenv.reset_to)(key, jnp.asarray(CELLS[:3]), local_seed, 7, nparams)
        _assert_close(o1, o2, f"map {p} reset obs")
        assert float(s1.prev_total_mos) == pytest.approx(float(s2.prev_total_mos), rel=1e-5)
        nstep = jax.jit(nenv.step_env)
        for t in range(4):
            acts = jnp.asarray((np.arange(3) * 3 + t) % env.num_actions, jnp.int32)
            k = jax.random.PRNGKey(100 * p + t)
            o1, s1, r1, _, tr1, i1 = step(k, s1, acts, params)
            o2, s2, r2, _, tr2, i2 = nstep(k, s2, acts, nparams)
            _assert_close(
                (o1, s1.uav_cell, s1.penalty, r1, i1), (o2, s2.uav_cell, s2.penalty, r2, i2), f"map {p} slot {t}"
            )
        # The margin deployment is the map's own (its area and BS).
        dep = deployment.initial_cells(cfg, key, global_seed, 7, map_view(params, global_seed))
        np.testing.assert_array_equal(dep, deployment.initial_cells(cfg, key, local_seed, 7, nparams))


def test_padded_blocks_are_never_short(banks, maps):
    """With a negative lambda every real block is short; the padded ones of map b still are not."""
    cfg = EnvConfig(episode_slots=4)
    env = UAVMecEnv(cfg, maps)
    params = env.default_params(shortage_density=-1.0)
    _, _, _, _, _, info = jax.jit(env.step_env)(
        jax.random.PRNGKey(0),
        jax.jit(env.reset_to)(jax.random.PRNGKey(0), jnp.asarray(CELLS), 3, 0, params)[1],
        jnp.zeros(5, jnp.int32),
        params,
    )
    assert float(info["short_blocks"]) == banks[1].num_blocks < maps.bank.num_blocks


def test_map_draw_is_uniform_over_maps_then_seeds():
    """3 maps of 3, 1 and 2 seeds: 4096 resets give each map ~1/3 (not 3/6, 1/6, 2/6), each seed ~1/(3 n_p)."""
    tr = [make_synthetic_trace(s, num_seeds=n, num_frames=12, num_slots=8) for s, n in ((1, 3), (2, 1), (3, 2))]
    ms = combine_banks(tr, ["x", "y", "z"])
    env = UAVMecEnv(EnvConfig(num_uavs=2, episode_slots=4, lattice_xy=(3, 3), deployment="random"), ms)
    params = env.default_params()
    n = 4096
    _, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(5), n), params)
    seeds = np.asarray(st.trace_seed)
    share = np.bincount(ms.seed_map[seeds], minlength=3) / n
    se = np.sqrt((1 / 3) * (2 / 3) / n)
    assert np.all(np.abs(share - 1 / 3) < 4 * se), share
    per_seed = np.bincount(seeds, minlength=6) / n
    expect = np.repeat(1 / 3 / ms.seed_count, ms.seed_count)
    assert np.all(np.abs(per_seed - expect) < 4 * np.sqrt(expect * (1 - expect) / n)), per_seed
    # One map: the same draw as before multi-map support, bit for bit.
    single = UAVMecEnv(env.config, tr[0])
    _, st1 = jax.jit(jax.vmap(single.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.PRNGKey(5), 64), single.default_params()
    )
    expect1 = jax.vmap(lambda k: jax.random.randint(jax.random.split(k, 4)[0], (), 0, 3))(
        jax.random.split(jax.random.PRNGKey(5), 64)
    )
    np.testing.assert_array_equal(st1.trace_seed, expect1)


def test_step_compiles_once_across_maps(maps):
    env = UAVMecEnv(EnvConfig(episode_slots=4), maps)
    params = env.default_params()
    calls = {"n": 0}

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(key, state, actions, params):
        calls["n"] += 1
        return env.step(key, state, actions, params)

    chex.clear_trace_counter()
    reset_to = jax.jit(env.reset_to)
    for seed in (0, 4, 2, 3):
        _, st = reset_to(jax.random.PRNGKey(seed), jnp.asarray(CELLS), seed, 0, params)
        step(jax.random.PRNGKey(seed), st, jnp.zeros(5, jnp.int32), params)
    assert calls["n"] == 1


def test_greedy_oracle_and_qlearning_decoding_use_each_map(banks, maps):
    cfg = EnvConfig(num_uavs=3, episode_slots=4, lattice_xy=(5, 4))
    env = UAVMecEnv(cfg, maps)
    params = env.default_params()
    greedy = make_greedy_policy(cfg)
    play_greedy = jax.jit(lambda o, s, p, k: greedy(None, o, s, p, k))
    place = jax.jit(lambda k, s, p: oracle.oracle_cells(cfg, k, s, 6, p))
    cells = jnp.asarray(CELLS[:3] % np.array([5, 4, 4]))
    for p, (gs, ls) in enumerate([(2, 2), (3, 0)]):
        nenv, nparams = _native(banks, p, cfg)
        k = jax.random.PRNGKey(p)
        o1, s1 = jax.jit(env.reset_to)(k, cells, gs, 5, params)
        o2, s2 = jax.jit(nenv.reset_to)(k, cells, ls, 5, nparams)
        np.testing.assert_array_equal(play_greedy(o1, s1, params, k), play_greedy(o2, s2, nparams, k))
        np.testing.assert_array_equal(place(k, gs, params), place(k, ls, nparams))
        # Q-learning decodes the cells from positions with the map's own area (map 0's would be wrong for b).
        area = policy_area(jnp.asarray(maps.area[0]), s1, params)
        np.testing.assert_array_equal(
            lattice.cells_from_positions(o1.uav_positions_m, area, params.altitudes_m, cfg.lattice), cells
        )
    # The greedy heuristic and the oracle run through the one rollout on the combined env.
    _, m = jax.jit(lambda k: episode_rollout(env, params, k, 4, batch_policy(greedy, None, params)))(
        jax.random.PRNGKey(1)
    )
    _, mo = jax.jit(lambda k: episode_rollout(env, params, k, 4, oracle.oracle_placement(cfg, params), place=True))(
        jax.random.PRNGKey(1)
    )
    assert np.isfinite(m["mean_mos"]).all() and float(mo["mean_mos"].mean()) >= float(m["mean_mos"].mean()) - 1e-6


def test_scenario_errors_are_clear(tmp_path, banks):
    assert scenario_names(" grid10 , berlin ") == ["grid10", "berlin"]
    with pytest.raises(ConfigError, match="named twice"):
        scenario_names("grid10,berlin,grid10")
    with pytest.raises(ConfigError, match="empty map name"):
        scenario_names("grid10,")
    with pytest.raises(ConfigError, match="^scenario: .*named twice"):
        train_config({"scenario": "synthetic,synthetic"})
    with pytest.raises(TraceError, match="same map"):
        load_maps("synthetic,synthetic:0")
    with pytest.raises(TraceError, match="several maps"):
        load_scenario("grid10,berlin")
    missing = tmp_path / "nope.npz"
    with pytest.raises(TraceError, match=str(missing)):
        load_maps(f"synthetic,{missing}")
    fast = tmp_path / "fast.npz"
    save(make_synthetic_trace(4, num_seeds=2, num_frames=20, dt_s=5.0), fast)
    with pytest.raises(TraceError, match=r"'synthetic' \(dt_s = 10.0 s\) and .*fast.npz' \(dt_s = 5.0 s\)"):
        load_maps(f"synthetic,{fast}")
    maps = combine_banks(banks, ["a", "b"])
    with pytest.raises(ConfigError, match="bs_position_m"):
        make_env(train_config({"env": {"episode_slots": 6}, "env_params": {"bs_position_m": [1.0, 1.0]}}), maps)
    with pytest.raises(ConfigError, match="^env.deployment: 'fixed'"):
        make_env(train_config({"env": {"episode_slots": 6, "deployment": "fixed"}}), maps)


def _save_banks(tmp_path: Path) -> str:
    a = tmp_path / "map_a.npz"
    b = tmp_path / "map_b.npz"
    save(make_synthetic_trace(**{**BANK_A, "num_frames": 30}), a)
    save(make_synthetic_trace(**{**BANK_B, "num_frames": 30}), b)
    return f"{a},{b}"


def test_experiment_builds_every_maps_split_and_counts_the_combined_bank(tmp_path):
    scenario = _save_banks(tmp_path)
    cfg = train_config(
        {
            "scenario": scenario,
            "num_seeds": 1,
            "env": {"episode_slots": 6, "num_uavs": 2},
            "ppo": {"num_envs": 4, "num_steps": 3, "num_minibatches": 2},
        }
    )
    exp = Experiment.build(cfg)
    assert exp.maps is not None and exp.env.maps.seed_count.tolist() == [2, 1]
    ev_env, ev_params = exp.eval_env
    assert ev_env.maps.seed_count.tolist() == [1, 1] and exp.held_out_trace_seeds == 2
    np.testing.assert_array_equal(np.asarray(ev_params.trace.positions[1]), exp.maps.banks[1].positions[1])
    est = estimate_memory(exp.cfg, exp.env, exp.env_params, exp.algo, exp.abstract_state)
    bank_bytes = sum(np.asarray(v).nbytes for v in exp.env.trace.arrays().values())
    assert est["env_params"] >= bank_bytes


def test_train_and_eval_cli_across_two_maps(tmp_path):
    from jaxmec.commands import main

    scenario = _save_banks(tmp_path)
    out = tmp_path / "mix"
    argv = [
        "train",
        "--scenario",
        scenario,
        "--uavs",
        "2",
        "--envs",
        "4",
        "--seeds",
        "1",
        "--total-steps",
        "24",
        "--out",
        str(out),
        "--no-progress",
        "--set",
        "env.episode_slots=6",
        "--set",
        "ppo.num_steps=3",
        "--set",
        "ppo.num_minibatches=2",
        "--set",
        "ppo.update_epochs=1",
        "--set",
        "env.credit=team",
        "--set",
        "updates_per_chunk=2",
        "--set",
        "checkpoint_every=0",
        "--set",
        "network.embed_dim=8",
        "--set",
        "network.local_features=8",
        "--set",
        "network.gat_head_dim=4",
        "--set",
        "network.head_hidden=[8]",
    ]
    assert main(argv) == 0
    assert json.loads((out / "config.json").read_text())["scenario"] == scenario
    assert (
        main(["eval", "--run", str(out), "--episodes", "4", "--replicates", "1", "--no-references", "--no-oracle"]) == 0
    )
    res = json.loads((out / "eval.json").read_text())
    assert res["held_out_trace_seeds"] == 2 and res["scenario"] == scenario
    for row in ("trained", "trained_sampled"):
        assert np.isfinite(res["policies"][row]["mean_mos"]["mean"]), row
    # jaxmec render draws an episode on its own map (area, roads, name): episodes until both maps were drawn.
    seen = set()
    for episode_seed in range(8):
        ep = rollout_episode(out, episode_seed=episode_seed, policy="static")
        p = 0 if tuple(ep["area"]) == BANK_A["area_m"] else 1
        assert tuple(ep["area"]) == (BANK_A, BANK_B)[p]["area_m"] and f"map_{'ab'[p]}.npz" in ep["title"]
        assert ep["roads"].shape == make_synthetic_trace(**(BANK_A, BANK_B)[p]).road_segments.shape
        seen.add(p)
        if len(seen) == 2:
            break
    assert seen == {0, 1}
