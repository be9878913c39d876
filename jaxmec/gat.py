"""The CNN + graph-attention actor-critic of M-AGCDRL (Flax linen), with its attention layers.

`ActorCritic` encodes each UAV's local window and global map with CNN encoders, mixes the agents'
embeddings with a masked multi-head graph-attention layer (`GATLayer`; `adjacency_matrix` says who
hears whom) and maps the result to move logits and a value per agent. `NetworkConfig` holds the sizes
and options (``use_gat=False`` is the AC baseline; ``decoding="sequential"`` adds `IntentionLayer`;
``edge_features="relative_position"`` lets the messages read the senders' offsets, `edge_terms`).
The definitions live in `jaxmec.agents.network` and `jaxmec.agents.attention`.
"""

from jaxmec.agents.attention import GATLayer, IntentionLayer, adjacency_matrix, edge_terms
from jaxmec.agents.network import (
    ActorCritic,
    NetworkConfig,
    forward_flops_per_agent,
    init_params,
    param_count,
    resolved_network,
)

__all__ = [
    "ActorCritic",
    "GATLayer",
    "IntentionLayer",
    "NetworkConfig",
    "adjacency_matrix",
    "edge_terms",
    "forward_flops_per_agent",
    "init_params",
    "param_count",
    "resolved_network",
]
