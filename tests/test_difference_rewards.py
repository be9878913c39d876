"""The difference rewards' counterfactual totals: the closed form (one top-2 pass) against the definition.

``physics.total_mos_without_each_uav`` computes, for each UAV ``i``, the slot's total MOS with ``i`` removed from
one running top-2 pass (each vehicle's serving and next-best access point). Its definition is ``N`` more max-SNR
associations, each with UAV ``i``'s links made ineligible (:func:`by_definition`, here).
They must agree bit for bit: on real slots, on slots with stacked UAVs (exact SNR ties), and on random SNR tables
with forced ties, ineligible links, absent vehicles and SNRs below the threshold, for both BS models.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from small_env import small_env, small_trace

from jaxmec.sim import channel, physics


@pytest.fixture(scope="module")
def trace():
    return small_trace()


def by_definition(cfg, res, params):
    """The definition: ``N`` more max-SNR associations (``physics.serve_rows``), each with UAV ``i``'s links made
    ineligible; the total MOS of each."""
    n = cfg.num_uavs
    present_f = res.present.astype(jnp.float32)
    totals = []
    for i in range(n):
        keep = jnp.arange(n)[:, None] != i
        _, _, mos = physics.serve_rows(
            cfg, res.snr[0], res.snr[1:], res.eligible[0], res.eligible[1:] & keep, res.bs_gain, params
        )
        totals.append((mos * present_f).sum())
    return jnp.stack(totals)


def fallback_by_sorting(snr: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Serving and next-best AP per vehicle by a stable sort (highest SNR first, ties to the lowest index)."""
    a, m = snr.shape
    first, second = np.full(m, -1), np.full(m, -1)
    for v in range(m):
        cand = [j for j in range(a) if ok[j, v]]
        cand.sort(key=lambda j: (-snr[j, v], j))
        if cand:
            first[v] = cand[0]
        if len(cand) > 1:
            second[v] = cand[1]
    return first, second


def _slot(env, params, cells, seed, frame):
    cfg = env.config
    return physics.simulate_slot(
        cfg, jax.random.PRNGKey(0), jnp.asarray(cells, jnp.int32), jnp.int32(seed), jnp.int32(frame), params
    )


def _compiled(cfg, params):
    """``(closed form, definition, fallback_access)`` jitted once per config (slot results are arguments, so a
    test's loop reuses one compile of each)."""
    return (
        jax.jit(lambda r: physics.total_mos_without_each_uav(cfg, r, params)),
        jax.jit(lambda r: by_definition(cfg, r, params)),
        jax.jit(lambda r: physics.fallback_access(cfg, r, params)),
    )


@pytest.mark.parametrize(
    "kw",
    [
        {"num_uavs": 1},
        {"num_uavs": 5},
        {"num_uavs": 10},
        {"num_uavs": 4, "bs_model": "paper"},
        {"num_uavs": 6, "activation": "shortage"},
        {"num_uavs": 3, "los_model": "3gpp-uma"},
    ],
)
def test_closed_form_equals_the_definition_on_real_slots(trace, kw):
    """Random deployments over random frames, with half the UAVs stacked on another (exact SNR ties)."""
    env, params = small_env(trace, **kw)
    cfg = env.config
    rng = np.random.default_rng(7)
    gx, gy = cfg.lattice_xy
    fast, slow, _ = _compiled(cfg, params)
    for _ in range(6):
        cells = np.stack(
            [
                rng.integers(0, gx, cfg.num_uavs),
                rng.integers(0, gy, cfg.num_uavs),
                rng.integers(0, cfg.num_altitudes, cfg.num_uavs),
            ],
            -1,
        )
        for i in range(1, cfg.num_uavs, 2):
            cells[i] = cells[rng.integers(0, i)]  # stacked: the lower index wins every tie
        res = _slot(env, params, cells, rng.integers(0, trace.num_seeds), rng.integers(0, trace.num_frames))
        np.testing.assert_array_equal(np.asarray(fast(res)), np.asarray(slow(res)))


@pytest.mark.parametrize("num_uavs,bs_model", [(2, "psd"), (5, "psd"), (10, "psd"), (5, "paper")])
def test_closed_form_equals_the_definition_on_adversarial_snr_tables(trace, num_uavs, bs_model):
    """SNR tables drawn from 3 levels (many exact ties, some below the threshold), random eligibility and
    presence: the cases where a next-best AP is a tie, the BS, or none."""
    env, params = small_env(trace, num_uavs=num_uavs, bs_model=bs_model)
    cfg = env.config
    res = _slot(env, params, np.zeros((num_uavs, 3), int), 0, 0)
    m = res.snr.shape[1]
    th = float(params.snr_threshold)
    rng = np.random.default_rng(num_uavs)
    fast, slow, fallback = _compiled(cfg, params)
    for _ in range(8):
        levels = np.array([0.5 * th, 2.0 * th + 1.0, 40.0 * th + 5.0], np.float32)
        snr = levels[rng.integers(0, 3, (num_uavs + 1, m))]
        eligible = rng.random((num_uavs + 1, m)) < 0.7
        present = rng.random(m) < 0.8
        eligible &= present[None, :]
        trial = res.replace(snr=jnp.asarray(snr), eligible=jnp.asarray(eligible), present=jnp.asarray(present))
        np.testing.assert_array_equal(np.asarray(fast(trial)), np.asarray(slow(trial)))
        first, second = fallback(trial)
        ref_first, ref_second = fallback_by_sorting(snr, eligible & (snr >= th))
        np.testing.assert_array_equal(np.asarray(first), ref_first)
        np.testing.assert_array_equal(np.asarray(second), ref_second)


@pytest.mark.parametrize("num_uavs,bs_model", [(1, "psd"), (4, "psd"), (10, "psd"), (5, "paper")])
def test_association_with_one_row_replaced_equals_the_running_pass(trace, num_uavs, bs_model):
    """The lookahead planner's split (``channel.later_best_access`` once, ``associate_with_row`` per candidate
    row): for every UAV ``k`` and candidate rows drawn from the same 3 levels (exact ties with the APs below
    and above it, ineligible links, SNRs below the threshold), the serving AP and the MOS equal ``serve_rows``'
    running pass over all ``N + 1`` rows with row ``k`` replaced, bit for bit."""
    env, params = small_env(trace, num_uavs=num_uavs, bs_model=bs_model)
    cfg = env.config
    res = _slot(env, params, np.zeros((num_uavs, 3), int), 0, 0)
    m = res.snr.shape[1]
    th = float(params.snr_threshold)
    rng = np.random.default_rng(10 + num_uavs)

    @jax.jit
    def both(snr, ok, c_snr, c_ok):
        values = channel.servable_snr(snr, ok, params.snr_threshold)
        hi_best, hi_idx = channel.later_best_access(values[1:], 1)
        lo_best, lo_idx = values[0], jnp.where(values[0] > -1.0, 0, -1)
        out = []
        for k in range(num_uavs):
            c_val = channel.servable_snr(c_snr[k], c_ok[k], params.snr_threshold)
            idx, sel = channel.associate_with_row(lo_best, lo_idx, c_val, k + 1, hi_best[k], hi_idx[k])
            mos = physics.serve_association(cfg, idx, jnp.log1p(sel), res.bs_gain, params)[1]
            assoc, _, ref_mos = physics.serve_rows(
                cfg, snr[0], snr[1:].at[k].set(c_snr[k]), ok[0], ok[1:].at[k].set(c_ok[k]), res.bs_gain, params
            )
            ref_idx = jnp.where(assoc.any(0), jnp.argmax(assoc, 0), -1)
            out.append((idx, ref_idx, mos, ref_mos))
            take = values[k + 1] > lo_best  # the planner keeps row k as it is before moving on
            lo_best, lo_idx = jnp.where(take, values[k + 1], lo_best), jnp.where(take, k + 1, lo_idx)
        return out

    levels = np.array([0.5 * th, 2.0 * th + 1.0, 40.0 * th + 5.0], np.float32)
    for _ in range(6):
        snr = levels[rng.integers(0, 3, (num_uavs + 1, m))]
        present = rng.random(m) < 0.8
        ok = (rng.random((num_uavs + 1, m)) < 0.7) & present[None, :]
        c_snr = levels[rng.integers(0, 3, (num_uavs, m))]
        c_ok = (rng.random((num_uavs, m)) < 0.7) & present[None, :]
        for k, (idx, ref_idx, mos, ref_mos) in enumerate(both(snr, ok, c_snr, c_ok)):
            np.testing.assert_array_equal(np.asarray(idx), np.asarray(ref_idx), err_msg=f"UAV {k}")
            np.testing.assert_array_equal(np.asarray(mos), np.asarray(ref_mos), err_msg=f"UAV {k}")


def test_fallback_access_ranks_ties_by_the_lowest_index(trace):
    """Every order of three equal SNRs: the serving AP is the lowest eligible index, the next best the second."""
    env, params = small_env(trace, num_uavs=2)
    cfg = env.config
    res = _slot(env, params, np.zeros((2, 3), int), 0, 0)
    m = res.snr.shape[1]
    fallback = _compiled(cfg, params)[2]
    for mask in itertools.product([False, True], repeat=3):
        ok = np.repeat(np.array(mask)[:, None], m, 1)
        trial = res.replace(
            snr=jnp.full((3, m), 100.0, jnp.float32), eligible=jnp.asarray(ok), present=jnp.ones(m, bool)
        )
        first, second = fallback(trial)
        on = [j for j in range(3) if mask[j]]
        assert (np.asarray(first) == (on[0] if on else -1)).all()
        assert (np.asarray(second) == (on[1] if len(on) > 1 else -1)).all()


def test_difference_rewards_under_vmap_match_the_definition(trace):
    """The env's batched step (vmap over envs) gives the definition's rewards: the fusion-boundary trick in
    ``fallback_access`` changes how XLA schedules the pass, never its values."""
    env, params = small_env(trace, num_uavs=6, credit="difference")
    cfg = env.config
    b = 16
    keys = jax.random.split(jax.random.PRNGKey(3), b)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    res = jax.vmap(lambda k, s: physics.simulate_slot(cfg, k, s.uav_cell, s.trace_seed, s.start_frame, params))(
        keys, state
    )
    fast = jax.jit(jax.vmap(lambda r: physics.total_mos_without_each_uav(cfg, r, params)))(res)
    slow = jax.jit(jax.vmap(lambda r: by_definition(cfg, r, params)))(res)
    np.testing.assert_array_equal(np.asarray(fast), np.asarray(slow))
