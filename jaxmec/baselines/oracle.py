"""The greedy-sequential oracle, the BS-only floor, and the "share of oracle gain" headline metric.

**Oracle** (beyond the paper; an upper reference, not a policy a UAV could fly): every
slot, the UAVs are placed one after another, each at the lattice point that maximises the
slot's total MOS given the current vehicles and the UAVs placed before it, ignoring the
one-step movement limit. Placing UAV ``k``, the not-yet-placed UAVs ``k+1..N-1`` are put at
the same candidate point: exact duplicates never win a vehicle (max-SNR ties go to the lowest
AP index), so they have no effect and ``env.evaluate`` keeps its ``N`` UAVs. Candidates: all
``G_x G_y`` horizontal cells at the deployment altitude when the action set is ``planar9``
(the altitude the movers are stuck at), all ``G_x G_y G_h`` lattice points otherwise
(``all_altitudes`` overrides). Ties go to the lowest candidate index.

**BS only**: the same slots with no UAV serving, implemented as the env params with a
coverage radius of -1 m (no vehicle is ever within it; everything else unchanged).

**Share of oracle gain** of a method with mean MOS ``m``::

    share = (m - m_bs_only) / (m_oracle - m_bs_only)

0 = no better than the BS alone, 1 = as good as the greedy oracle (it can exceed 1 slightly:
the sequential oracle is not the joint optimum). All are computed over the *same* evaluation
episodes (trace seed, start frame and initial deployment drawn from the same keys).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.baselines import common
from jaxmec.baselines.common import Array

#: Per-slot metrics the rollouts report.
ROLLOUT_METRICS: tuple[str, ...] = ("mean_mos", "total_mos", "offloading_rate", "uavs_offloading", "outage_share")


def candidate_cells(env: Any, params: Any, all_altitudes: bool | None = None) -> Array:
    """``[P, 3]`` int32 lattice points the oracle chooses from (see the module docstring)."""
    lattice = common.lattice_of(env)
    if all_altitudes is None:
        all_altitudes = env.config.action_set != "planar9"
    if all_altitudes:
        return jnp.asarray(common.all_cells(lattice))
    gx, gy, _ = lattice
    xy = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij"), -1).reshape(-1, 2)
    level = env._initial_level(params)
    return jnp.concatenate([jnp.asarray(xy, jnp.int32), jnp.full((gx * gy, 1), level, jnp.int32)], -1)


def oracle_cells(
    env: Any, key: Array, seed: Array, frame: Array, params: Any, all_altitudes: bool | None = None
) -> Array:
    """Greedy-sequential oracle placement ``[N, 3]`` int32 for trace ``seed`` and ``frame``.

    Cost: ``N * P`` slot evaluations (``P`` candidates), vmapped over the candidates.
    """
    cand = candidate_cells(env, params, all_altitudes)  # [P, 3]
    n = env.num_agents
    agent = jnp.arange(n)

    def place(cells: Array, k: Array) -> tuple[Array, Array]:
        def score(c: Array) -> Array:
            cc = jnp.where((agent < k)[:, None], cells, c[None, :])
            return env.evaluate(key, cc, seed, frame, params).metrics["total_mos"]

        scores = jax.vmap(score)(cand)  # [P]
        best = common.first_max_index(scores, jnp.ones(scores.shape, bool))
        return cells.at[k].set(cand[best]), scores[best]

    cells, _ = jax.lax.scan(place, jnp.zeros((n, 3), jnp.int32), jnp.arange(n))
    return cells


def bs_only_params(params: Any) -> Any:
    """The params with no UAV serving (coverage radius -1 m); association/rates otherwise unchanged."""
    return params.replace(coverage_radius_m=jnp.asarray(-1.0, jnp.float32))


def _frames(env: Any, start_frame: Array, num_slots: int | None) -> Array:
    t = env.config.episode_slots if num_slots is None else num_slots
    return start_frame + 1 + jnp.arange(t)


def oracle_rollout(
    env: Any, params: Any, key: Array, seed: Array, start_frame: Array, num_slots: int | None = None,
    all_altitudes: bool | None = None,
) -> dict[str, Array]:
    """Oracle metrics per slot of an episode (slots ``1..T`` at frames ``start_frame + t``): dict of ``[T]``."""

    def slot(frame: Array) -> dict[str, Array]:
        cells = oracle_cells(env, key, seed, frame, params, all_altitudes)
        m = env.evaluate(key, cells, seed, frame, params).metrics
        return {k: m[k] for k in ROLLOUT_METRICS}

    return jax.lax.map(slot, _frames(env, start_frame, num_slots))


def bs_only_rollout(
    env: Any, params: Any, key: Array, seed: Array, start_frame: Array, num_slots: int | None = None
) -> dict[str, Array]:
    """BS-only metrics per slot of the same episode: dict of ``[T]``."""
    p0 = bs_only_params(params)
    cells = jnp.zeros((env.num_agents, 3), jnp.int32)

    def slot(frame: Array) -> dict[str, Array]:
        m = env.evaluate(key, cells, seed, frame, p0).metrics
        return {k: m[k] for k in ROLLOUT_METRICS}

    return jax.lax.map(slot, _frames(env, start_frame, num_slots))


def policy_rollout(
    env: Any, params: Any, act: Callable[..., Array], policy_state: Any, key: Array, num_envs: int,
    deterministic: bool = True,
) -> dict[str, Array]:
    """Evaluate ``act(policy_state, obs, env_state, key, deterministic)`` on ``num_envs`` episodes.

    Episode ``b`` starts from ``env.reset(split(key, num_envs)[b])``, the same episodes as
    :func:`reference_rollouts` with the same key. Returns a dict of ``[T, B]`` per-slot metrics.
    """
    k_reset, k_run = jax.random.split(key)
    obs, es = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    act_b = jax.vmap(lambda o, s, k: act(policy_state, o, s, k, deterministic))

    def body(c: tuple, k: Array) -> tuple[tuple, dict[str, Array]]:
        obs, es = c
        k_act, k_env = jax.random.split(k)
        a = act_b(obs, es, jax.random.split(k_act, num_envs))
        obs, es, _, _, _, info = step(jax.random.split(k_env, num_envs), es, a, params)
        return (obs, es), {m: info[m] for m in ROLLOUT_METRICS}

    _, out = jax.lax.scan(body, (obs, es), jax.random.split(k_run, env.config.episode_slots))
    return out


def reference_rollouts(
    env: Any, params: Any, key: Array, num_envs: int, all_altitudes: bool | None = None
) -> tuple[dict[str, Array], dict[str, Array]]:
    """``(oracle, bs_only)`` per-slot metrics ``[T, B]`` on the episodes of :func:`policy_rollout` (same key)."""
    k_reset, _ = jax.random.split(key)
    _, es = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)
    k_eval = jax.random.PRNGKey(0)
    orc = jax.vmap(lambda s, f: oracle_rollout(env, params, k_eval, s, f, None, all_altitudes))(
        es.trace_seed, es.start_frame)
    bso = jax.vmap(lambda s, f: bs_only_rollout(env, params, k_eval, s, f))(es.trace_seed, es.start_frame)
    to_tb = lambda d: {k: jnp.swapaxes(v, 0, 1) for k, v in d.items()}  # [B, T] -> [T, B]
    return to_tb(orc), to_tb(bso)


def share_of_oracle_gain(mos: Array | float, bs_only: Array | float, oracle: Array | float) -> Array:
    """``(mos - bs_only) / (oracle - bs_only)``: a method's MOS gain over BS-only as a share of the oracle's."""
    mos, bs_only, oracle = (jnp.asarray(x, jnp.float32) for x in (mos, bs_only, oracle))
    return (mos - bs_only) / (oracle - bs_only)


def summarise(per_slot: dict[str, Array]) -> dict[str, float]:
    """Means over slots and episodes of per-slot ``[T, B]`` metrics (floats)."""
    return {k: float(jnp.mean(v)) for k, v in per_slot.items()}


def evaluate_methods(
    env: Any, params: Any, key: Array, methods: dict[str, tuple[Callable[..., Array], Any]], num_envs: int,
    all_altitudes: bool | None = None,
) -> dict[str, dict[str, float]]:
    """Evaluate several policies, the oracle and BS only on the same ``num_envs`` episodes.

    Args:
      methods: ``name -> (act, policy_state)`` (``act`` as returned by a ``make_act``; deterministic).

    Returns:
      ``name -> {mean_mos, total_mos, offloading_rate, uavs_offloading, outage_share, share_of_oracle_gain}``
      for every method plus ``oracle`` and ``bs-only``.
    """
    orc, bso = jax.jit(lambda k: reference_rollouts(env, params, k, num_envs, all_altitudes))(key)
    out = {"oracle": summarise(orc), "bs-only": summarise(bso)}
    for name, (act, st) in methods.items():
        roll = jax.jit(lambda k, st, act=act: policy_rollout(env, params, act, st, k, num_envs))(key, st)
        out[name] = summarise(roll)
    b, o = out["bs-only"]["mean_mos"], out["oracle"]["mean_mos"]
    for v in out.values():
        v["share_of_oracle_gain"] = float(share_of_oracle_gain(v["mean_mos"], b, o))
    return out
