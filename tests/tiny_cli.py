"""The tiny `jaxmec train` configuration the CLI tests share (a helper module, not collected by pytest)."""

from __future__ import annotations

#: A tiny training run on the synthetic trace: 3 UAVs, 4 envs x 5 slots per update, 2 seeds, a small
#: network; no ``--total-steps`` (each test adds its own budget: 20 env-steps per update).
TINY_ARGS: list[str] = [
    "--scenario",
    "synthetic",
    "--uavs",
    "3",
    "--envs",
    "4",
    "--seeds",
    "2",
    "--set",
    "ppo.num_steps=5",
    "--set",
    "ppo.num_minibatches=2",
    "--set",
    "updates_per_chunk=2",
    "--set",
    "checkpoint_every=2",
    "--set",
    "env.episode_slots=6",
    "--set",
    "network.embed_dim=8",
    "--set",
    "network.local_features=8",
    "--set",
    "network.gat_head_dim=4",
    "--set",
    "network.head_hidden=[8]",
    "--no-progress",
]


def tiny(total_steps: int) -> list[str]:
    """:data:`TINY_ARGS` with a budget of ``total_steps`` env-steps."""
    return ["--total-steps", str(total_steps), *TINY_ARGS]
