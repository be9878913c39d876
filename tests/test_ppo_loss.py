"""PPO's loss terms (`jaxmec.agents.ppo_loss`) against values computed by hand."""

from __future__ import annotations

import math
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.agents.ppo import PPOConfig
from jaxmec.agents.ppo_loss import (
    Minibatch,
    agent_mean_fn,
    approx_kl,
    clipped_surrogate,
    entropy,
    normalise_advantages,
    ppo_loss,
    value_loss,
)

EPS = 0.2


def test_surrogate_inside_the_clip_is_the_ratio_objective() -> None:
    # min(r A, clip(r) A) = r A for r in [0.8, 1.2]: -(1.1 * 2 + 0.9 * -1) / 2 = -0.65.
    got = clipped_surrogate(jnp.array([1.1, 0.9]), jnp.array([2.0, -1.0]), EPS)
    assert float(got) == pytest.approx(-0.65, abs=1e-6)


@pytest.mark.parametrize(
    ("ratio", "adv", "term"),
    [
        (1.5, 2.0, 2.4),  # beyond the clip in the direction A favours: clip(r) A = 1.2 * 2
        (0.5, 2.0, 1.0),  # below the clip with A > 0: the pessimistic r A = 0.5 * 2 (not 0.8 * 2)
        (1.5, -1.0, -1.5),  # above the clip with A < 0: r A = -1.5 (not -1.2)
        (0.5, -1.0, -0.8),  # beyond the clip in the direction A favours: clip(r) A = 0.8 * -1
        (1.2, 3.0, 3.6),  # at the clip: both terms agree
    ],
)
def test_surrogate_at_and_beyond_the_clip(ratio: float, adv: float, term: float) -> None:
    got = clipped_surrogate(jnp.array([ratio]), jnp.array([adv]), EPS)
    assert float(got) == pytest.approx(-term, abs=1e-6)


def test_surrogate_gradient_vanishes_beyond_the_clip_only() -> None:
    grad = jax.grad(lambda r: clipped_surrogate(r, jnp.array([2.0, 2.0, -1.0, -1.0]), EPS))
    g = np.asarray(grad(jnp.array([1.5, 0.5, 0.5, 1.5])))
    # Per sample d(-mean)/dr = -A / 4 where r A is the minimum, 0 where the clipped term is.
    np.testing.assert_allclose(g, [0.0, -0.5, 0.0, 0.25], atol=1e-7)


def test_surrogate_averages_over_present_agents_only() -> None:
    mean = agent_mean_fn(jnp.array([True, False]))
    got = clipped_surrogate(jnp.array([1.0, 1.0]), jnp.array([3.0, 100.0]), EPS, mean)
    assert float(got) == pytest.approx(-3.0)


def test_value_loss_unclipped_is_half_the_mean_square() -> None:
    got = value_loss(jnp.array([1.0, 3.0]), jnp.array([0.0, 0.0]), jnp.array([2.0, 2.0]), EPS, clip_value=False)
    assert float(got) == pytest.approx(0.5)


def test_value_clipping_takes_the_larger_error() -> None:
    # old 0, new 1, target 2: clipped value 0.2, errors 1 and 3.24 -> 0.5 * 3.24.
    # old 0, new 1, target 0: errors 1 and 0.04 -> 0.5 * 1 (the unclipped one).
    # old 0, new 0.1, target 2: inside the clip, both errors 3.61 -> 0.5 * 3.61.
    v, old, tgt = jnp.array([1.0, 1.0, 0.1]), jnp.zeros(3), jnp.array([2.0, 0.0, 2.0])
    per = [value_loss(v[i : i + 1], old[i : i + 1], tgt[i : i + 1], EPS, clip_value=True) for i in range(3)]
    np.testing.assert_allclose([float(x) for x in per], [1.62, 0.5, 1.805], rtol=1e-6)
    assert float(value_loss(v, old, tgt, EPS, clip_value=True)) == pytest.approx((1.62 + 0.5 + 1.805) / 3, rel=1e-6)


def test_advantage_normalisation_is_zero_mean_unit_std() -> None:
    a = normalise_advantages(jnp.array([1.0, 2.0, 3.0, 4.0]))
    s = math.sqrt(1.25)  # population std of 1..4
    np.testing.assert_allclose(np.asarray(a), [-1.5 / s, -0.5 / s, 0.5 / s, 1.5 / s], rtol=1e-6)


def test_advantage_normalisation_over_present_agents() -> None:
    # Present 1, 2, 3 (mean 2, std sqrt(2/3)); the absent 100 enters no statistic.
    mean = agent_mean_fn(jnp.array([True, True, True, False]))
    a = normalise_advantages(jnp.array([1.0, 2.0, 3.0, 100.0]), mean)
    s = math.sqrt(2.0 / 3.0)
    np.testing.assert_allclose(np.asarray(a), [-1 / s, 0.0, 1 / s, 98 / s], rtol=1e-5)


def test_entropy_term_of_hand_distributions() -> None:
    logits = jnp.log(jnp.array([[0.25, 0.25, 0.25, 0.25], [0.75, 0.25, 1e-30, 1e-30]]))
    want = [math.log(4.0), -(0.75 * math.log(0.75) + 0.25 * math.log(0.25))]
    np.testing.assert_allclose(np.asarray(entropy(logits)), want, rtol=1e-5)


def test_approx_kl_of_hand_ratios() -> None:
    assert float(approx_kl(jnp.array([0.0]))) == 0.0
    assert float(approx_kl(jnp.array([math.log(2.0)]))) == pytest.approx(1.0 - math.log(2.0), rel=1e-6)


def test_agent_mean_with_no_present_agent_is_zero() -> None:
    assert float(agent_mean_fn(jnp.array([False, False]))(jnp.array([5.0, 7.0]))) == 0.0


class _FixedNet:
    """A stand-in network: uniform logits over 2 actions, value 1 for every agent."""

    def apply_obs(self, params, obs, action):  # noqa: ANN001, ANN201 - the ActorCritic signature
        shape = action.shape
        return jnp.zeros((*shape, 2)), jnp.ones(shape)


def _batch(mask_second: bool, expert: bool) -> Minibatch:
    mask = jnp.array([[[[True, True], [not mask_second, not mask_second]]]])  # [T=1, b=1, N=2, A=2]
    return Minibatch(
        obs=SimpleNamespace(action_mask=mask),
        action=jnp.array([[[0, 1]]]),
        log_prob=jnp.full((1, 1, 2), math.log(0.5)),  # the rollout's policy was uniform too: ratio 1
        value=jnp.ones((1, 1, 2)),
        advantage=jnp.array([[[1.0, -1.0]]]),
        target=jnp.array([[[2.0, 0.0]]]),
        expert_action=jnp.array([[[1, -1]]]) if expert else None,
    )


def test_ppo_loss_adds_the_terms_with_their_coefficients() -> None:
    cfg = PPOConfig(imitation_coef=0.0, norm_adv=False)
    total, (pg, vl, ent, kl) = ppo_loss(_FixedNet(), cfg, None, _batch(False, False))
    # ratio 1: pg = -mean(1, -1) = 0; vl = 0.5 mean(1, 1) = 0.5; H = ln 2; KL = 0.
    assert (float(pg), float(vl), float(kl)) == pytest.approx((0.0, 0.5, 0.0), abs=1e-7)
    assert float(ent) == pytest.approx(math.log(2.0), rel=1e-6)
    assert float(total) == pytest.approx(0.5 * 0.5 - 0.01 * math.log(2.0), rel=1e-6)


def test_ppo_loss_leaves_absent_agents_out() -> None:
    cfg = PPOConfig(imitation_coef=0.0, norm_adv=False)
    total, (pg, vl, _, _) = ppo_loss(_FixedNet(), cfg, None, _batch(True, False), masked=True)
    # Only agent 0: pg = -1, vl = 0.5 * (1 - 2)^2.
    assert (float(pg), float(vl)) == pytest.approx((-1.0, 0.5), abs=1e-7)
    assert float(total) == pytest.approx(-1.0 + 0.25 - 0.01 * math.log(2.0), rel=1e-6)


def test_ppo_loss_imitation_term_over_labelled_states() -> None:
    cfg = PPOConfig(imitation_coef=1.0, norm_adv=False)
    total, aux = ppo_loss(_FixedNet(), cfg, None, _batch(False, True), imitation_weight=0.5, label_every=4)
    # One labelled state (agent 0, expert move 1, probability 0.5): imitation loss ln 2, weighted 0.5.
    assert float(aux[4]) == pytest.approx(math.log(2.0), rel=1e-6)
    assert float(total) == pytest.approx(0.25 - 0.01 * math.log(2.0) + 0.5 * math.log(2.0), rel=1e-6)
