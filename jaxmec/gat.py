"""Public face of the network (the user's ``jaxmec/gat.py``): the CNN + graph-attention actor-critic lives in
:mod:`jaxmec.agents.network`, its attention layers in :mod:`jaxmec.agents.attention`."""

from jaxmec.agents.attention import GATLayer, IntentionLayer, adjacency_matrix
from jaxmec.agents.network import (
    ActorCritic,
    NetworkConfig,
    forward_flops_per_agent,
    init_params,
    param_count,
)

__all__ = [
    "ActorCritic",
    "GATLayer",
    "IntentionLayer",
    "NetworkConfig",
    "adjacency_matrix",
    "forward_flops_per_agent",
    "init_params",
    "param_count",
]
