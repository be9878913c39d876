"""The env compiled with XLA:CPU's 512-bit vector width gives the same outputs bit for bit.

``--xla_cpu_prefer_vector_width=512`` (``XLA_FLAGS``, or ``Lowered.compile(compiler_options=...)``) lets XLA:CPU
emit 512-bit vectors on AVX-512 hosts (docs/performance.md); ``benchmarks/env_throughput.py``'s
``jax-vector-width-512`` rows measure the speed on the host that runs it. This checks the outputs: every
observation field, the reward, the metrics and the done flags of a batched rollout with automatic resets. Both
programs are compiled at XLA's default backend optimisation level (2), not at the suite's level 0
(tests/conftest.py), where the vectoriser does not run.
"""

from __future__ import annotations

import jax
import numpy as np

from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.traces import default_trace_path, load

DEFAULT_LEVEL = {"xla_backend_optimization_level": 2}
WIDE = {**DEFAULT_LEVEL, "xla_cpu_prefer_vector_width": 512}


def test_env_outputs_are_bit_identical_with_the_512_bit_vector_width() -> None:
    env = UAVMecEnv(EnvConfig(num_uavs=5, episode_slots=8), load(default_trace_path("grid10")))
    params = env.default_params()
    b, slots = 64, 12  # 12 slots of 8-slot episodes: every env resets once inside the scan

    def rollout(key: jax.Array) -> tuple[jax.Array, ...]:
        k0, k1 = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, b), params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            acts = jax.random.randint(ka, (b, env.num_agents), 0, env.num_actions)
            obs, state, r, terminated, truncated, info = env.step_batch(jax.random.split(ks, b), state, acts, params)
            return state, (
                obs.local,
                obs.global_map,
                obs.vector,
                obs.action_mask,
                r,
                terminated | truncated,
                info["mean_mos"],
                info["offloading_rate"],
            )

        return jax.lax.scan(body, state, jax.random.split(k1, slots))[1]

    lowered = jax.jit(rollout).lower(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(7)
    base = lowered.compile(compiler_options=DEFAULT_LEVEL)(key)
    wide = lowered.compile(compiler_options=WIDE)(key)
    assert bool(np.asarray(base[5]).any()), "the rollout should cross an episode end"
    for name, x, y in zip(
        ("local", "global_map", "vector", "action_mask", "reward", "done", "mean_mos", "offloading_rate"),
        base,
        wide,
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)
