"""Rewards (docs/model.md, MDP): the paper's sign-of-change reward, mean MOS, persistent monitoring.

* ``paper`` (Eq. 12): ``reward_up`` if the total MOS rose from the last slot by more than a
  relative tolerance, ``reward_down`` if it fell, ``reward_flat`` otherwise;
* ``mos``: the mean MOS over present vehicles (dense);
* ``monitoring`` (section IV-D): every raster cell's penalty grows by ``beta`` per slot while
  no active UAV covers it (capped at ``R_max``, reset when covered); reward = minus the mean
  penalty, optionally weighted by vehicle density.

With ``EnvConfig.credit = "difference"`` every agent gets its *difference reward* (Wolpert & Tumer;
Tumer & Agogino's multi-rover coverage): the team reward minus the team reward recomputed with UAV
``i`` removed, its vehicles falling back to their next-best access point
(:func:`jaxmec.sim.physics.total_mos_without_each_uav`); a UAV that adds nothing (e.g. stacked on
another, which wins every tie) earns exactly 0. The reward then has an agent axis ``[N]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxmec.sim import channel, physics
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.observation import raster_cells
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import SlotResult

Array = jax.Array


def paper_reward(total_mos: Array, prev_total_mos: Array, params: EnvParams) -> Array:
    """The paper's Eq. (12) from this slot's and the previous slot's total MOS."""
    tol = params.reward_tolerance * jnp.maximum(jnp.abs(prev_total_mos), 1.0)
    diff = total_mos - prev_total_mos
    return jnp.where(diff > tol, params.reward_up, jnp.where(diff < -tol, params.reward_down, params.reward_flat))


def raster_cell_centres_m(cfg: EnvConfig, params: EnvParams) -> Array:
    """``[R, R, 2]`` centres (m) of the observation raster's cells."""
    r = cfg.raster_size
    c = (jnp.arange(r, dtype=jnp.float32) + 0.5) / r
    cx, cy = jnp.meshgrid(c * params.trace.area[0], c * params.trace.area[1], indexing="ij")
    return jnp.stack([cx, cy], -1)


def _coverage(cfg: EnvConfig, res: SlotResult, params: EnvParams) -> Array:
    """``[N, R, R]`` bool: the raster cells each active UAV covers."""
    centres = raster_cell_centres_m(cfg, params)
    d = channel.horizontal_distance(
        centres[None, ..., 0] - res.uav_xyz[:, None, None, 0], centres[None, ..., 1] - res.uav_xyz[:, None, None, 1]
    )
    return (d <= params.coverage_radius_m) & res.active[:, None, None]


def _monitoring_weight(cfg: EnvConfig, res: SlotResult, params: EnvParams) -> Array | float:
    if not cfg.monitoring_density_weight:
        return 1.0
    r = cfg.raster_size
    vc = raster_cells(cfg, res.vehicle_xy, params)
    counts = jnp.zeros((r, r), jnp.float32).at[vc[:, 0], vc[:, 1]].add(res.present.astype(jnp.float32))
    return counts / jnp.maximum(counts.mean(), 1e-6)


def _monitoring_step(covered: Array, penalty: Array, weight: Array | float, params: EnvParams) -> tuple[Array, Array]:
    new = jnp.where(covered, 0.0, jnp.minimum(penalty + params.monitoring_beta, params.monitoring_r_max))
    return new, -(new * weight).mean()


def monitoring_update(cfg: EnvConfig, penalty: Array, res: SlotResult, params: EnvParams) -> tuple[Array, Array]:
    """``(new penalty [R, R], reward)`` of the persistent-monitoring variant."""
    return _monitoring_step(_coverage(cfg, res, params).any(0), penalty, _monitoring_weight(cfg, res, params), params)


def slot_reward(
    cfg: EnvConfig, res: SlotResult, prev_total_mos: Array, penalty: Array, params: EnvParams
) -> tuple[Array, Array]:
    """``(reward, new penalty)`` of the configured reward for a slot result."""
    if cfg.reward == "paper":
        return paper_reward(res.metrics["total_mos"], prev_total_mos, params), penalty
    if cfg.reward == "mos":
        return res.metrics["mean_mos"], penalty
    penalty, reward = monitoring_update(cfg, penalty, res, params)
    return reward, penalty


def difference_rewards(
    cfg: EnvConfig, res: SlotResult, team: Array, prev_total_mos: Array, penalty: Array, params: EnvParams
) -> Array:
    """``[N]`` difference rewards: ``team`` minus the team reward of the slot with UAV ``i`` removed.

    ``penalty`` is the monitoring penalty *before* this slot (``monitoring``); ``team`` the slot's
    team reward. ``mos``: ``(total_MOS - total_MOS_without_i) / present``; ``paper``: Eq. (12) of the
    slot minus Eq. (12) of the counterfactual total MOS (both against the previous slot's total);
    ``monitoring``: the penalty step recomputed without UAV ``i``'s coverage.
    """
    if cfg.reward == "monitoring":
        cov = _coverage(cfg, res, params)  # [N, R, R]
        others = jnp.logical_or.reduce(
            jnp.where(~jnp.eye(cfg.num_uavs, dtype=bool)[:, :, None, None], cov[None], False), axis=1
        )
        weight = _monitoring_weight(cfg, res, params)
        without = jax.vmap(lambda c: _monitoring_step(c, penalty, weight, params)[1])(others)
        return team - without
    total_without = physics.total_mos_without_each_uav(cfg, res, params)  # [N]
    if cfg.reward == "mos":
        n_present = jnp.maximum(res.present.astype(jnp.float32).sum(), 1.0)
        return (res.metrics["total_mos"] - total_without) / n_present
    return team - paper_reward(total_without, prev_total_mos, params)
