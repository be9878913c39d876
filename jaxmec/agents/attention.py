"""Graph attention over the agent axis: the paper's GAT layer, the causal layer of sequential decoding and the
adjacency they attend over (the layers of `jaxmec.agents.network.ActorCritic`)."""

from __future__ import annotations

from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxmec.agents.base import MASK_LOGIT

Array = jax.Array


def adjacency_matrix(positions_m: Array, mode: str = "full", comm_range_m: float = 1000.0) -> Array:
    """Boolean adjacency ``adj[..., i, j]`` = agent ``i`` receives from ``j``; no self-loops.

    Args:
      positions_m: ``[..., N, 3]`` UAV positions (m).
      mode: ``"full"`` (all pairs ``i != j``) or ``"range"`` (3-D distance <= range).
      comm_range_m: communication range (m) for ``mode="range"``.

    Returns:
      ``[..., N, N]`` bool.
    """
    n = positions_m.shape[-2]
    not_self = ~jnp.eye(n, dtype=bool)
    if mode == "full":
        return jnp.broadcast_to(not_self, positions_m.shape[:-2] + (n, n))
    if mode == "range":
        diff = positions_m[..., :, None, :] - positions_m[..., None, :, :]
        d2 = jnp.sum(diff * diff, axis=-1)
        return (d2 <= comm_range_m * comm_range_m) & not_self
    raise ValueError(f"adjacency mode must be 'full' or 'range', got {mode!r}")


def edge_terms(positions_m: Array, scale_m: float) -> tuple[Array, Array]:
    """The edge features of ``edge_features="relative_position"``, split by linearity.

    The feature of edge ``j -> i`` is ``e_ij = [(p_j - p_i) / s, |p_j - p_i| / s]`` (``s = scale_m``), so a
    linear map ``W_e e_ij = W_p p_j / s - W_p p_i / s + d_ij w_d`` needs only the per-agent ``p / s [..., N, 3]``
    and the pair distances ``d_ij = |p_j - p_i| / s [..., N, N]``.

    Args:
      positions_m: ``[..., N, 3]`` UAV positions (m).
      scale_m: the length (m) that normalises the offsets.

    Returns:
      ``(p / s [..., N, 3], d [..., i, j])``.
    """
    p = positions_m / scale_m
    diff = p[..., None, :, :] - p[..., :, None, :]  # [..., i, j, 3]: p_j - p_i
    d = jnp.sqrt(jnp.sum(diff * diff, axis=-1) + 1e-12)
    return p, d


class GATLayer(nn.Module):
    """Masked multi-head graph attention over the agent axis.

    ``version="v1"`` (Velickovic et al., ICLR 2018):
    ``e_ij^k = LeakyReLU(a_r^k . W^k x_i + a_l^k . W^k x_j)``;
    ``version="v2"`` (GATv2, Brody et al., ICLR 2022):
    ``e_ij^k = a^k . LeakyReLU(W_r^k x_i + W_l^k x_j)``.
    Then ``alpha_ij = softmax_j(e_ij)`` over the neighbours ``adj[i, j]`` and
    ``h_i = ELU(concat_k sum_j alpha_ij^k W_l^k x_j)``. An agent with no
    neighbour gets ``h_i = 0`` (no NaN). The scores are broadcasts and sums; the
    aggregation stays one batched ``einsum`` (an explicit broadcast-and-sum and an
    unrolled sum over ``j`` are slower forward + backward on XLA:CPU at the
    training shapes).

    ``edge_features="relative_position"``: score and message also read the edge feature
    ``e_ij = [(p_j - p_i) / s, |p_j - p_i| / s]`` (`edge_terms`) through ``g_ij^k = W_e^k e_ij``:
    v1 ``e_ij^k = LeakyReLU(a_r^k . W^k x_i + a_l^k . W^k x_j + a_e^k . g_ij^k)`` (GAT with edge
    attributes, as PyG ``GATConv(edge_dim=...)``), v2 ``e_ij^k = a^k . LeakyReLU(W_r^k x_i + W_l^k x_j +
    g_ij^k)`` (GATv2 with edge attributes, Brody et al. Sec. 4 / PyG ``GATv2Conv``), and the message is
    ``W_l^k x_j + g_ij^k``, so that ``h_i`` carries the (attention-weighted) offsets of the neighbours from
    ``i`` itself, as in LPAC (Agarwal et al., 2024), whose GNN messages carry the relative positions. Static
    (v1) attention ranks the neighbours the same for every ``i`` up to the edge term; the relative offsets
    make each agent's message its own.
    """

    heads: int
    """``K``, the attention heads."""
    head_dim: int
    """Width of each head's output; ``h_i`` has ``heads * head_dim`` units."""
    version: Literal["v1", "v2"] = "v1"
    """``"v1"`` (GAT scores) or ``"v2"`` (GATv2 scores)."""
    edge_features: Literal["none", "relative_position"] = "none"
    """``"none"`` or ``"relative_position"`` (the scores and messages read ``e_ij``, above)."""
    edge_scale_m: float = 500.0
    """``s``, the length (m) that normalises the offsets of ``e_ij``."""

    @nn.compact
    def __call__(self, x: Array, adj: Array, positions_m: Array | None = None) -> Array:
        """``x [..., N, D]``, ``adj [..., N, N]`` bool (``positions_m [..., N, 3]`` m with edge features)
        -> ``h [..., N, heads * head_dim]``."""
        h, f = self.heads, self.head_dim
        n = x.shape[-2]
        # Heads-first layout [..., H, N, F]: the softmax and the weighted sum then
        # run over the minor axis (~3x faster on XLA:CPU than [..., N, N, H]).
        heads_first = lambda y: jnp.swapaxes(y.reshape(y.shape[:-1] + (h, f)), -2, -3)  # noqa: E731
        xl = heads_first(nn.Dense(h * f, name="W_l")(x))  # [..., H, N, F]
        edges = self.edge_features == "relative_position"
        if edges:
            if positions_m is None:
                raise ValueError("edge_features='relative_position' needs positions_m")
            p, d = edge_terms(positions_m, self.edge_scale_m)
            w_e = self.param("W_e", nn.initializers.lecun_normal(), (4, h * f))
            gp = heads_first(p @ w_e[:3])  # [..., H, N, F]: W_p p / s
            wd = w_e[3].reshape(h, 1, f)  # w_d per head
            dh = d[..., None, :, :]  # [..., 1, i, j]
        if self.version == "v2":
            xr = heads_first(nn.Dense(h * f, name="W_r")(x))
            a = self.param("attn", nn.initializers.lecun_normal(), (h, 1, 1, f))
            pre = xr[..., :, :, None, :] + xl[..., :, None, :, :]
            if edges:  # + g_ij = W_p p_j - W_p p_i + d_ij w_d
                pre = pre + gp[..., :, None, :, :] - gp[..., :, :, None, :] + dh[..., None] * wd[..., None, :]
            e = jnp.sum(nn.leaky_relu(pre, 0.2) * a, axis=-1)  # [..., H, i, j]
        else:
            a_l = self.param("attn_l", nn.initializers.lecun_normal(), (h, 1, f))
            a_r = self.param("attn_r", nn.initializers.lecun_normal(), (h, 1, f))
            sl = jnp.sum(xl * a_l, axis=-1)  # [..., H, N]
            sr = jnp.sum(xl * a_r, axis=-1)
            pre = sr[..., :, :, None] + sl[..., :, None, :]
            if edges:  # + a_e . g_ij, per pair a scalar
                a_e = self.param("attn_e", nn.initializers.lecun_normal(), (h, 1, f))
                se = jnp.sum(gp * a_e, axis=-1)  # [..., H, N]
                pre = pre + se[..., :, None, :] - se[..., :, :, None] + dh * jnp.sum(wd * a_e, -1)[..., None]
            e = nn.leaky_relu(pre, 0.2)  # [..., H, i, j]
        mask = adj[..., None, :, :]  # [..., 1, i, j]
        e = jnp.where(mask, e, MASK_LOGIT)
        e = e - jax.lax.stop_gradient(jnp.max(e, axis=-1, keepdims=True))
        w = jnp.where(mask, jnp.exp(e), 0.0)
        denom = jnp.sum(w, axis=-1, keepdims=True)
        alpha = w / jnp.maximum(denom, 1e-30)  # rows without neighbours: all 0
        if edges:  # sum_j alpha_ij (W_l x_j + W_p p_j - W_p p_i + d_ij w_d)
            total = jnp.sum(alpha, axis=-1, keepdims=True)  # 1, or 0 without neighbours
            out = jnp.einsum("...hij,...hjf->...hif", alpha, xl + gp) - total * gp
            out = out + jnp.sum(alpha * dh, axis=-1, keepdims=True) * wd
        else:
            out = jnp.einsum("...hij,...hjf->...hif", alpha, xl)  # [..., H, N, F]
        out = jnp.swapaxes(out, -2, -3).reshape(x.shape[:-2] + (n, h * f))
        return nn.elu(out)


class IntentionLayer(nn.Module):
    """Causal graph attention over the moves already chosen (``NetworkConfig.decoding="sequential"``).

    Agent ``i`` reads only agents ``j < i`` (and ``adj[i, j]``), each message carrying ``j``'s features and
    its chosen move: ``m_i = ELU(concat_k sum_{j<i} alpha_ij^k (W^k x_j + U^k onehot(a_j)))`` with GAT (v1)
    scores on ``W^k x``, softmax over ``j < i``. ``m_0 = 0``. Row ``i`` does not depend on ``a_j`` for
    ``j >= i``, so decoding agent after agent and re-evaluating all rows with the chosen moves (teacher
    forcing, in the PPO loss) give the same logits.
    """

    heads: int
    """``K``, the attention heads."""
    head_dim: int
    """Width of each head's output; ``m_i`` has ``heads * head_dim`` units."""
    num_actions: int
    """``A``, the size of the action set (the moves are one-hot encoded)."""

    @nn.compact
    def __call__(self, x: Array, adj: Array, actions: Array) -> Array:
        """``x [..., N, D]``, ``adj [..., N, N]`` bool, ``actions [..., N]`` int -> ``m [..., N, heads * head_dim]``."""
        h, f = self.heads, self.head_dim
        n = x.shape[-2]
        heads_first = lambda y: jnp.swapaxes(y.reshape(y.shape[:-1] + (h, f)), -2, -3)  # noqa: E731
        wx = heads_first(nn.Dense(h * f, name="W")(x))  # [..., H, N, F]
        ua = heads_first(nn.Dense(h * f, use_bias=False, name="U")(jax.nn.one_hot(actions, self.num_actions)))
        a_l = self.param("attn_l", nn.initializers.lecun_normal(), (h, 1, f))
        a_r = self.param("attn_r", nn.initializers.lecun_normal(), (h, 1, f))
        e = nn.leaky_relu(jnp.sum(wx * a_r, -1)[..., :, :, None] + jnp.sum(wx * a_l, -1)[..., :, None, :], 0.2)
        earlier = jnp.arange(n)[None, :] < jnp.arange(n)[:, None]  # [i, j]: j < i
        mask = (adj & earlier)[..., None, :, :]  # [..., 1, i, j]
        e = jnp.where(mask, e, MASK_LOGIT)
        e = e - jax.lax.stop_gradient(jnp.max(e, axis=-1, keepdims=True))
        w = jnp.where(mask, jnp.exp(e), 0.0)
        alpha = w / jnp.maximum(jnp.sum(w, axis=-1, keepdims=True), 1e-30)  # agent 0: all 0
        out = jnp.einsum("...hij,...hjf->...hif", alpha, wx + ua)
        return nn.elu(jnp.swapaxes(out, -2, -3).reshape(x.shape[:-2] + (n, h * f)))
