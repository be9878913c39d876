"""Sequential (autoregressive) decoding: agent i reads the moves of agents j < i through the IntentionLayer."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fake_obs import A, fake_obs

from jaxmec.agents import ppo
from jaxmec.agents.base import MASK_LOGIT
from jaxmec.errors import ConfigError
from jaxmec.gat import ActorCritic, NetworkConfig, forward_flops_per_agent, init_params
from jaxmec.ppo import make_policy

SEQ = NetworkConfig(decoding="sequential")


@pytest.fixture(scope="module")
def net_params():
    net = ActorCritic(A, SEQ)
    obs = fake_obs(jax.random.PRNGKey(1), (6,), 5, mask_p=0.3)
    params = init_params(net, jax.random.PRNGKey(0), obs)
    # The one-hot move embedding starts small; scale it so the moves visibly move the logits.
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x * 50.0 if "['intent']['U']" in jax.tree_util.keystr(path) else x, params
    )
    return net, params, obs


def test_agent_i_reads_the_moves_of_earlier_agents_only(net_params) -> None:
    net, params, obs = net_params
    apply = jax.jit(net.apply_obs)
    acts = jnp.zeros((6, 5), jnp.int32)
    base, v0 = apply(params, obs, acts)
    for j in range(5):
        changed, v1 = apply(params, obs, acts.at[:, j].set(3))
        d = np.abs(np.asarray(changed) - np.asarray(base)).max(axis=(0, 2))  # per agent
        np.testing.assert_array_equal(d[: j + 1], 0.0)  # agents 0..j do not see a_j
        if j < 4:
            assert (d[j + 1 :] > 1e-4).all()  # every later agent does
        np.testing.assert_array_equal(np.asarray(v1), np.asarray(v0))  # the critic is V(s): no moves


@pytest.mark.parametrize("deterministic", [True, False])
def test_decoded_logits_equal_teacher_forcing_with_the_decoded_moves(net_params, deterministic) -> None:
    """What the rollout stores (the logits each move was picked from) is what the PPO loss recomputes."""
    net, params, obs = net_params
    logits, value, acts = jax.jit(lambda p, o, k: net.decode_obs(p, o, k, deterministic))(
        params, obs, jax.random.PRNGKey(7)
    )
    again, value2 = jax.jit(net.apply_obs)(params, obs, acts)
    np.testing.assert_allclose(np.asarray(again), np.asarray(logits), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(value2), np.asarray(value), rtol=1e-6, atol=1e-6)
    mask = np.asarray(obs.action_mask)
    assert np.all(np.take_along_axis(mask, np.asarray(acts)[..., None], -1))  # only legal moves
    assert np.all(np.asarray(logits)[~mask] == MASK_LOGIT)
    if deterministic:
        np.testing.assert_array_equal(np.asarray(acts), np.asarray(jnp.argmax(logits, -1)))


def test_sampled_moves_follow_the_conditional_distributions(net_params) -> None:
    """Agent 0's sampled moves have the frequencies of its softmax; the deterministic policy ignores its key."""
    net, params, obs = net_params
    one = jax.tree.map(lambda x: x[:1], obs)
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    logits, _, acts = jax.jit(jax.vmap(lambda k: net.decode_obs(params, one, k, False)))(keys)
    freq = np.bincount(np.asarray(acts[:, 0, 0]), minlength=A) / len(keys)
    p = np.asarray(jax.nn.softmax(logits[0, 0, 0]))
    np.testing.assert_allclose(freq, p, atol=0.03)
    deterministic = jax.jit(make_policy(net, True))
    np.testing.assert_array_equal(
        np.asarray(deterministic(params, obs, None, None, jax.random.PRNGKey(0))),
        np.asarray(deterministic(params, obs, None, None, jax.random.PRNGKey(1))),
    )


def test_parallel_decoding_picks_from_the_logits_at_once() -> None:
    net = ActorCritic(A, NetworkConfig())
    obs = fake_obs(jax.random.PRNGKey(2), (4,), 3)
    params = init_params(net, jax.random.PRNGKey(0), obs)
    logits, _ = net.apply_obs(params, obs)
    key = jax.random.PRNGKey(5)
    _, _, sampled = net.decode_obs(params, obs, key, False)
    np.testing.assert_array_equal(np.asarray(sampled), np.asarray(jax.random.categorical(key, logits)))
    _, _, deterministic = net.decode_obs(params, obs, key, True)
    np.testing.assert_array_equal(np.asarray(deterministic), np.asarray(jnp.argmax(logits, -1)))


def test_sequential_decoding_needs_the_gat_and_counts_its_flops() -> None:
    with pytest.raises(ConfigError, match="network.decoding"):
        ppo.build_network(A, SEQ, use_gat=False)
    assert forward_flops_per_agent(SEQ, A, 5, (11, 11, 4), (5, 5, 4), 6) > forward_flops_per_agent(
        NetworkConfig(), A, 5, (11, 11, 4), (5, 5, 4), 6
    )


def test_ppo_trains_a_sequential_decoder_and_the_first_ratio_is_one() -> None:
    """A PPO update with sequential decoding: finite losses, and at the first minibatch of the first epoch
    (parameters not yet moved) the recomputed log-probs equal the rollout's (approx. KL 0)."""
    from jaxmec.env import EnvConfig, UAVMecEnv
    from jaxmec.traces.synthetic import make_synthetic_trace

    trace = make_synthetic_trace(0, num_seeds=2, num_frames=40, num_slots=20)
    env = UAVMecEnv(EnvConfig(num_uavs=3, episode_slots=6, credit="difference"), trace)
    net = ActorCritic(
        env.num_actions,
        NetworkConfig(
            embed_dim=8, local_features=8, global_features=4, gat_head_dim=4, head_hidden=(8,), decoding="sequential"
        ),
    )
    cfg = ppo.PPOConfig(num_envs=4, num_steps=5, update_epochs=1, num_minibatches=1, imitation_coef=0.5)
    params = env.default_params()
    state = jax.jit(ppo.make_init(env, net, cfg, 4))(jax.random.PRNGKey(0), params)
    step = jax.jit(ppo.make_update_step(env, net, cfg, 4))
    state, m = step(state, params)  # one epoch of one minibatch: the loss is taken at the rollout's parameters
    assert abs(float(m["approx_kl"])) < 1e-6
    assert np.isfinite(float(m["imitation_loss"]))  # the expert labels during the imitation share
    for _ in range(2):
        state, m = step(state, params)
    for name in ("policy_loss", "value_loss", "entropy"):
        assert np.isfinite(float(m[name])), name
