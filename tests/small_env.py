"""The small synthetic trace and env the env/observation tests share (a helper module, not collected)."""

from __future__ import annotations

from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.traces.schema import TraceBank
from jaxmec.traces.synthetic import make_synthetic_trace


def small_trace() -> TraceBank:
    """3 seeds x 60 frames x 80 vehicle slots of synthetic traffic (seed 3)."""
    return make_synthetic_trace(seed=3, num_seeds=3, num_frames=60, num_slots=80)


def small_env(trace: TraceBank, **kw: object) -> tuple[UAVMecEnv, object]:
    """``(env, default params)`` of ``EnvConfig(**kw)`` over ``trace`` (``episode_slots`` 20 unless given)."""
    kw.setdefault("episode_slots", 20)
    env = UAVMecEnv(EnvConfig(**kw), trace)
    return env, env.default_params()
