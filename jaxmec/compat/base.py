"""What every adapter of `jaxmec.compat` shares: building the native env from a scenario and keyword arguments,
and the flat per-agent observation.

Each adapter (`jaxmec.compat.jaxmarl`, `jaxmec.compat.pettingzoo`, `jaxmec.compat.torchrl`) puts the same jitted
`UAVMecEnv` behind another library's interface; this module holds the parts that do not depend on that library,
so that it imports without any optional extra.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import PHYSICAL_NAMES, EnvParams
from jaxmec.sim.types import VECTOR_FEATURES, Observation
from jaxmec.traces.scenarios import load_scenario, split_trace
from jaxmec.traces.schema import TraceBank

TRACE_SPLITS: tuple[str, ...] = ("train", "held-out", "all")
"""``trace_seeds`` choices of the adapters' ``make``: the trainer's training seeds, its held-out seeds, or all."""
CONFIG_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(EnvConfig))
"""EnvConfig field names (keyword arguments of the adapters' ``make`` that set the static configuration)."""


def native_env(
    scenario: str | TraceBank,
    trace_seeds: str,
    held_out: int,
    env_kwargs: dict[str, Any],
    where: str,
) -> tuple[UAVMecEnv, EnvParams, str]:
    """The native env, its params and the scenario's name, from an adapter's ``make`` arguments.

    Args:
      scenario: a shipped trace name (``grid10``, ``berlin``), a bank ``.npz`` path, ``synthetic[:SEED]``,
        or a `TraceBank`.
      trace_seeds: one of `TRACE_SPLITS`.
      held_out: how many trace seeds the split holds out (the trainer's default: ``DEFAULT_HELD_OUT_SEEDS``).
      env_kwargs: `EnvConfig` fields and `PhysicalParams` fields.
      where: the calling function, named in errors (``"jaxmec.compat.pettingzoo.make"``).

    Raises:
      ConfigError: an unknown keyword, a bad value (naming the field) or a bad ``trace_seeds`` / ``held_out``.
      TraceError: a missing or malformed trace bank.
    """
    if trace_seeds not in TRACE_SPLITS:
        raise ConfigError(f"trace_seeds: expected one of {', '.join(TRACE_SPLITS)}, got {trace_seeds!r}")
    if not isinstance(held_out, int) or isinstance(held_out, bool) or held_out < 0:
        raise ConfigError(f"held_out: expected a non-negative integer, got {held_out!r}")
    unknown = sorted(set(env_kwargs) - set(CONFIG_NAMES) - set(PHYSICAL_NAMES))
    if unknown:
        raise ConfigError(
            f"{where}: unknown keyword(s) {', '.join(unknown)}; expected EnvConfig fields "
            f"({', '.join(CONFIG_NAMES)}) or PhysicalParams fields ({', '.join(PHYSICAL_NAMES)})"
        )
    config = EnvConfig(**{k: v for k, v in env_kwargs.items() if k in CONFIG_NAMES})
    physical = {k: v for k, v in env_kwargs.items() if k in PHYSICAL_NAMES and k not in CONFIG_NAMES}
    bank = scenario if isinstance(scenario, TraceBank) else load_scenario(str(scenario))
    train_bank, eval_bank = split_trace(bank, held_out)
    bank = {"train": train_bank, "held-out": eval_bank, "all": bank}[trace_seeds]
    env = UAVMecEnv(config, bank)
    params = env.default_params(**physical)
    if config.deployment in ("fixed", "qlearning"):
        env.check_params(params)
    name = scenario if isinstance(scenario, str) else "custom"
    return env, jax.device_put(params), name


def observation_size(config: EnvConfig) -> int:
    """``D = L*L*4 + G*G*4 + 6``, the length of a flat observation (`flat_observation`)."""
    return int(4 * config.window_size**2 + 4 * config.global_size**2 + len(VECTOR_FEATURES))


def flat_observation(obs: Observation) -> jax.Array:
    """``[..., N, D]`` float32: each agent's local window, global map and vector features, flattened, concatenated."""
    n = obs.vector.shape[-2]
    parts = [
        obs.local.reshape(obs.local.shape[:-4] + (n, -1)),
        obs.global_map.reshape(obs.global_map.shape[:-4] + (n, -1)),
        obs.vector,
    ]
    return jnp.concatenate([p.astype(jnp.float32) for p in parts], axis=-1)


def split_observation(flat: Any, config: EnvConfig) -> tuple[Any, Any, Any]:
    """``(local [..., L, L, 4], global_map [..., G, G, 4], vector [..., 6])`` of flat observations ``[..., D]``."""
    local_shape = (config.window_size, config.window_size, 4)
    global_shape = (config.global_size, config.global_size, 4)
    nl, ng = int(np.prod(local_shape)), int(np.prod(global_shape))
    lead = flat.shape[:-1]
    return (
        flat[..., :nl].reshape(lead + local_shape),
        flat[..., nl : nl + ng].reshape(lead + global_shape),
        flat[..., nl + ng :],
    )
