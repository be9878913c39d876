"""The max-SNR association with one access point's row replaced, in ``O(M)`` per row
(docs/model.md, Association and rates).

The lookahead planner and the oracle (:mod:`jaxmec.agents.oracle`) score many candidate positions of one UAV
``k`` while every other access point stays put. Only row ``k`` changes between candidates, so the other rows
enter as two per-vehicle bests: those of the APs below ``k`` (a running best) and of those above it
(:func:`later_best_access`, one backward pass). Each candidate is then one three-way compare per vehicle
(:func:`associate_with_row`), with :func:`jaxmec.sim.physics.serve_rows`' rule: the max-SNR among the links at
or above the threshold, ties to the lowest AP index. ``tests/test_difference_rewards.py`` checks it against that
running pass on adversarial SNR tables with exact ties.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxmec.sim.params import EnvParams

Array = jax.Array


def servable_snr(snr: Array, eligible: Array, params: EnvParams) -> Array:
    """``snr`` where the link may serve (``eligible`` and at or above the SNR threshold), ``-1`` elsewhere.

    The threshold is positive (a linear SNR), so every servable value exceeds ``-1``; the rows of
    :func:`later_best_access` and :func:`associate_with_row`.
    """
    return jnp.where(eligible & (snr >= params.snr_threshold), snr, -1.0)


def later_best_access(values: Array, first_index: int) -> tuple[Array, Array]:
    """``(best [R, M], index [R, M] int32)``: for each row ``r`` of ``values [R, M]`` (the :func:`servable_snr`
    rows of APs ``first_index + r``), the largest value among rows ``r + 1 .. R - 1`` and the lowest AP index
    attaining it (``-1`` / ``-1`` where none of them can serve): the part of the max-SNR association that
    comes after AP ``first_index + r``. One backward pass over the rows.
    """
    best = jnp.full_like(values[0], -1.0)
    idx = jnp.full(values.shape[1:], -1, jnp.int32)
    bests, idxs = [best], [idx]
    for r in range(values.shape[0] - 1, 0, -1):
        take = (values[r] > -1.0) & (values[r] >= best)  # going down, ">=" hands ties to the lower index
        best = jnp.where(take, values[r], best)
        idx = jnp.where(take, first_index + r, idx)
        bests.append(best)
        idxs.append(idx)
    return jnp.stack(bests[::-1]), jnp.stack(idxs[::-1])


def associate_with_row(
    lo_best: Array, lo_idx: Array, value: Array, index: Array, hi_best: Array, hi_idx: Array
) -> tuple[Array, Array]:
    """``(serving AP [..., M] int32, its SNR [..., M])`` of the max-SNR association with AP ``index``'s servable
    row ``value`` (:func:`servable_snr`) placed between the APs below it (``lo_best``: their best value,
    ``lo_idx``: the lowest index attaining it) and those above it (``hi_best`` / ``hi_idx``, from
    :func:`later_best_access`); ``-1`` / ``0`` where no AP can serve.

    The same association as :func:`serve_rows`' running pass over every row (ties to the lowest AP index), in
    ``O(M)`` per row instead of ``O(N M)``: the lookahead planner and the oracle score each candidate row
    this way.
    """
    take = value > lo_best  # strictly greater: the APs below keep their ties
    cur = jnp.maximum(lo_best, value)
    idx = jnp.where(hi_best > cur, hi_idx, jnp.where(take, index, lo_idx))
    return idx, jnp.where(idx >= 0, jnp.maximum(cur, hi_best), 0.0)


def join_below(lo_best: Array, lo_idx: Array, value: Array, index: Array | int) -> tuple[Array, Array]:
    """``(best, index)`` of the APs below the next row once AP ``index``'s servable row ``value`` joins them: the
    running pass's step (a strictly greater value takes the vehicle). From ``-1`` / ``-1`` it starts the running
    best at the BS row."""
    take = value > lo_best
    return jnp.where(take, value, lo_best), jnp.where(take, index, lo_idx)
