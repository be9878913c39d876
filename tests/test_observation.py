"""The observation raster's packed counts (``observation.raster_words``): layout and equivalence."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from small_env import small_env, small_trace

from jaxmec.sim import observation


@pytest.fixture(scope="module")
def trace():
    return small_trace()


_env = small_env


def test_raster_words_pack_counts_when_they_fit():
    word, shift, mask = observation.raster_words(100, 5)
    assert word.tolist() == [0, 0, 0] and shift.tolist() == [0, 7, 14] and mask.tolist() == [127, 127, 7]
    word, shift, _ = observation.raster_words(5000, 64)  # 13 + 13 + 7 bits > 31: one word per count
    assert word.tolist() == [0, 1, 2] and shift.tolist() == [0, 0, 0]


@pytest.mark.parametrize("observe_others", [True, False])
def test_unpacked_raster_words_give_the_same_observation(trace, monkeypatch, observe_others):
    """The one-word-per-count layout (large M) and the packed layout give identical observations."""
    env, params = _env(trace, num_uavs=4, observe_others=observe_others)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), 6), params)
    acts = jax.random.randint(jax.random.PRNGKey(1), (6, 4), 0, env.num_actions)
    keys = jax.random.split(jax.random.PRNGKey(2), 6)
    packed = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, acts, params)[0]
    m = trace.num_slots
    wide = (np.arange(3, dtype=np.int32), np.zeros(3, np.int32), np.full(3, (1 << 31) - 1, np.int32))
    monkeypatch.setattr(observation, "raster_words", lambda num_slots, num_uavs: wide)
    assert observation.raster_words(m, 4)[0].tolist() == [0, 1, 2]
    unpacked = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, acts, params)[0]
    assert float(jnp.abs(packed.local).sum()) > 0
    chex.assert_trees_all_equal(packed, unpacked)
