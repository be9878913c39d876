"""Pieces shared by the baseline algorithms: validation, lattice indexing, the
synchronised episode rollout, epsilon-greedy selection and the batched TD update.

Every baseline trains (or just runs) in *synchronised episodes*: one training
iteration resets ``B`` envs and plays one whole episode of ``T`` slots in each,
inside one ``lax.scan`` over ``jax.vmap(env.step_env)``. Because all ``B``
episodes start and end together there is no auto-reset inside the scan (the
same semantics as ``env.step`` with its auto-reset, at the cost of one reset per
iteration), and the observation, which tabular learners do not use, is dead
code that XLA removes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.algorithms import SHARED_METRICS
from jaxmec.errors import ConfigError

Array = jax.Array

#: Metrics every baseline reports per iteration (the meaning of ``jaxmec.ppo.METRIC_NAMES``' first six).
BASE_METRICS: tuple[str, ...] = SHARED_METRICS

#: Extra metric of every baseline rollout: share of UAV-slots whose lattice cell changed.
ROLLOUT_EXTRA: tuple[str, ...] = ("move_rate",)

#: ``info`` scalars averaged over the rollout (slots and envs).
INFO_METRICS: tuple[str, ...] = ("mean_mos", "offloading_rate", "uavs_offloading", "outage_share")

BATCH_RULES: tuple[str, ...] = ("mean", "visits")


# ----------------------------------------------------------------------------- validation
def check_int(name: str, value: Any, lo: int, hi: int | None = None) -> None:
    """ConfigError naming ``name`` unless ``value`` is an int in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"{name}: expected an integer, got {value!r} ({type(value).__name__})")
    if value < lo or (hi is not None and value > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ConfigError(f"{name}: expected an integer {rng}, got {value}")


def check_float(name: str, value: Any, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False) -> None:
    """ConfigError naming ``name`` unless ``value`` is a finite number in the range."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ConfigError(f"{name}: expected a number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{name}: expected a finite number, got {value}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(f"{name}: expected a number {'>' if lo_open else '>='} {lo}, got {value}")
    if hi is not None and v > hi:
        raise ConfigError(f"{name}: expected a number <= {hi}, got {value}")


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    """ConfigError naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{name}: expected one of {', '.join(choices)}; got {value!r}")


def check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: expected a bool, got {value!r}")


# ----------------------------------------------------------------------------- lattice
def num_states(env: Any) -> int:
    """``S = G_x * G_y * G_h``: the lattice points, the tabular state space of one UAV."""
    gx, gy = env.config.lattice_xy
    return gx * gy * env.config.num_altitudes


def cell_to_state(cell: Array, lattice: tuple[int, int, int]) -> Array:
    """Lattice cells ``[..., 3]`` (ix, iy, ih) -> flat state index ``[...]`` int32, ``(ix * G_y + iy) * G_h + ih``."""
    _, gy, gh = lattice
    cell = jnp.asarray(cell, jnp.int32)
    return (cell[..., 0] * gy + cell[..., 1]) * gh + cell[..., 2]


def state_to_cell(s: Array, lattice: tuple[int, int, int]) -> Array:
    """Inverse of :func:`cell_to_state`: ``[...]`` -> ``[..., 3]`` int32."""
    _, gy, gh = lattice
    s = jnp.asarray(s, jnp.int32)
    return jnp.stack([s // (gy * gh), (s // gh) % gy, s % gh], axis=-1)


def lattice_of(env: Any) -> tuple[int, int, int]:
    gx, gy = env.config.lattice_xy
    return gx, gy, env.config.num_altitudes


def all_cells(lattice: tuple[int, int, int]) -> np.ndarray:
    """``[G_x * G_y * G_h, 3]`` int32, every lattice point, in state-index order."""
    gx, gy, gh = lattice
    g = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), np.arange(gh), indexing="ij"), -1)
    return g.reshape(-1, 3).astype(np.int32)


def cell_from_positions(positions_m: Array, area: Array, altitudes: Array, lattice: tuple[int, int, int]) -> Array:
    """Decode lattice cells ``[..., 3]`` from UAV positions ``[..., 3]`` (m), e.g. ``obs.uav_positions_m``.

    Positions are lattice-cell centres and exact altitude levels, so this
    inverts ``env._lattice_xyz`` (nearest level for the height).
    """
    gx, gy, gh = lattice
    ix = jnp.clip(jnp.floor(positions_m[..., 0] / area[0] * gx), 0, gx - 1).astype(jnp.int32)
    iy = jnp.clip(jnp.floor(positions_m[..., 1] / area[1] * gy), 0, gy - 1).astype(jnp.int32)
    dh = jnp.abs(positions_m[..., 2:3] - altitudes)  # [..., G_h]
    # Nearest level without argmax: the first level attaining the minimum distance.
    lvl = jnp.where(dh == dh.min(-1, keepdims=True), jnp.arange(gh), gh).min(-1).astype(jnp.int32)
    return jnp.stack([ix, iy, lvl], axis=-1)


# ----------------------------------------------------------------------------- selection
def first_max_index(x: Array, valid: Array) -> Array:
    """Index of the first maximum of ``x`` over the last axis among ``valid`` entries (max + equality)."""
    xm = jnp.where(valid, x, -jnp.inf)
    best = xm.max(-1, keepdims=True)
    idx = jax.lax.broadcasted_iota(jnp.int32, x.shape, x.ndim - 1)
    return jnp.where(valid & (xm == best), idx, x.shape[-1]).min(-1).astype(jnp.int32)


def random_legal(key: Array, mask: Array) -> Array:
    """Uniform random legal action ``[...]`` int32 for a mask ``[..., A]`` (stay is always legal)."""
    u = jax.random.uniform(key, mask.shape)
    return first_max_index(u, mask)


def epsilon_greedy(
    key: Array, values: Array, mask: Array, epsilon: Array | float, deterministic: bool = False
) -> Array:
    """Epsilon-greedy over legal actions.

    Args:
      key: PRNG key.
      values: ``[..., A]`` action values.
      mask: ``[..., A]`` bool legal actions.
      epsilon: exploration probability (uniform over legal actions).
      deterministic: greedy, ties to the lowest action index (``stay`` first), no exploration.

    Returns:
      ``[...]`` int32 actions. In training (``deterministic=False``) greedy ties are broken
      uniformly at random, so that an all-zero fresh table explores instead of staying.
    """
    if deterministic:
        return first_max_index(values, mask)
    # One uniform draw serves the tie-break and the random action (only one of them is used per
    # agent, chosen by an independent coin), halving the random bits: RNG is a large share of a slot.
    k_u, k_eps = jax.random.split(key)
    u = jax.random.uniform(k_u, values.shape)
    vm = jnp.where(mask, values, -jnp.inf)
    is_best = mask & (vm == vm.max(-1, keepdims=True))
    greedy = first_max_index(u, is_best)
    rand = first_max_index(u, mask)
    explore = jax.random.uniform(k_eps, values.shape[:-1]) < epsilon
    return jnp.where(explore, rand, greedy)


def linear_epsilon(it: Array, eps0: float, eps1: float, decay_iters: int) -> Array:
    """Epsilon at iteration ``it``: linear from ``eps0`` to ``eps1`` over ``decay_iters`` (constant if 0)."""
    if decay_iters <= 0:
        return jnp.asarray(eps0, jnp.float32)
    frac = jnp.clip(it.astype(jnp.float32) / decay_iters, 0.0, 1.0)
    return jnp.asarray(eps0 + (eps1 - eps0) * frac, jnp.float32)


# ----------------------------------------------------------------------------- batched TD
def batched_td_step(table: Array, idx: Array, td: Array, lr: float, rule: str, scale: float = 1.0) -> Array:
    """Combine the TD errors of a batch into one tabular update.

    Each entry ``e`` of the flattened ``table`` visited ``n_e > 0`` times in the
    batch (indices ``idx``) moves by ``step(n_e) * scale * mean(td over those visits)``:

    * ``rule="mean"``: ``step = lr``. One averaged update per visited entry and
      slot: a step of ``lr`` on the batch estimate of the *expected* TD error,
      so ``lr`` keeps its per-visit meaning (the paper's sequential update) and
      does not depend on ``B`` or on how many envs happened to visit the entry.
    * ``rule="visits"``: ``step = 1 - (1 - lr)^n_e``, what ``n_e`` sequential
      ``lr`` steps towards one fixed target would give (faster when many envs
      visit an entry; never overshoots since the step stays below 1).

    Args:
      table: any-shaped float32 table.
      idx: ``[K]`` int32 flat indices into ``table``.
      td: ``[K]`` float32 TD errors.
      lr: learning rate.
      rule: ``mean`` or ``visits``.
      scale: extra factor on the step (the pairwise factorisation uses ``1 / (N - 1)``).

    Returns:
      the updated table (same shape).
    """
    flat = table.reshape(-1)
    size = flat.shape[0]
    s = jax.ops.segment_sum(td, idx, num_segments=size)
    n = jax.ops.segment_sum(jnp.ones_like(td), idx, num_segments=size)
    mean = s / jnp.maximum(n, 1.0)
    if rule == "mean":
        step = jnp.where(n > 0, lr, 0.0)
    else:
        step = 1.0 - jnp.exp(n * math.log1p(-lr)) if lr < 1.0 else (n > 0).astype(jnp.float32)
    return (flat + step * scale * mean).reshape(table.shape)


# ----------------------------------------------------------------------------- rollout
Policy = Callable[[Any, Any, Array], Array]  # (carry, env_state [B], key) -> actions [B, N]
Learn = Callable[[Any, Any, Array, Array, Any, dict[str, Array]], tuple[Any, dict[str, Array]]]


def episode_rollout(
    env: Any,
    env_params: Any,
    num_envs: int,
    key: Array,
    carry: Any,
    policy: Policy,
    learn: Learn | None = None,
) -> tuple[Any, dict[str, Array]]:
    """Reset ``B`` envs and play one synchronised episode (``T`` slots) in each.

    Args:
      env: the :class:`~jaxmec.env.UAVMecEnv`.
      env_params: its params.
      num_envs: ``B``.
      key: PRNG key (resets, actions, env noise).
      carry: the learner's state, threaded through ``policy`` and ``learn``.
      policy: ``(carry, env_state [B], key) -> actions [B, N]`` int32.
      learn: optional ``(carry, env_state [B], actions [B, N], reward [B], next_env_state [B], info)
        -> (carry, aux scalars)``, called after every slot.

    Returns:
      ``(carry, metrics)``: scalars ``episode_return`` (mean over the B episodes), ``episodes_finished``
      (= B), the :data:`INFO_METRICS` averaged over slots and envs, ``move_rate`` (share of UAV-slots
      whose cell changed) and the ``learn`` aux scalars averaged over slots.
    """
    k_reset, k_loop = jax.random.split(key)
    _, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), env_params)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))

    def body(c: tuple, k: Array) -> tuple[tuple, dict[str, Array]]:
        carry, es, ep_ret = c
        k_act, k_env = jax.random.split(k)
        actions = policy(carry, es, k_act)
        _, es2, reward, _, _, info = step(jax.random.split(k_env, num_envs), es, actions, env_params)
        out = {m: jnp.mean(info[m]) for m in INFO_METRICS}
        out["move_rate"] = jnp.mean((es2.uav_cell != es.uav_cell).any(-1).astype(jnp.float32))
        if learn is not None:
            carry, aux = learn(carry, es, actions, reward, es2, info)
            out.update(aux)
        return (carry, es2, ep_ret + reward), out

    (carry, _, ep_ret), per_slot = jax.lax.scan(
        body, (carry, env_state, jnp.zeros((num_envs,), jnp.float32)),
        jax.random.split(k_loop, env.config.episode_slots),
    )
    metrics = {
        "episode_return": jnp.mean(ep_ret),
        "episodes_finished": jnp.asarray(num_envs, jnp.float32),
        **{k: jnp.mean(v) for k, v in per_slot.items()},
    }
    return carry, metrics


def iterations_for(total_episodes: int, num_envs: int) -> int:
    """Iterations (one synchronised episode in each of ``B`` envs) for ``total_episodes`` of experience."""
    return max(1, -(-int(total_episodes) // int(num_envs)))


class EpsilonGreedySchedule:
    """Mixin of the tabular learners' configs: run length and the epsilon schedule.

    Expects the fields ``total_episodes``, ``num_envs``, ``epsilon``,
    ``epsilon_final`` (or ``None``) and ``epsilon_decay_iters``.
    """

    def check_tabular_fields(self) -> None:
        """Validate the fields every tabular learner has (ConfigError naming the field)."""
        check_int("num_envs", self.num_envs, 1, 1 << 20)
        check_float("lr", self.lr, 0.0, 1.0, lo_open=True)
        check_float("gamma", self.gamma, 0.0, 1.0)
        if self.gamma >= 1.0:
            raise ConfigError(f"gamma: expected a discount in [0, 1), got {self.gamma}")
        check_float("epsilon", self.epsilon, 0.0, 1.0)
        if self.epsilon_final is not None:
            check_float("epsilon_final", self.epsilon_final, 0.0, 1.0)
        check_int("epsilon_decay_iters", self.epsilon_decay_iters, 0)

    def num_iterations(self) -> int:
        """Iterations giving ``total_episodes`` episodes of experience: ``ceil(total_episodes / num_envs)``."""
        return iterations_for(self.total_episodes, self.num_envs)  # type: ignore[attr-defined]

    def epsilon_at(self, it: Array) -> Array:
        """Epsilon at iteration ``it``: linear from ``epsilon`` to ``epsilon_final``."""
        eps0 = self.epsilon  # type: ignore[attr-defined]
        eps1 = eps0 if self.epsilon_final is None else self.epsilon_final  # type: ignore[attr-defined]
        return linear_epsilon(it, eps0, eps1, self.epsilon_decay_iters)  # type: ignore[attr-defined]
