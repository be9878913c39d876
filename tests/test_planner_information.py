"""What the lookahead planner knows: the current-frame planner (``reads_next_frame=False``, the ``lookahead_current``
expert), and benchmarks/planner_information.py's constant-velocity prediction, whose frame ``f`` holds what is known at
frame ``f - 1`` moved one slot ahead, per vehicle id, and nothing of frame ``f`` itself."""

from __future__ import annotations

from types import ModuleType

import jax
import numpy as np
import pytest
from bench_scripts import load_script

from jaxmec.agents import oracle
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.traces import default_trace_path, load


@pytest.fixture(scope="module")
def script() -> ModuleType:
    """benchmarks/planner_information.py as a module."""
    return load_script("planner_information")


def test_prediction_is_the_last_displacement_per_vehicle(script: ModuleType) -> None:
    env = UAVMecEnv(EnvConfig(num_uavs=2), load(default_trace_path("berlin")))
    params = env.default_params()
    tr = params.trace
    p, pr, vid = (np.asarray(tr.positions), np.asarray(tr.present), np.asarray(tr.vehicle_ids))
    pred = script.extrapolated_trace_params(params).trace
    q, qpr = np.asarray(pred.positions), np.asarray(pred.present)
    area = np.asarray(tr.area)
    np.testing.assert_array_equal(q[:, 0], p[:, 0])
    np.testing.assert_array_equal(qpr[:, 1:], pr[:, :-1])  # who is known: the vehicles of the frame before
    rng = np.random.default_rng(0)
    moving = stayed = 0
    for _ in range(400):
        s, f, m = int(rng.integers(p.shape[0])), int(rng.integers(2, p.shape[1])), int(rng.integers(p.shape[2]))
        if not pr[s, f - 1, m]:
            continue
        if pr[s, f - 2, m] and vid[s, f - 2, m] == vid[s, f - 1, m]:
            want = np.clip(2 * p[s, f - 1, m] - p[s, f - 2, m], 0, area)
            moving += 1
        else:  # a vehicle seen once (or a slot taken over by another vehicle) stays where it was seen
            want = p[s, f - 1, m]
            stayed += 1
        np.testing.assert_allclose(q[s, f, m], want, rtol=0, atol=1e-4)
    assert moving > 50
    # the prediction is not the frame it predicts (vehicles turn and change speed)
    both = pr[:, 2:] & qpr[:, 2:]
    assert np.abs(q[:, 2:] - p[:, 2:])[both].max() > 1.0
    assert jax.tree.structure(pred) == jax.tree.structure(tr)


def test_lookahead_current_frame_plans_on_the_frame_the_observation_shows():
    """``reads_next_frame=False`` (the ``lookahead_current`` expert) is the same planner on frame
    ``start_frame + t``: its moves are ``lookahead_actions`` into that frame, and on grid10, where vehicles move
    between frames, some differ from the next-frame planner's."""
    from jaxmec.agents.imitation import make_expert
    from jaxmec.agents.reference import greedy_targets
    from jaxmec.sim import rollout
    from jaxmec.sim.params import map_view
    from jaxmec.traces import default_trace_path, load

    env = UAVMecEnv(EnvConfig(num_uavs=3), load(default_trace_path("grid10")))
    params = env.default_params()
    cfg = env.config
    obs, es = rollout.reset_batch(env, params, jax.random.PRNGKey(5), 16)
    batched = jax.vmap(make_expert(cfg, "lookahead_current"), in_axes=(None, 0, 0, None, None))
    cur = np.asarray(jax.jit(batched)(None, obs, es, params, jax.random.PRNGKey(0)))

    def by_hand(cell, seed, frame):
        view = map_view(params, seed)
        tie = greedy_targets(cfg, cell, view.trace.positions[seed, frame], view.trace.present[seed, frame], view)
        return oracle.lookahead_actions(cfg, jax.random.PRNGKey(0), cell, seed, frame, params, tie)

    frame = es.start_frame + es.t
    ref = np.asarray(jax.jit(jax.vmap(by_hand))(es.uav_cell, es.trace_seed, frame))
    np.testing.assert_array_equal(cur, ref)
    nxt = np.asarray(
        jax.jit(jax.vmap(oracle.make_lookahead_policy(cfg), in_axes=(None, 0, 0, None, None)))(
            None, obs, es, params, jax.random.PRNGKey(0)
        )
    )
    assert (cur != nxt).any()


def test_an_unknown_expert_is_refused_by_name() -> None:
    from jaxmec.agents.imitation import make_expert
    from jaxmec.errors import ConfigError

    with pytest.raises(ConfigError, match="ppo.expert: expected one of greedy, lookahead, lookahead_current"):
        make_expert(EnvConfig(num_uavs=2), "lookahed")
