"""Memory estimate of a training configuration, and the up-front refusal of one that cannot fit.

``jaxmec train`` (and ``sweep``) call :func:`estimate_memory` and :func:`check_memory` before
anything is compiled or written: a configuration whose estimate exceeds the limit
(``--memory-limit``, ``$JAXMEC_MEMORY_LIMIT``, else the available memory) is refused with the
estimate and the limit, instead of dying inside XLA (docs/reliability.md).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxmec.agents.base import Algorithm
from jaxmec.errors import ConfigError
from jaxmec.experiment.config import TrainConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams

#: Environment variable overriding the memory limit (bytes, ``512M``, ``8G``... or ``none``).
MEMORY_LIMIT_ENV: str = "JAXMEC_MEMORY_LIMIT"

_SIZE_RE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:e[+-]?[0-9]+)?)\s*([kmgtp]?)(i?b)?\s*$", re.IGNORECASE)


def parse_bytes(text: str, what: str = "--memory-limit") -> int | None:
    """``"123"``, ``"512M"``, ``"8G"``, ``"1.5TiB"`` (powers of 1024) -> bytes; ``none``/``off`` -> None."""
    t = str(text).strip()
    if t.lower() in ("none", "off", "unlimited"):
        return None
    m = _SIZE_RE.match(t)
    if not m:
        raise ConfigError(
            f"{what}: expected a size in bytes with an optional K/M/G/T suffix (e.g. 8G) or 'none', got {text!r}"
        )
    value = float(m.group(1)) * 1024 ** "_KMGTP".index((m.group(2) or "_").upper())
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{what}: expected a positive size, got {text!r}")
    return int(value)


def _mem_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def memory_limit(limit: str | int | None = None) -> tuple[int | None, str]:
    """``(bytes or None, where it came from)``: the memory a run may use.

    Precedence: ``limit`` (the ``--memory-limit`` flag) > ``$JAXMEC_MEMORY_LIMIT`` >
    the accelerator's free memory (non-CPU JAX backend) > ``MemAvailable`` of
    ``/proc/meminfo``. ``None`` bytes: no check (``none``, or nothing known).
    """
    if limit is not None:
        return (limit if isinstance(limit, int) else parse_bytes(limit)), "--memory-limit"
    env = os.environ.get(MEMORY_LIMIT_ENV)
    if env:
        return parse_bytes(env, f"${MEMORY_LIMIT_ENV}"), f"${MEMORY_LIMIT_ENV}"
    if jax.default_backend() != "cpu":
        try:
            st = jax.devices()[0].memory_stats() or {}
            if "bytes_limit" in st:
                free = int(st["bytes_limit"]) - int(st.get("bytes_in_use", 0))
                return free, f"free memory of {jax.devices()[0].device_kind}"
        except Exception:  # noqa: BLE001 - no stats on this backend: fall back to host memory
            pass
    return _mem_available(), "MemAvailable in /proc/meminfo"


def _nbytes(tree: Any) -> int:
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def _network_floats_per_agent(cfg: TrainConfig, n_agents: int, n_actions: int, obs1: Any) -> int:
    """Activations of one agent's forward pass (floats), from the NetworkConfig."""
    net = cfg.network
    floats = net.local_features + net.global_features + net.embed_dim
    floats += 2 * net.gat_heads * net.gat_head_dim + net.gat_heads * n_agents  # GAT values + scores
    floats += 2 * sum(net.head_hidden) + n_actions + 1 + net.embed_dim  # heads (+ central critic)
    if net.encoder == "conv":
        for shape, chans, stride in (
            (getattr(obs1, "local", None), net.local_channels, net.local_stride),
            (getattr(obs1, "global_map", None), net.global_channels, 1),
        ):
            if shape is None:
                continue
            h, w = int(shape.shape[-3]), int(shape.shape[-2])
            for c in chans:
                h, w = max(1, (h - 3) // stride + 1), max(1, (w - 3) // stride + 1)
                floats += c * h * w
    return int(floats)


def estimate_memory(
    cfg: TrainConfig, env: UAVMecEnv, env_params: EnvParams, algo: Algorithm, abstract_state: Any
) -> dict[str, int]:
    """Bytes a run needs at its peak, by part (``total`` = their sum); see docs/reliability.md.

    * ``state``: the training state of all seeds, exact (``jax.eval_shape`` of the init:
      parameters, Adam moments, env states, observations, keys).
    * ``rollout``: ``seeds x num_steps x num_envs x (2 x obs_bytes + N x 8 x 4)``: the
      observations of every slot (and the final observations kept for truncation
      bootstrapping) plus 8 float32 per agent (action, log-prob, value, reward, done,
      advantage, target, mask).
    * ``activations``: ``seeds x (num_envs x num_steps / num_minibatches) x N x 3 x 4 x
      (obs_floats_per_agent + hidden_floats_per_agent)``: one minibatch's forward
      activations, their gradients and the input, float32.
    * ``gradients``: ``seeds x parameters x 4`` bytes.
    * ``env_params``: the trace bank and constants on the device (once).
    """
    seeds, envs, steps = cfg.num_seeds, cfg.ppo.num_envs, cfg.ppo.num_steps
    obs1, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), env_params)
    obs_bytes = _nbytes(obs1)
    n = int(env.num_agents)
    obs_floats_agent = -(-obs_bytes // (4 * n))
    hidden = _network_floats_per_agent(cfg, n, int(env.num_actions), obs1)
    mb = max(1, envs * steps // max(1, cfg.ppo.num_minibatches))
    params = int(algo.describe.get("parameters", 0) or 0)
    parts = {
        "state": _nbytes(abstract_state),
        "rollout": seeds * steps * envs * (2 * obs_bytes + n * 8 * 4),
        "activations": seeds * mb * n * 3 * 4 * (obs_floats_agent + hidden),
        "gradients": seeds * params * 4,
        "env_params": _nbytes(env_params),
    }
    parts["total"] = sum(parts.values())
    return parts


def _fmt_bytes(b: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(b) < 1024 or unit == "PiB":
            return f"{b:.0f} {unit}" if unit == "B" else f"{b:.1f} {unit}"
        b /= 1024
    return f"{b:.1f} PiB"  # pragma: no cover


def check_memory(estimate: dict[str, int], limit: str | int | None = None) -> None:
    """Raise ConfigError naming the estimate and the limit if the run does not fit."""
    lim, source = memory_limit(limit)
    if lim is None or estimate["total"] <= lim:
        return
    parts = ", ".join(f"{k} {_fmt_bytes(v)}" for k, v in estimate.items() if k != "total")
    raise ConfigError(
        f"memory: this run needs an estimated {_fmt_bytes(estimate['total'])} "
        f"({estimate['total']} bytes: {parts}) but the limit is {_fmt_bytes(lim)} ({lim} bytes, "
        f"{source}); reduce --envs, --seeds, ppo.num_steps or the network, raise "
        f"ppo.num_minibatches, or set --memory-limit / ${MEMORY_LIMIT_ENV} (see docs/reliability.md)"
    )
