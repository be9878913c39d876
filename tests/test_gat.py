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
    "edges-v1": NetworkConfig(edge_features="relative_position"),
    "edges-v2-range-2rounds": NetworkConfig(
        edge_features="relative_position", gat_version="v2", gat_rounds=2, adjacency="range", comm_range_m=900.0
    ),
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


@pytest.mark.parametrize("name", ["default", "v2-range-central", "edges-v1", "edges-v2-range-2rounds"])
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


def test_default_params_tree_unchanged() -> None:
    """The default network has one GAT layer ``gat`` with the v1 parameters only (no edge or round weights)."""
    obs = fake_obs(jax.random.PRNGKey(1), (1,), 5)
    params = init_params(ActorCritic(A, NetworkConfig()), jax.random.PRNGKey(0), obs)["params"]
    assert set(params) == {"local_enc", "global_enc", "embed", "gat", "actor_critic0", "actor_out", "critic_out"}
    shapes = {jax.tree_util.keystr(k): v.shape for k, v in jax.tree_util.tree_leaves_with_path(params["gat"])}
    assert shapes == {
        "['W_l']['bias']": (32,),
        "['W_l']['kernel']": (32, 32),
        "['attn_l']": (2, 1, 16),
        "['attn_r']": (2, 1, 16),
    }
    assert param_count({"params": params}) == 24_698
    rounds = init_params(ActorCritic(A, NetworkConfig(gat_rounds=3)), jax.random.PRNGKey(0), obs)["params"]
    assert {"gat", "gat1", "gat2"} <= set(rounds) and rounds["gat1"]["W_l"]["kernel"].shape == (64, 32)


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_relative_position_message_reads_geometry(version: str) -> None:
    """With edge features h_i changes when a neighbour moves (same features x), is unchanged under a common
    translation of all agents, and has no NaN (values or gradients) for an agent with no neighbours."""
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 4, 8))
    pos = jax.random.uniform(jax.random.PRNGKey(1), (2, 4, 3)) * 1000.0
    adj = adjacency_matrix(pos, "full")
    layer = GATLayer(2, 4, version, "relative_position", 500.0)
    params = layer.init(jax.random.PRNGKey(2), x, adj, pos)
    h = layer.apply(params, x, adj, pos)
    moved = pos.at[:, 3, :2].add(300.0)
    h_moved = layer.apply(params, x, adj, moved)
    assert not np.allclose(np.asarray(h_moved[:, :3]), np.asarray(h[:, :3]), atol=1e-4)
    shifted = layer.apply(params, x, adj, pos + jnp.array([700.0, -250.0, 30.0]))
    np.testing.assert_allclose(np.asarray(shifted), np.asarray(h), rtol=1e-4, atol=1e-5)
    # Without edge features the message ignores the geometry (full adjacency).
    plain = GATLayer(2, 4, version)
    p0 = plain.init(jax.random.PRNGKey(2), x, adj)
    np.testing.assert_array_equal(np.asarray(plain.apply(p0, x, adj, moved)), np.asarray(plain.apply(p0, x, adj, pos)))
    # Agent 2 isolated: h_2 = 0, finite gradients.
    lonely = adj.at[:, 2, :].set(False)
    h_l = layer.apply(params, x, lonely, pos)
    np.testing.assert_allclose(np.asarray(h_l[:, 2]), 0.0)
    grads = jax.grad(lambda p: jnp.sum(layer.apply(p, x, lonely, pos) ** 2))(params)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))
    none = jnp.zeros_like(adj)
    grads = jax.grad(lambda p: jnp.sum(layer.apply(p, x, none, pos)))(params)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))


def test_relative_position_equals_dense_edge_projection() -> None:
    """The split by linearity (`edge_terms`) equals the explicit ``W_e e_ij`` on ``[.., H, i, j, F]``."""
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 8))
    pos = jax.random.uniform(jax.random.PRNGKey(1), (3, 3)) * 1000.0
    adj = adjacency_matrix(pos, "full")
    layer = GATLayer(1, 4, "v2", "relative_position", 500.0)
    params = layer.init(jax.random.PRNGKey(2), x, adj, pos)
    pr = params["params"]
    diff = (pos[None, :, :] - pos[:, None, :]) / 500.0  # [i, j, 3]
    e_ij = jnp.concatenate([diff, jnp.linalg.norm(diff, axis=-1, keepdims=True)], -1)
    g = e_ij @ pr["W_e"]  # [i, j, F]
    xl = x @ pr["W_l"]["kernel"] + pr["W_l"]["bias"]
    xr = x @ pr["W_r"]["kernel"] + pr["W_r"]["bias"]
    score = jnp.sum(jax.nn.leaky_relu(xr[:, None] + xl[None, :] + g, 0.2) * pr["attn"][0, 0], -1)
    score = jnp.where(adj, score, -jnp.inf)
    alpha = jax.nn.softmax(score, axis=-1)
    expect = jax.nn.elu(jnp.einsum("ij,ijf->if", alpha, xl[None, :] + g))
    np.testing.assert_allclose(np.asarray(layer.apply(params, x, adj, pos)), np.asarray(expect), rtol=1e-4, atol=1e-5)


def test_edge_and_round_flops_counted() -> None:
    args = (A, 10, (11, 11, 4), (5, 5, 4), 6)
    base = forward_flops_per_agent(NetworkConfig(), *args)
    edges = forward_flops_per_agent(NetworkConfig(edge_features="relative_position"), *args)
    two = forward_flops_per_agent(NetworkConfig(edge_features="relative_position", gat_rounds=2), *args)
    v2 = forward_flops_per_agent(NetworkConfig(edge_features="relative_position", gat_version="v2"), *args)
    assert base < edges < two and edges < v2
