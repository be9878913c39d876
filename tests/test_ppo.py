"""PPO pieces: GAE (with truncation bootstrapping) against NumPy, tracing, a tiny train."""

from __future__ import annotations

import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.agents.base import SEED_AXIS
from jaxmec.agents.ppo import METRIC_NAMES
from jaxmec.agents.ppo_loss import action_log_prob
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.errors import ConfigError
from jaxmec.gat import ActorCritic, NetworkConfig
from jaxmec.ppo import (
    PPOConfig,
    bootstrap_values,
    compute_gae,
    make_init,
    make_train,
    make_update_chunk,
)
from jaxmec.traces.synthetic import make_synthetic_trace


def numpy_gae(r, v, v_next, term, done, gamma, lam):
    t_len = len(r)
    adv = np.zeros(t_len)
    nxt = 0.0
    for t in reversed(range(t_len)):
        delta = r[t] + gamma * (1.0 - term[t]) * v_next[t] - v[t]
        nxt = delta + gamma * lam * (1.0 - done[t]) * nxt
        adv[t] = nxt
    return adv, adv + v


def test_gae_hand_computed_with_truncation() -> None:
    gamma, lam = 0.9, 0.8
    # 5 slots; the episode is truncated after slot 2 (auto-reset), obs_3 is a reset obs.
    r = np.array([1.0, 0.5, 2.0, -1.0, 0.25])
    v = np.array([3.0, 2.5, 2.0, 10.0, 9.0])  # V(obs_t); V(obs_3) = value of the reset obs
    v_last = 8.0  # V(obs_5)
    v_final = 4.0  # V(final_obs_2), the last obs of the finished episode
    trunc = np.array([False, False, True, False, False])
    # By hand: next values are [2.5, 2.0, v_final (not 10.0, not 0), 9.0, v_last].
    nv = np.asarray(
        bootstrap_values(
            jnp.asarray(v)[:, None],
            jnp.asarray([v_last]),
            jnp.full((5, 1), v_final),
            jnp.asarray(trunc)[:, None],
        )
    )[:, 0]
    np.testing.assert_allclose(nv, [2.5, 2.0, 4.0, 9.0, 8.0])
    adv, tgt = compute_gae(
        jnp.asarray(r),
        jnp.asarray(v),
        jnp.asarray(nv),
        jnp.zeros(5, bool),
        jnp.asarray(trunc),
        gamma,
        lam,
    )
    ref_adv, ref_tgt = numpy_gae(r, v, nv, np.zeros(5), trunc.astype(float), gamma, lam)
    np.testing.assert_allclose(np.asarray(adv), ref_adv, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(tgt), ref_tgt, rtol=1e-6)
    # Spot-check slot 2 by hand: delta = 2 + 0.9 * 4 - 2 = 3.6, and no carry across the reset.
    assert abs(float(adv[2]) - 3.6) < 1e-6
    # Terminated (not truncated) slots bootstrap with 0.
    adv_t, _ = compute_gae(
        jnp.asarray(r),
        jnp.asarray(v),
        jnp.asarray(nv),
        jnp.asarray(trunc),
        jnp.asarray(trunc),
        gamma,
        lam,
    )
    assert abs(float(adv_t[2]) - (2.0 - 2.0)) < 1e-6


def test_gae_broadcasts_over_agents() -> None:
    key = jax.random.PRNGKey(0)
    r = jax.random.normal(key, (6, 3))
    v = jax.random.normal(jax.random.PRNGKey(1), (6, 3, 4))
    nv = jax.random.normal(jax.random.PRNGKey(2), (6, 3, 4))
    done = jax.random.uniform(jax.random.PRNGKey(3), (6, 3)) < 0.3
    adv, _ = compute_gae(r[..., None], v, nv, jnp.zeros_like(done)[..., None], done[..., None], 0.9, 0.95)
    for b in range(3):
        for i in range(4):
            ref, _ = numpy_gae(
                np.asarray(r[:, b]),
                np.asarray(v[:, b, i]),
                np.asarray(nv[:, b, i]),
                np.zeros(6),
                np.asarray(done[:, b], float),
                0.9,
                0.95,
            )
            np.testing.assert_allclose(np.asarray(adv[:, b, i]), ref, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def tiny():
    trace = make_synthetic_trace(0, num_seeds=2, num_frames=40, num_slots=20)
    env = UAVMecEnv(EnvConfig(num_uavs=3, episode_slots=6), trace)
    cfg = PPOConfig(num_envs=4, num_steps=5, update_epochs=2, num_minibatches=2)
    net = ActorCritic(
        env.num_actions,
        NetworkConfig(embed_dim=8, local_features=8, global_features=4, gat_head_dim=4, head_hidden=(8,)),
    )
    return env, env.default_params(), cfg, net


def test_update_chunk_traces_once(tiny) -> None:
    env, params, cfg, net = tiny
    chunk = make_update_chunk(env, net, cfg, 10, 2, "seed")
    chunk = jax.jit(jax.vmap(chex.assert_max_traces(chunk, n=1), in_axes=(0, None), axis_name="seed"))
    init = jax.jit(jax.vmap(make_init(env, net, cfg, 10), in_axes=(0, None)))
    state = init(jax.random.split(jax.random.PRNGKey(0), 2), params)
    for _ in range(3):
        state, metrics = chunk(state, params)
    assert int(state.update[0]) == 6
    assert set(METRIC_NAMES) <= set(metrics)
    for name in ("mean_mos", "policy_loss", "value_loss", "entropy", "approx_kl"):
        assert np.all(np.isfinite(np.asarray(metrics[name]))), name
    # 5 slots per update, episodes of 6 slots: some updates finish episodes, some do not.
    fin = np.asarray(metrics["episodes_finished"])
    ret = np.asarray(metrics["episode_return"])
    assert np.all(np.isnan(ret[fin == 0])) and np.all(np.isfinite(ret[fin > 0]))
    assert fin.sum() > 0


def test_make_train_vmapped_over_seeds(tiny) -> None:
    env, params, cfg, net = tiny
    train = jax.jit(jax.vmap(make_train(env, net, cfg, 3), in_axes=(0, None)))
    state, metrics = train(jax.random.split(jax.random.PRNGKey(1), 2), params)
    assert metrics["mean_mos"].shape == (2, 3)
    assert np.all(np.asarray(state.update) == 3)
    # Different seeds give different parameters.
    leaf = jax.tree.leaves(state.params)[0]
    assert not np.allclose(np.asarray(leaf[0]), np.asarray(leaf[1]))


def test_action_log_prob_matches_take_along_axis() -> None:
    logits = jax.random.normal(jax.random.PRNGKey(0), (4, 3, 9)).at[..., 2].set(-1e9)
    logp = jax.nn.log_softmax(logits, -1)
    act = jax.random.randint(jax.random.PRNGKey(1), (4, 3), 0, 9)
    ref = jnp.take_along_axis(logp, act[..., None], axis=-1)[..., 0]
    np.testing.assert_allclose(np.asarray(action_log_prob(logp, act)), np.asarray(ref), rtol=1e-6)


def _gathered_sizes(hlo: str) -> set[int]:
    """Element counts of the results of gather ops (or fusions named after one) in compiled HLO text."""
    sizes = set()
    for m in re.finditer(r"%(\S*gather\S*) = \w+\[([\d,]*)\]", hlo):
        sizes.add(int(np.prod([int(d) for d in m.group(2).split(",") if d])))
    return sizes


def test_minibatches_are_slices_not_gathers(tiny) -> None:
    # The minibatch block order is shared across seeds, so under the seed vmap XLA turns the
    # minibatch selection into a dynamic slice; a per-seed order made it a gather that copied
    # every minibatch's local windows [seed, T, envs/minibatch, N, L, L, C].
    env, params, cfg, net = tiny
    init = jax.vmap(make_init(env, net, cfg, 4), in_axes=(0, None))
    run = make_update_chunk(env, net, cfg, 4, 1, seed_axis="seed")
    state = init(jax.random.split(jax.random.PRNGKey(0), 2), params)
    hlo = jax.jit(jax.vmap(run, in_axes=(0, None), axis_name="seed")).lower(state, params).compile().as_text()
    mb_local = 2 * cfg.num_steps * (cfg.num_envs // cfg.num_minibatches) * int(np.prod(state.obs.local.shape[2:]))
    assert mb_local not in _gathered_sizes(hlo)


def test_imitation_weight_schedule() -> None:
    from jaxmec.agents.imitation import imitation_weight_at

    cfg = PPOConfig(imitation_coef=2.0, imitation_share=0.25)
    w = [float(imitation_weight_at(cfg, jnp.asarray(u), 100)) for u in (0, 10, 25, 50)]
    assert w == pytest.approx([2.0, 1.2, 0.0, 0.0])
    assert float(imitation_weight_at(PPOConfig(imitation_coef=0.0), jnp.asarray(0), 100)) == 0.0


@pytest.mark.parametrize("expert,every", [("greedy", 1), ("lookahead", 1), ("greedy", 3)])
def test_imitation_pulls_the_policy_towards_the_expert(tiny, expert, every) -> None:
    """DAgger-style imitation: with a large weight the learner's argmax agrees more and more with the expert's
    action (the greedy heuristic or the lookahead planner, ``PPOConfig.expert``) on the states its own rollouts
    visit (measured on fresh states), also when it labels only every third env (``imitation_label_every``)."""
    import dataclasses

    from jaxmec.agents.imitation import make_expert
    from jaxmec.sim.rollout import reset_batch

    env, params, _, net = tiny
    cfg = PPOConfig(
        num_envs=8,
        num_steps=5,
        update_epochs=2,
        num_minibatches=2,
        imitation_coef=20.0,
        imitation_share=1.0,
        lr=1e-2,
        ent_coef=0.0,
        expert=expert,
        imitation_label_every=every,
    )
    chunk = jax.jit(make_update_chunk(env, net, cfg, 40, 20))
    state = jax.jit(make_init(env, net, cfg, 40))(jax.random.PRNGKey(0), params)
    expert_policy = jax.vmap(make_expert(env.config, expert), in_axes=(None, 0, 0, None, None))

    def agreement(p):
        obs, es = reset_batch(env, params, jax.random.PRNGKey(7), 64)
        mine = jnp.argmax(net.apply_obs(p, obs)[0], -1)
        return float(jnp.mean(mine == expert_policy(None, obs, es, params, jax.random.PRNGKey(0))))

    before = agreement(state.params)
    state, metrics = chunk(state, params)
    after = agreement(state.params)
    assert after > before + 0.2, (before, after)
    il = np.asarray(metrics["imitation_loss"])
    assert il[-1] < il[0]
    assert dataclasses.replace(cfg, imitation_coef=0.0).imitation_coef == 0.0


def test_trained_policy_is_deterministic(tiny) -> None:
    """The policy `jaxmec eval` reports as `trained` ignores its key: the same observation gives the same actions."""
    from jaxmec.ppo import make_policy
    from jaxmec.sim.rollout import reset_batch

    env, params, cfg, net = tiny
    state = jax.jit(make_init(env, net, cfg, 4))(jax.random.PRNGKey(0), params)
    obs, es = reset_batch(env, params, jax.random.PRNGKey(3), 16)
    pol = jax.jit(jax.vmap(make_policy(net, True), in_axes=(None, 0, 0, None, 0)))
    a = pol(state.params, obs, es, params, jax.random.split(jax.random.PRNGKey(1), 16))
    b = pol(state.params, obs, es, params, jax.random.split(jax.random.PRNGKey(2), 16))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    sampled = jax.jit(jax.vmap(make_policy(net, False), in_axes=(None, 0, 0, None, 0)))
    c = sampled(state.params, obs, es, params, jax.random.split(jax.random.PRNGKey(1), 16))
    d = sampled(state.params, obs, es, params, jax.random.split(jax.random.PRNGKey(2), 16))
    assert not np.array_equal(np.asarray(c), np.asarray(d))


@pytest.mark.parametrize("seed_vmap", [False, True])
def test_expert_runs_only_while_imitation_has_weight(tiny, seed_vmap) -> None:
    """The expert labels states only while the imitation loss has weight: afterwards it is skipped (behind a
    `lax.cond`, also under the seed vmap) and the imitation-loss metric is NaN."""
    env, params, _, net = tiny
    cfg = PPOConfig(
        num_envs=4, num_steps=5, update_epochs=1, num_minibatches=2, imitation_coef=1.0, imitation_share=0.5
    )
    update = make_update_chunk(env, net, cfg, 4, 4)
    state = jax.jit(make_init(env, net, cfg, 4))(jax.random.PRNGKey(0), params)
    if seed_vmap:
        states = jax.tree.map(lambda x: jnp.stack([x, x]), state)
        chunk = jax.jit(
            jax.vmap(
                make_update_chunk(env, net, cfg, 4, 4, seed_axis=SEED_AXIS), in_axes=(0, None), axis_name=SEED_AXIS
            )
        )
        _, m = chunk(states, params)
        il, w = np.asarray(m["imitation_loss"])[0], np.asarray(m["imitation_weight"])[0]
    else:
        _, m = jax.jit(update)(state, params)
        il, w = np.asarray(m["imitation_loss"]), np.asarray(m["imitation_weight"])
    assert (w[:2] > 0).all() and (w[2:] == 0).all(), w
    assert np.isfinite(il[:2]).all() and np.isnan(il[2:]).all(), il


def test_expert_labels_every_kth_env_and_the_loss_averages_over_them() -> None:
    """``imitation_label_every = k``: envs 0, k, 2k, ... get the expert's actions, the others -1, and the imitation
    loss is the mean of ``-log pi(a_expert)`` over the labelled states only."""
    from typing import NamedTuple

    from jaxmec.agents.imitation import imitation_loss, label_states

    class FakeState(NamedTuple):  # a pytree with the env state's `t [B]`
        t: jax.Array

    def expert(_, obs, es, params, key):  # env b's agents all get action b (its index, carried in obs)
        return jnp.full((3,), obs, jnp.int32)

    batch = 7
    es = FakeState(t=jnp.arange(batch))
    labels = np.asarray(jax.jit(lambda o, s: label_states(expert, o, s, None, None, 3, 3))(jnp.arange(batch), es))
    want = np.array([[b if b % 3 == 0 else -1] * 3 for b in range(batch)])
    np.testing.assert_array_equal(labels, want)
    np.testing.assert_array_equal(
        np.asarray(label_states(expert, jnp.arange(batch), es, None, None, 1, 3)),
        np.repeat(np.arange(batch)[:, None], 3, 1),
    )
    logp = jnp.where(jnp.asarray(labels) >= 0, -jnp.arange(1.0, 1.0 + 3 * batch).reshape(batch, 3), 0.0)
    lab = np.asarray(labels) >= 0
    assert float(imitation_loss(logp, jnp.asarray(labels), 3)) == pytest.approx(float(-np.asarray(logp)[lab].mean()))
    assert float(imitation_loss(logp, jnp.asarray(labels), 1)) == pytest.approx(float(-np.asarray(logp).mean()))


def test_auto_label_stride_grows_the_labelled_share_with_the_fleet() -> None:
    """``imitation_label_every = 0`` (the default) labels every 8th env up to 5 UAVs and a share ``N / 40`` beyond
    (every 4th env at N = 10); an explicit stride wins; bad values are specific ConfigErrors; the stride the
    update uses is the resolved one (an N = 10 rollout labels envs 0, 4, 8, ...)."""
    from jaxmec.agents.imitation import label_stride

    assert [label_stride(0, n) for n in range(1, 12)] == [8, 8, 8, 8, 8, 7, 6, 5, 4, 4, 4]
    assert label_stride(0, 26) == 2 and label_stride(0, 27) == 1 and label_stride(0, 500) == 1
    assert label_stride(3, 10) == 3 and label_stride(1, 1) == 1
    assert PPOConfig().imitation_label_every == 0
    with pytest.raises(ConfigError, match="imitation_label_every"):
        label_stride(-1, 5)
    with pytest.raises(ConfigError, match="num_uavs"):
        label_stride(0, 0)
    import jaxmec.agents.ppo as ppo_module

    trace = make_synthetic_trace(0, num_seeds=2, num_frames=40, num_slots=20)
    cfg = PPOConfig(num_envs=8, num_steps=2, update_epochs=1, num_minibatches=2)
    real, seen = ppo_module.label_states, {}

    def spy(expert, obs, es, env_params, key, every, num_agents):
        seen[num_agents] = every
        return real(expert, obs, es, env_params, key, every, num_agents)

    try:
        ppo_module.label_states = spy
        for n in (3, 10):
            env = UAVMecEnv(EnvConfig(num_uavs=n, episode_slots=6), trace)
            net = ActorCritic(
                env.num_actions,
                NetworkConfig(embed_dim=8, local_features=8, global_features=4, gat_head_dim=4, head_hidden=(8,)),
            )
            update = ppo_module.make_update_step(env, net, cfg, 4)
            state = make_init(env, net, cfg, 4)(jax.random.PRNGKey(0), env.default_params())
            jax.eval_shape(update, state, env.default_params())
    finally:
        ppo_module.label_states = real
    assert seen == {3: 8, 10: 4}
    algo = ppo_module.build(
        env,
        env.default_params(),
        1000,
        cfg,
        NetworkConfig(embed_dim=8, local_features=8, global_features=4, gat_head_dim=4, head_hidden=(8,)),
        True,
        "magcdrl",
    )
    assert algo.describe["imitation_label_stride"] == 4  # what run.json records for an N = 10 run
