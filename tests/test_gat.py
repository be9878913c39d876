"""The M-AGCDRL actor-critic: shapes, any-N, permutation equivariance, masking."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fake_obs import A, fake_obs

from jaxmec.agents.base import MASK_LOGIT
from jaxmec.gat import (
    ActorCritic,
    GATLayer,
    NetworkConfig,
    adjacency_matrix,
    forward_flops_per_agent,
    init_params,
    param_count,
)
from jaxmec.ppo import make_policy

CONFIGS = {
    "default": NetworkConfig(),
    "ac": NetworkConfig(use_gat=False),
    "v2-range-central": NetworkConfig(gat_version="v2", adjacency="range", comm_range_m=900.0, critic="central"),
    "conv": NetworkConfig(encoder="conv", local_channels=(4, 4), global_channels=(4,)),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_shapes_and_any_n(name: str) -> None:
    net = ActorCritic(A, CONFIGS[name])
    params = jax.jit(lambda k, o: init_params(net, k, o))(
        jax.random.PRNGKey(0), fake_obs(jax.random.PRNGKey(1), (2,), 5)
    )
    apply = jax.jit(net.apply_obs)
    for n in (1, 3, 7):
        obs = fake_obs(jax.random.PRNGKey(n), (4,), n)
        logits, value = apply(params, obs)
        assert logits.shape == (4, n, A) and value.shape == (4, n)
        assert np.all(np.isfinite(np.asarray(value)))
        assert np.all(np.isfinite(np.asarray(logits)))
    # Extra leading axes work too.
    logits, value = apply(params, fake_obs(jax.random.PRNGKey(9), (2, 3), 4))
    assert logits.shape == (2, 3, 4, A) and value.shape == (2, 3, 4)


@pytest.mark.parametrize("name", ["default", "v2-range-central"])
def test_permutation_equivariance(name: str) -> None:
    # Without agent-ID features the network is permutation-equivariant over agents.
    net = ActorCritic(A, dataclasses.replace(CONFIGS[name], agent_id_bits=0))
    obs = fake_obs(jax.random.PRNGKey(3), (3,), 6, mask_p=0.3)
    params = init_params(net, jax.random.PRNGKey(0), obs)
    perm = np.array([3, 0, 5, 1, 4, 2])
    obs_p = jax.tree.map(lambda x: x[:, perm], obs)
    apply = jax.jit(net.apply_obs)
    l1, v1 = apply(params, obs)
    l2, v2 = apply(params, obs_p)
    np.testing.assert_allclose(np.asarray(l1)[:, perm], np.asarray(l2), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(v1)[:, perm], np.asarray(v2), rtol=1e-5, atol=1e-5)


def test_gat_mixes_neighbours_only() -> None:
    """Changing agent j changes h_i only if j is i's neighbour; isolated agents get 0."""
    layer = GATLayer(2, 4)
    x = jax.random.normal(jax.random.PRNGKey(0), (4, 8))
    adj = jnp.array(
        [[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [1, 1, 0, 0]], bool
    )  # agent 2 isolated, agent 3 listens to 0 and 1
    params = layer.init(jax.random.PRNGKey(1), x, adj)
    h = layer.apply(params, x, adj)
    assert h.shape == (4, 8)
    np.testing.assert_allclose(np.asarray(h[2]), 0.0)
    x2 = x.at[3].add(5.0)  # nobody listens to 3
    h2 = layer.apply(params, x2, adj)
    np.testing.assert_allclose(np.asarray(h2[:3]), np.asarray(h[:3]), atol=1e-6)
    x3 = x.at[1].add(5.0)  # 0 and 3 listen to 1
    h3 = layer.apply(params, x3, adj)
    assert not np.allclose(np.asarray(h3[0]), np.asarray(h[0]))
    assert not np.allclose(np.asarray(h3[3]), np.asarray(h[3]))
    np.testing.assert_allclose(np.asarray(h3[2]), 0.0)


def test_adjacency_modes() -> None:
    pos = jnp.array([[0.0, 0.0, 100.0], [500.0, 0.0, 100.0], [5000.0, 0.0, 100.0]])
    full = np.asarray(adjacency_matrix(pos, "full"))
    assert full.tolist() == [[False, True, True], [True, False, True], [True, True, False]]
    rng = np.asarray(adjacency_matrix(pos, "range", 1000.0))
    assert rng.tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    with pytest.raises(ValueError):
        adjacency_matrix(pos, "bogus")


def test_masked_actions_never_sampled() -> None:
    net = ActorCritic(A, NetworkConfig())
    obs = fake_obs(jax.random.PRNGKey(5), (64,), 5, mask_p=0.6)
    params = init_params(net, jax.random.PRNGKey(0), obs)
    logits, _ = jax.jit(net.apply_obs)(params, obs)
    mask = np.asarray(obs.action_mask)
    assert np.all(np.asarray(logits)[~mask] == MASK_LOGIT)
    sampled, deterministic = jax.jit(make_policy(net, False)), jax.jit(make_policy(net, True))
    for k in range(20):
        a = np.asarray(sampled(params, obs, None, None, jax.random.PRNGKey(100 + k)))
        assert np.all(np.take_along_axis(mask, a[..., None], -1))
    g = np.asarray(deterministic(params, obs, None, None, jax.random.PRNGKey(0)))
    assert np.all(np.take_along_axis(mask, g[..., None], -1))


def test_ac_is_smaller_and_flops_counted() -> None:
    obs = fake_obs(jax.random.PRNGKey(1), (1,), 5)
    counts = {}
    for name in ("default", "ac"):
        net = ActorCritic(A, CONFIGS[name])
        counts[name] = param_count(init_params(net, jax.random.PRNGKey(0), obs))
    assert counts["ac"] < counts["default"] < 40_000
    f_gat = forward_flops_per_agent(NetworkConfig(), A, 5, (11, 11, 4), (5, 5, 4), 6)
    f_ac = forward_flops_per_agent(dataclasses.replace(NetworkConfig(), use_gat=False), A, 5, (11, 11, 4), (5, 5, 4), 6)
    assert 0 < f_ac < f_gat < 200_000


def test_agent_id_bits_break_symmetry() -> None:
    """Identical observations give identical logits unless agent-ID bits are appended."""
    one = fake_obs(jax.random.PRNGKey(3), (2,), 1)
    same = jax.tree.map(lambda x: jnp.repeat(x, 4, axis=1), one)  # 4 agents, identical inputs
    for bits, expect_equal in ((0, True), (6, False)):
        net = ActorCritic(A, NetworkConfig(agent_id_bits=bits, use_gat=False))
        params = init_params(net, jax.random.PRNGKey(0), same)
        logits, _ = jax.jit(net.apply_obs)(params, same)
        equal = bool(jnp.allclose(logits[:, 0], logits[:, 1]))
        assert equal == expect_equal


def test_fused_actor_critic_first_layer_is_two_heads() -> None:
    # With a local critic the first hidden layers of actor and critic run as one Dense(2u):
    # the first u units feed the actor, the last u the critic (the same function as two layers).
    cfg = NetworkConfig(head_hidden=(8, 4))
    net = ActorCritic(A, cfg)
    obs = fake_obs(jax.random.PRNGKey(3), (2,), 3)
    params = init_params(net, jax.random.PRNGKey(4), obs)
    names = set(params["params"])
    assert {"actor_critic0", "actor1", "critic1"} <= names and not {"actor0", "critic0"} & names
    logits, value = net.apply_obs(params, obs)
    # Zeroing the critic's half of the fused kernel changes the value, not the logits.
    p2 = jax.tree.map(lambda x: x, params)
    k = p2["params"]["actor_critic0"]["kernel"]
    p2["params"]["actor_critic0"]["kernel"] = k.at[:, 8:].set(0.0)
    logits2, value2 = net.apply_obs(p2, obs)
    np.testing.assert_allclose(np.asarray(logits2), np.asarray(logits), rtol=1e-6, atol=1e-6)
    assert not np.allclose(np.asarray(value2), np.asarray(value))
    # A central critic reads a different input: separate layers.
    central = ActorCritic(A, NetworkConfig(critic="central"))
    names_c = set(init_params(central, jax.random.PRNGKey(4), obs)["params"])
    assert {"actor0", "critic0"} <= names_c
