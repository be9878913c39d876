"""The sequential oracle, the BS-only floor, and the "share of oracle gain" headline metric.

**Oracle** (beyond the paper; an upper reference, not a policy a UAV could fly): every
slot, the UAVs are placed one after another, each at the lattice point that maximises the
slot's total MOS given the current vehicles and the UAVs placed before it, ignoring the
one-step movement limit. Placing UAV ``k``, the not-yet-placed UAVs ``k+1..N-1`` are put at
the same candidate point: exact duplicates never win a vehicle (max-SNR ties go to the lowest
AP index), so they have no effect and the slot physics keeps its ``N`` UAVs. Candidates: all
``G_x G_y`` horizontal cells at the deployment altitude when the action set is ``planar9``
(the altitude the movers are stuck at), all ``G_x G_y G_h`` lattice points otherwise
(``all_altitudes`` overrides); with ``frame="metric"``, only those on the map's own cells. Ties go to the
lowest candidate index.

The oracle is played through the one rollout (:func:`jaxmec.sim.rollout.episode_rollout` with
``place=True``): :func:`oracle_placement` is a batch policy that returns, for each env, the
oracle's cells for the frame about to be played (it peeks at the next frame: it is an oracle).

**BS only**: the same slots with no UAV serving: the ``static`` policy played with
:func:`bs_only_params`, the env params with a coverage radius of -1 m (no vehicle is ever
within it: coverage compares squared distances with the *signed* square,
:func:`~jaxmec.sim.params.coverage_radius_sq_m2`; everything else unchanged).

**Share of oracle gain** of a method with mean MOS ``m``::

    share = (m - m_bs_only) / (m_oracle - m_bs_only)

0 = no better than the BS alone, 1 = as good as the oracle (it can exceed 1 slightly:
the sequential oracle is not the joint optimum). All are computed over the *same* evaluation
episodes (trace seed, start frame and initial deployment drawn from the same keys).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.agents.reference import greedy_targets
from jaxmec.errors import ConfigError
from jaxmec.sim import channel, lattice, physics
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.params import EnvParams, map_view
from jaxmec.sim.rollout import BatchPolicy, Policy
from jaxmec.sim.types import EnvState, Observation

Array = jax.Array


def candidate_cells(cfg: EnvConfig, params: Any, all_altitudes: bool | None = None) -> Array:
    """``[P, 3]`` int32 lattice points the oracle chooses from (see the module docstring)."""
    if all_altitudes is None:
        all_altitudes = cfg.action_set != "planar9"
    if all_altitudes:
        return jnp.asarray(lattice.all_cells(cfg.lattice))
    gx, gy = cfg.lattice_xy
    xy = lattice.horizontal_cells(cfg.lattice_xy)
    level = lattice.initial_level(cfg, params)
    return jnp.concatenate([jnp.asarray(xy, jnp.int32), jnp.full((gx * gy, 1), level, jnp.int32)], -1)


def oracle_cells(
    cfg: EnvConfig,
    key: Array,
    seed: Array,
    frame: Array,
    params: Any,
    all_altitudes: bool | None = None,
    alive: Array | None = None,
) -> Array:
    """The sequential oracle's placement ``[N, 3]`` int32 for trace ``seed`` and ``frame``; with ``alive [N]``
    (`EnvState.alive`) the oracle of the flying UAVs (an absent UAV serves no one wherever it is placed).

    Cost: the ``P`` candidates' links to the ``M`` vehicles once (``P x M``), then ``N * P`` association, rate
    and MOS passes. Placing UAV ``k``, the not-yet-placed UAVs sit on the candidate and never win a vehicle
    (module docstring), so a candidate's association is its row against the running best of the BS and the
    UAVs placed before it (:func:`~jaxmec.sim.channel.associate_with_row`): the slot :func:`~jaxmec.sim.physics.
    simulate_slot` would give, in ``O(M)`` per candidate (``tests/test_oracle_and_references.py`` checks the
    cells against a whole-slot simulation per candidate).
    """
    cand = candidate_cells(cfg, params, all_altitudes)  # [P, 3]
    view = map_view(params, seed)
    n = cfg.num_uavs
    res = physics.simulate_slot(cfg, key, jnp.zeros((n, 3), jnp.int32), seed, frame, view, alive)  # BS row, vehicles
    present_f = res.present.astype(jnp.float32)
    every = jnp.ones(cand.shape[:1], bool)
    c_snr, c_ok = physics.eligible_uav_snr(
        cfg,
        lattice.cell_positions_m(cfg, cand, view),
        every,
        res.vehicle_xy[:, 0],
        res.vehicle_xy[:, 1],
        res.present,
        view,
    )
    c_val = channel.servable_snr(c_snr, c_ok, view.snr_threshold)  # [P, M], every UAV active
    on_map = lattice.on_map(cfg, cand[:, :2], view)  # metric: candidates beyond the map's edges never win
    bs_val = channel.servable_snr(res.snr[0], res.eligible[0], view.snr_threshold)
    none_best, none_idx = jnp.full_like(bs_val, -1.0), jnp.full(bs_val.shape, -1, jnp.int32)

    def place(carry: tuple[Array, Array, Array], k: Array) -> tuple[tuple[Array, Array, Array], None]:
        cells, lo_best, lo_idx = carry
        val = jnp.where(res.active[k], c_val, -1.0)  # an inactive UAV k serves no one (activation="shortage")
        idx, sel = channel.associate_with_row(lo_best, lo_idx, val, k + 1, none_best, none_idx)  # [P, M]

        def score(i: Array, s: Array) -> Array:
            mos = physics.serve_association(cfg, i, jnp.log1p(s), res.bs_gain, view)[1]
            return (mos * present_f).sum()

        scores = jax.vmap(score)(idx, sel)  # [P]
        best = lattice.first_max_index(scores, on_map)
        return (cells.at[k].set(cand[best]), *channel.join_below(lo_best, lo_idx, val[best], k + 1)), None

    lo0 = channel.join_below(none_best, none_idx, bs_val, 0)  # the BS
    (cells, _, _), _ = jax.lax.scan(place, (jnp.zeros((n, 3), jnp.int32), *lo0), jnp.arange(n))
    return cells


def oracle_placement(cfg: EnvConfig, params: Any, all_altitudes: bool | None = None) -> BatchPolicy:
    """A placement batch policy (``place=True`` rollouts): each env's oracle cells for its next frame."""
    k_eval = jax.random.PRNGKey(0)

    def act(_: Any, obs: Observation, env_state: EnvState, key: Array) -> tuple[Array, None]:
        frame = env_state.start_frame + env_state.t + 1
        if cfg.masks_agents:
            cells = jax.vmap(lambda s, f, a: oracle_cells(cfg, k_eval, s, f, params, all_altitudes, a))(
                env_state.trace_seed, frame, env_state.alive
            )
        else:
            cells = jax.vmap(lambda s, f: oracle_cells(cfg, k_eval, s, f, params, all_altitudes))(
                env_state.trace_seed, frame
            )
        return cells, None

    return act


def lookahead_actions(
    cfg: EnvConfig,
    key: Array,
    uav_cell: Array,
    seed: Array,
    frame: Array,
    params: Any,
    tie_target: Array,
    alive: Array | None = None,
) -> Array:
    """The lookahead planner's moves ``[N]`` int32 for UAVs at ``uav_cell [N, 3]`` into trace ``frame``
    (``alive [N]``: the flying UAVs, `EnvState.alive`; ``None``: all; an absent UAV serves no one).

    One pass of coordinate ascent on the slot's true total MOS under the movement limit: UAV ``k = 0..N-1``
    takes the legal move that maximises the total MOS of ``frame`` given the moves UAVs ``0..k-1`` chose and
    UAVs ``k+1..N-1`` staying where they are. Ties (e.g. a UAV whose every move reaches no vehicle) go to the
    move closest to ``tie_target [N, 2]`` (horizontal cells; the greedy heuristic's targets), then to the
    lowest action index.

    Cost: one :func:`~jaxmec.sim.physics.simulate_slot` plus, per UAV, the ``A`` candidate rows
    (:func:`~jaxmec.sim.physics.eligible_uav_snr`) and ``A`` rate / MOS passes over the ``M`` vehicles. The
    other access points enter a candidate's association only through the best of those below UAV ``k`` (the
    BS and the moves already chosen, kept as a running best) and of those above it (UAVs ``k+1..N-1`` where
    they are, :func:`~jaxmec.sim.channel.later_best_access` once per slot), so each candidate's association is
    ``O(M)`` (:func:`~jaxmec.sim.channel.associate_with_row`) rather than a pass over all ``N + 1`` rows.
    """
    params = map_view(params, seed)
    res = physics.simulate_slot(cfg, key, uav_cell, seed, frame, params, alive)
    deltas = lattice.action_deltas(cfg)  # [A, 3]
    legal = lattice.action_mask(cfg, uav_cell, params)  # [N, A]
    present_f = res.present.astype(jnp.float32)
    px, py = res.vehicle_xy[:, 0], res.vehicle_xy[:, 1]
    values = channel.servable_snr(res.snr, res.eligible, params.snr_threshold)  # [N+1, M]; -1: cannot serve
    hi_best, hi_idx = channel.later_best_access(values[1:], 1)  # [N, M]: UAVs k+1..N-1 for UAV k
    lo0 = channel.join_below(
        jnp.full_like(values[0], -1.0), jnp.full(values.shape[1:], -1, jnp.int32), values[0], 0
    )  # the BS

    def pick(lo: tuple[Array, Array], xs: tuple[Array, Array, Array]) -> tuple[tuple[Array, Array], Array]:
        lo_best, lo_idx = lo
        k, hb, hi = xs
        cand = jnp.clip(uav_cell[k][None, :] + deltas, 0, lattice.lattice_max(cfg, params))  # [A, 3]; illegal: masked
        active = jnp.broadcast_to(res.active[k], (deltas.shape[0],))
        c_snr, c_ok = physics.eligible_uav_snr(
            cfg, lattice.cell_positions_m(cfg, cand, params), active, px, py, res.present, params
        )  # [A, M]
        c_val = channel.servable_snr(c_snr, c_ok, params.snr_threshold)
        idx, sel = channel.associate_with_row(lo_best, lo_idx, c_val, k + 1, hb, hi)  # [A, M]

        def total_mos(i: Array, s: Array) -> Array:
            mos = physics.serve_association(cfg, i, jnp.log1p(s), res.bs_gain, params)[1]
            return (mos * present_f).sum()

        scores = jax.vmap(total_mos)(idx, sel)  # [A]
        best = jnp.max(jnp.where(legal[k], scores, -jnp.inf))
        d2 = ((cand[:, :2] - tie_target[k][None, :]) ** 2).sum(-1).astype(jnp.float32)
        a = lattice.first_max_index(-d2, legal[k] & (scores == best))
        return channel.join_below(lo_best, lo_idx, c_val[a], k + 1), a  # UAV k's move joins the APs below

    _, actions = jax.lax.scan(pick, lo0, (jnp.arange(cfg.num_uavs), hi_best, hi_idx))
    return actions


def make_lookahead_policy(cfg: EnvConfig, reads_next_frame: bool = True) -> Policy:
    """The ``lookahead`` planner (:func:`lookahead_actions`) as a :data:`~jaxmec.sim.rollout.Policy`.

    It reads the true vehicle positions of the frame the slot is about to play (``start_frame + t + 1``,
    as the oracle does; the greedy heuristic reads the current frame), so it is a reference a UAV could not
    fly, not a baseline; unlike the oracle it obeys the movement limit.

    ``reads_next_frame=False``: the same planner on the *current* frame (``start_frame + t``, the frame the
    agents' observation shows), i.e. what a mover that knew every vehicle's present position exactly, but
    not where it goes next, would choose (the ``lookahead_current`` expert, :mod:`jaxmec.agents.imitation`).
    """
    k_eval = jax.random.PRNGKey(0)
    ahead = 1 if reads_next_frame else 0

    def lookahead(
        policy_params: Any, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array
    ) -> Array:
        if env_state is None or env_params is None:
            raise ConfigError("the lookahead planner reads the true vehicle positions: pass env_state and env_params")
        seed, frame = env_state.trace_seed, env_state.start_frame + env_state.t
        view = map_view(env_params, seed)
        alive = env_state.alive if cfg.masks_agents else None
        tie_target = greedy_targets(
            cfg, env_state.uav_cell, view.trace.positions[seed, frame], view.trace.present[seed, frame], view, alive
        )
        return lookahead_actions(cfg, k_eval, env_state.uav_cell, seed, frame + ahead, env_params, tie_target, alive)

    return lookahead


def bs_only_params(params: Any) -> Any:
    """The params with no UAV serving (coverage radius -1 m); association/rates otherwise unchanged."""
    return params.replace(coverage_radius_m=jnp.asarray(-1.0, jnp.float32))


def share_of_oracle_gain(mos: Any, bs_only: Any, oracle: Any) -> Any:
    """``(mos - bs_only) / (oracle - bs_only)``: a method's MOS gain over BS-only as a share of the oracle's."""
    mos, bs_only, oracle = (np.asarray(x, np.float64) for x in (mos, bs_only, oracle))
    return (mos - bs_only) / (oracle - bs_only)
