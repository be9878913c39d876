"""The M-AGCDRL actor-critic: CNN encoders + masked graph attention over agents.

Per agent ``i`` (docs/model.md, Learners; the paper's Fig. 4):

1. a small CNN encodes the local window ``local [L, L, 4]`` and another the
   low-resolution global map ``global_map [G, G, 4]``; the flattened features
   are concatenated with the vector features ``vector [6]`` and projected to
   ``hc_i [E]`` (``E = embed_dim``);
2. a multi-head graph-attention layer (GAT, or GATv2) over the *agent axis*
   aggregates the neighbours' ``hc_j`` into ``h_i [H * F]`` (``H`` heads of
   width ``F``); the adjacency is fully connected without self-loops (the
   paper) or "within communication range" from ``uav_positions_m``; with
   ``edge_features="relative_position"`` the scores and messages also read the
   offsets ``p_j - p_i`` (`GATLayer`), and ``gat_rounds > 1`` stacks rounds;
3. the actor head maps ``[hc_i, h_i]`` to categorical logits over the ``A``
   moves, illegal moves (``action_mask == False``) set to ``MASK_LOGIT``;
   the critic head maps ``[hc_i, h_i]`` to a value ``V_i`` (decentralised), or,
   with ``critic="central"`` (MAPPO style), ``[hc_i, h_i, mean_j hc_j]`` to a
   value per agent that sees every agent's features.

All weights are shared across agents (the agent axis is just a batch axis for
the CNN and heads, and the GAT is permutation-equivariant), so one set of
parameters runs any number of agents ``N`` (up to ``2 ** agent_id_bits``). An agent whose
``action_mask`` row is all False is absent (a padded or failed UAV): it sends no message and the
central critic's pooling leaves it out. ``use_gat=False`` removes the
attention layer (``h_i = 0`` is not fed; the heads see ``hc_i`` only): the
paper's "ordinary actor-critic" baseline ``ac``.

The module is Flax *linen*. Inputs may carry any leading batch axes:
``local [..., N, L, L, 4]`` etc.; outputs are ``logits [..., N, A]`` and
``value [..., N]``.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.agents.attention import GATLayer, IntentionLayer, adjacency_matrix
from jaxmec.agents.base import MASK_LOGIT
from jaxmec.errors import ConfigError
from jaxmec.sim.types import Observation
from jaxmec.validation import Validated, setting

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class NetworkConfig(Validated):
    """Sizes and options of the actor-critic (static, hashable, validated).

    The defaults are sized for training on a few CPU cores; docs/training.md describes the network
    (`param_count` and `forward_flops_per_agent` measure a configuration).
    """

    encoder: Literal["dense", "conv"] = "dense"
    """``"dense"`` (the default): each map is encoded by one linear layer over the whole window (a convolution
    whose kernel covers the map, i.e. a patch embedding; much cheaper to train on XLA:CPU); ``"conv"``: stacks of
    3x3 convolutions (the paper's CNN) followed by the same projection."""
    local_features: int = setting(32, lo=1, hi=4096)
    """Units of the local-window encoder output (``encoder="dense"``)."""
    global_features: int = setting(16, lo=1, hi=4096)
    """Units of the global-map encoder output (``encoder="dense"``)."""
    local_channels: tuple[int, ...] = setting((8,), lo=1, hi=4096)
    """Output channels of the local-window CNN layers (``encoder="conv"``, 3x3 kernels)."""
    local_stride: int = setting(2, lo=1, hi=11)
    """Stride of every local-window conv layer (VALID padding)."""
    global_channels: tuple[int, ...] = setting((4,), lo=1, hi=4096)
    """Output channels of the global-map CNN layers (``encoder="conv"``, 3x3, stride 1)."""
    embed_dim: int = setting(32, lo=1, hi=4096)
    """Width of ``hc_i``, each agent's embedding (the encoded maps and the vector features, projected)."""
    gat_version: Literal["v1", "v2"] = "v1"
    """``"v1"`` (GAT) or ``"v2"`` (GATv2) attention scores."""
    gat_heads: int = setting(2, lo=1, hi=64)
    """Attention heads of the GAT layer."""
    gat_head_dim: int = setting(16, lo=1, hi=4096)
    """Width of each head's output; ``h_i`` has ``gat_heads * gat_head_dim`` units."""
    gat_rounds: int = setting(1, lo=1, hi=8)
    """Message-passing rounds: round 1 reads ``hc``, round ``k > 1`` (a GAT layer of its own) reads
    ``[hc, h^{(k-1)}]``; the heads read the last round's ``h``. With ``k`` rounds an agent hears of agents up
    to ``k`` hops away (under ``adjacency="range"``) and of what its neighbours heard."""
    edge_features: Literal["auto", "none", "relative_position"] = "auto"
    """``"none"`` (the paper) or ``"relative_position"``: every round's scores and messages also read the offset
    ``(p_j - p_i) / edge_scale_m`` and its norm (`GATLayer`), so each agent learns where the others are from
    itself (with ``env.observe_others=false`` its maps do not show them). ``"auto"`` (the default):
    ``relative_position`` when the agents cannot see each other (a `TrainConfig` whose ``env.observe_others``
    is false resolves it; `resolved_network`), ``"none"`` otherwise, where the maps already show the others."""
    edge_scale_m: float = setting(500.0, lo=0.0, lo_open=True)
    """Length (m) that normalises the offsets of ``edge_features="relative_position"``."""
    use_gat: bool = True
    """Include the graph-attention layer (``False``: the ``ac`` baseline)."""
    adjacency: Literal["full", "range"] = "full"
    """``"full"`` (every other agent, the paper) or ``"range"`` (within ``comm_range_m``)."""
    comm_range_m: float = setting(1000.0, lo=0.0)
    """Communication range for ``adjacency="range"`` (m, 3-D distance)."""
    head_hidden: tuple[int, ...] = setting((32,), lo=1, hi=4096)
    """Hidden units of the actor and critic heads (one hidden layer each)."""
    critic: Literal["local", "central"] = "local"
    """``"local"`` (``V_i`` from ``[hc_i, h_i]``) or ``"central"`` (adds ``mean_j hc_j``)."""
    agent_id_bits: int = setting(6, lo=0, hi=16)
    """Append the agent index in binary (this many bits, 0 = off; 6 bits cover N <= 64) to the vector features.
    Weights stay shared and any N runs the same network, but agents can break symmetry: a deterministic shared
    policy otherwise sends co-located UAVs, whose observations are identical, the same way forever."""
    decoding: Literal["parallel", "sequential"] = "parallel"
    """``"parallel"`` (the default): every agent picks its move from the observations alone (the paper).
    ``"sequential"`` (autoregressive, as in the Multi-Agent Transformer): agent ``i`` picks after agents
    ``0..i-1`` and reads their chosen moves through a causal attention layer (`IntentionLayer`), so the
    graph carries what no map can: the neighbours' intentions. Needs the GAT (``use_gat``); the critic stays
    ``V(s)``."""


def resolved_network(net: NetworkConfig, observe_others: bool) -> NetworkConfig:
    """``net`` with ``edge_features="auto"`` resolved: ``relative_position`` when the agents' observations do not
    show each other (``observe_others`` false), where the messages are the only news of where the others are."""
    if net.edge_features != "auto":
        return net
    return dataclasses.replace(net, edge_features="none" if observe_others else "relative_position")


def _conv_stack(x: Array, channels: Sequence[int], stride: int, prefix: str) -> Array:
    """3x3 VALID convs + ReLU on ``x [..., H, W, C]``, flattened to ``[..., F]``.

    Must be called inside a ``@nn.compact`` method (the convs become its submodules).
    """
    for k, c in enumerate(channels):
        x = nn.Conv(c, (3, 3), strides=(stride, stride), padding="VALID", name=f"{prefix}{k}")(x)
        x = nn.relu(x)
    return x.reshape(x.shape[:-3] + (-1,))


def _key(key: Array | None) -> Array:
    """``key``; ConfigError when it is missing (sampled moves need a PRNG key)."""
    if key is None:
        raise ConfigError("sampling moves needs a PRNG key (got None); pass a key or decode deterministically")
    return key


def _pick(logits: Array, decode: str, key: Array | None) -> Array:
    """int32 moves from ``logits``: their argmax (``decode="argmax"``) or a draw with ``key`` (``"sample"``)."""
    action = jnp.argmax(logits, axis=-1) if decode == "argmax" else jax.random.categorical(_key(key), logits)
    return action.astype(jnp.int32)


def _pooled(hc: Array, present: Array) -> Array:
    """``mean_j hc_j`` over the present agents (``present [..., N]``), broadcast to every agent ``[..., N, E]``."""
    w = present.astype(hc.dtype)[..., None]
    mean = jnp.sum(hc * w, axis=-2, keepdims=True) / jnp.maximum(jnp.sum(w, axis=-2, keepdims=True), 1.0)
    return jnp.broadcast_to(mean, hc.shape)


class ActorCritic(nn.Module):
    """The M-AGCDRL actor-critic (or the ``ac`` baseline with ``use_gat=False``).

    Call with the observation fields; every input has the same leading axes
    ``[...]`` (e.g. ``[B]`` envs) followed by the agent axis ``N``.
    """

    num_actions: int
    """``A``, the size of the action set (the actor's logits)."""
    config: NetworkConfig = NetworkConfig()
    """The sizes and options."""

    @nn.compact
    def __call__(
        self,
        local: Array,
        global_map: Array,
        vector: Array,
        action_mask: Array,
        uav_positions_m: Array,
        actions: Array | None = None,
        decode: Literal["argmax", "sample"] | None = None,
        key: Array | None = None,
    ) -> tuple[Array, ...]:
        """Return ``(logits [..., N, A], value [..., N])``, or with ``decode`` also the chosen ``actions [..., N]``.

        With ``decoding="sequential"`` the logits of agent ``i`` are conditioned on the moves of agents
        ``j < i``: on ``actions`` when given (teacher forcing: the PPO loss re-evaluating a rollout), else on
        the moves ``decode`` picks agent after agent (``"argmax"`` or ``"sample"`` with ``key``). With
        ``decoding="parallel"`` ``actions`` is ignored and ``decode`` picks from the logits at once
        (``jax.random.categorical(key, logits)``, as `jaxmec.agents.ppo.make_policy` does).

        Args:
          local: ``[..., N, L, L, C]`` local window.
          global_map: ``[..., N, G, G, C]`` low-resolution global map.
          vector: ``[..., N, V]`` vector features.
          action_mask: ``[..., N, A]`` bool, ``False`` = illegal.
          uav_positions_m: ``[..., N, 3]`` (m), for range adjacency.
        """
        cfg = self.config
        if cfg.encoder == "conv":
            fl = _conv_stack(local, cfg.local_channels, cfg.local_stride, "local_conv")
            fg = _conv_stack(global_map, cfg.global_channels, 1, "global_conv")
        else:
            flat = lambda x: x.reshape(x.shape[:-3] + (-1,))  # noqa: E731
            fl = nn.relu(nn.Dense(cfg.local_features, name="local_enc")(flat(local)))
            fg = nn.relu(nn.Dense(cfg.global_features, name="global_enc")(flat(global_map)))
        if cfg.agent_id_bits:
            n = vector.shape[-2]
            bits = (jnp.arange(n)[:, None] >> jnp.arange(cfg.agent_id_bits)[None, :]) & 1  # [N, bits]
            vector = jnp.concatenate(
                [vector, jnp.broadcast_to(bits.astype(vector.dtype), vector.shape[:-1] + (cfg.agent_id_bits,))], -1
            )
        hc = nn.relu(nn.Dense(cfg.embed_dim, name="embed")(jnp.concatenate([fl, fg, vector], -1)))
        if cfg.decoding == "sequential" and not cfg.use_gat:
            raise ValueError("decoding='sequential' reads the earlier agents' moves through the GAT: needs use_gat")
        present = action_mask.any(-1)  # [..., N]: an all-False row marks an absent UAV (EnvState.alive)
        if cfg.use_gat:
            adj = adjacency_matrix(uav_positions_m, cfg.adjacency, cfg.comm_range_m) & present[..., None, :]
            z = jnp.concatenate([hc, self._message_passing(cfg, hc, adj, uav_positions_m)], -1)
        else:
            z = hc
        if cfg.decoding == "sequential":
            return self._sequential(cfg, hc, z, action_mask, adj, actions, decode, key)
        v = z
        if cfg.critic == "central":
            v = jnp.concatenate([z, _pooled(hc, present)], -1)
        a, hidden = z, list(cfg.head_hidden)
        if hidden and cfg.critic == "local":
            # Actor and critic read the same z: their first hidden layers run as one
            # Dense of width 2u (the same function as two Dense(u), one matmul and one
            # weight-gradient matmul instead of two; XLA:CPU pays per op at these sizes).
            u = hidden.pop(0)
            both = nn.tanh(nn.Dense(2 * u, name="actor_critic0")(z))
            a, v = both[..., :u], both[..., u:]
            first = 1
        else:
            first = 0
        for k, u in enumerate(hidden, start=first):
            a = nn.tanh(nn.Dense(u, name=f"actor{k}")(a))
        logits = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(0.01), name="actor_out")(a)
        logits = jnp.where(action_mask, logits, MASK_LOGIT)
        for k, u in enumerate(hidden, start=first):
            v = nn.tanh(nn.Dense(u, name=f"critic{k}")(v))
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="critic_out")(v)
        if decode is None:
            return logits, value[..., 0]
        return logits, value[..., 0], _pick(logits, decode, key)

    def _message_passing(self, cfg: NetworkConfig, hc: Array, adj: Array, positions_m: Array) -> Array:
        """``h^{(K)}`` of ``K = gat_rounds`` GAT layers: ``h^{(1)} = GAT_1(hc)``, ``h^{(k)} = GAT_k([hc, h^{(k-1)}])``
        (layers ``gat``, ``gat1``, ...; called from ``__call__``, whose submodules these are)."""
        h = hc
        for k in range(cfg.gat_rounds):
            layer = GATLayer(
                cfg.gat_heads,
                cfg.gat_head_dim,
                cfg.gat_version,
                "relative_position" if cfg.edge_features == "relative_position" else "none",
                cfg.edge_scale_m,
                name="gat" if k == 0 else f"gat{k}",
            )
            h = layer(hc if k == 0 else jnp.concatenate([hc, h], -1), adj, positions_m)
        return h

    def _sequential(
        self,
        cfg: NetworkConfig,
        hc: Array,
        z: Array,
        action_mask: Array,
        adj: Array,
        actions: Array | None,
        decode: str | None,
        key: Array | None,
    ) -> tuple[Array, ...]:
        """The heads of ``decoding="sequential"`` (called from ``__call__``, whose submodules these are)."""
        v = z
        if cfg.critic == "central":
            v = jnp.concatenate([z, _pooled(hc, action_mask.any(-1))], -1)
        for k, u in enumerate(cfg.head_hidden):
            v = nn.tanh(nn.Dense(u, name=f"critic{k}")(v))
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="critic_out")(v)[..., 0]
        intent = IntentionLayer(cfg.gat_heads, cfg.gat_head_dim, self.num_actions, name="intent")
        layers = [nn.Dense(u, name=f"actor{k}") for k, u in enumerate(cfg.head_hidden)]
        out = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(0.01), name="actor_out")

        def actor(zi: Array, mi: Array, mask: Array) -> Array:
            a = jnp.concatenate([zi, mi], -1)
            for layer in layers:
                a = nn.tanh(layer(a))
            return jnp.where(mask, out(a), MASK_LOGIT)

        if decode is None:  # teacher forcing (or init): every row conditioned on the given moves
            acts = jnp.zeros(hc.shape[:-1], jnp.int32) if actions is None else actions
            return actor(z, intent(hc, adj, acts), action_mask), value
        n = hc.shape[-2]
        keys: list[Array | None] = [None] * n if decode == "argmax" else list(jax.random.split(_key(key), n))
        acts = jnp.zeros(hc.shape[:-1], jnp.int32)
        rows = []
        for i in range(n):  # N is static: unrolled, agent i reads the moves of agents 0..i-1
            lg = actor(z[..., i, :], intent(hc, adj, acts)[..., i, :], action_mask[..., i, :])
            acts = acts.at[..., i].set(_pick(lg, decode, keys[i]))
            rows.append(lg)
        return jnp.stack(rows, -2), value, acts

    def apply_obs(self, params: Any, obs: Observation, actions: Array | None = None) -> tuple[Array, Array]:
        """``self.apply`` on an ``Observation`` (any leading axes); ``actions`` condition sequential decoding."""
        if self.config.decoding == "parallel":
            actions = None
        out = self.apply(params, obs.local, obs.global_map, obs.vector, obs.action_mask, obs.uav_positions_m, actions)
        return typing.cast(tuple[Array, Array], out)

    def decode_obs(
        self, params: Any, obs: Observation, key: Array | None, deterministic: bool
    ) -> tuple[Array, Array, Array]:
        """``(logits, value, actions)``: the moves picked (argmax if ``deterministic``, else sampled with ``key``),
        agent after agent under ``decoding="sequential"``; ``logits`` are those the moves were picked from."""
        out = self.apply(
            params,
            obs.local,
            obs.global_map,
            obs.vector,
            obs.action_mask,
            obs.uav_positions_m,
            None,
            "argmax" if deterministic else "sample",
            key,
        )
        return typing.cast(tuple[Array, Array, Array], out)


def init_params(net: ActorCritic, key: Array, obs: Observation) -> Any:
    """Initialise ``net`` from one example observation (any leading axes)."""
    return net.init(key, obs.local, obs.global_map, obs.vector, obs.action_mask, obs.uav_positions_m)


def param_count(params: Any) -> int:
    """Number of scalar parameters in a pytree."""
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))


def _gat_flops(cfg: NetworkConfig, d_in: int, num_agents: int) -> int:
    """FLOPs (2 per MAC) of one agent's row of one `GATLayer` with input width ``d_in``."""
    hf, heads = cfg.gat_heads * cfg.gat_head_dim, cfg.gat_heads
    edges = cfg.edge_features == "relative_position"
    if cfg.gat_version == "v2":
        flops = 2 * 2 * d_in * hf  # W_l, W_r
        flops += num_agents * (3 * hf + 2 * hf)  # pair sums + score, weighted sum
        if edges:  # W_p p, the pair offsets + distance term, the aggregated offsets and distance
            flops += 2 * 3 * hf + num_agents * (4 * hf + 2 * heads) + 2 * hf
    else:
        flops = 2 * d_in * hf + 4 * hf  # W, the two score projections
        flops += num_agents * (2 * heads + 2 * hf)  # pair scores, weighted sum
        if edges:  # W_p p, a_e . W_p p, the pair distance terms, the aggregated distance
            flops += 2 * 3 * hf + 2 * hf + num_agents * 4 * heads + 2 * hf
    return flops


def forward_flops_per_agent(
    cfg: NetworkConfig,
    num_actions: int,
    num_agents: int,
    local_shape: tuple[int, int, int],
    global_shape: tuple[int, int, int],
    vector_dim: int,
) -> int:
    """Multiply-add FLOPs (2 per MAC) of one agent's forward pass (matmuls/convs only)."""

    def conv(shape: tuple[int, int, int], chans: Sequence[int], stride: int) -> tuple[int, int]:
        h, w, c = shape
        fl = 0
        for co in chans:
            h, w = (h - 3) // stride + 1, (w - 3) // stride + 1
            fl += 2 * h * w * 9 * c * co
            c = co
        return fl, h * w * c

    if cfg.encoder == "conv":
        f1, d1 = conv(local_shape, cfg.local_channels, cfg.local_stride)
        f2, d2 = conv(global_shape, cfg.global_channels, 1)
    else:
        d1, d2 = cfg.local_features, cfg.global_features
        f1 = 2 * int(np.prod(local_shape)) * d1
        f2 = 2 * int(np.prod(global_shape)) * d2
    flops = f1 + f2 + 2 * (d1 + d2 + vector_dim + cfg.agent_id_bits) * cfg.embed_dim
    z = cfg.embed_dim
    if cfg.use_gat:
        hf = cfg.gat_heads * cfg.gat_head_dim
        for k in range(cfg.gat_rounds):
            flops += _gat_flops(cfg, cfg.embed_dim + (hf if k else 0), num_agents)
        z += hf
    critic_in = z + (cfg.embed_dim if cfg.critic == "central" else 0)
    actor_in = z
    if cfg.decoding == "sequential":  # IntentionLayer: W, U (one-hot), scores, weighted sum; wider actor input
        hf = cfg.gat_heads * cfg.gat_head_dim
        flops += 2 * (cfg.embed_dim + num_actions) * hf + 4 * hf + num_agents * (2 * cfg.gat_heads + 2 * hf)
        actor_in = z + hf
    for d, out in ((actor_in, num_actions), (critic_in, 1)):
        for u in cfg.head_hidden:
            flops += 2 * d * u
            d = u
        flops += 2 * d * out
    return int(flops)
