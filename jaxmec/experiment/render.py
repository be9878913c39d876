"""Draw one evaluation episode of a run: UAVs, coverage, vehicles, BS (matplotlib).

``render_run(run_dir, "episode.png")`` draws four snapshots of the episode
(with the UAV trajectories so far); ``"episode.gif"`` animates every slot.
Each slot is drawn by `jaxmec.sim.drawing.draw_frame` (what the colours and
marks mean: that module's docstring).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import matplotlib
import numpy as np

from jaxmec.agents.reference import make_policy
from jaxmec.errors import ConfigError
from jaxmec.experiment.evaluate import load_run, trained_policy_params
from jaxmec.sim import drawing, rollout

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the non-interactive backend)
from matplotlib import animation  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402

RENDER_POLICIES: tuple[str, ...] = ("trained", "sampled", "random", "static", "greedy")


def rollout_episode(
    run_dir: str | Path, seed_index: int = 0, episode_seed: int = 0, policy: str = "trained"
) -> dict[str, Any]:
    """Play one held-out episode through the one rollout; returns per-slot NumPy arrays for drawing.

    Keys: ``uav_xyz [T+1, N, 3]``, ``vehicle_xy [T+1, M, 2]``, ``present [T+1, M]``,
    ``mos [T+1, M]``, ``serving [T+1, M]`` (0 = BS, n = UAV n), ``mean_mos [T+1]``,
    ``offloading_rate [T+1]``, plus ``area``, ``bs``, ``radius``, ``roads`` (a multi-map run: those of
    the episode's map).
    """
    if policy not in RENDER_POLICIES:
        raise ConfigError(f"--policy: expected one of {', '.join(RENDER_POLICIES)}; got {policy!r}")
    exp, state = load_run(run_dir)
    cfg = exp.cfg
    env, params = exp.eval_env
    if not 0 <= seed_index < cfg.num_seeds:
        raise ConfigError(f"--train-seed: expected 0..{cfg.num_seeds - 1}, got {seed_index}")
    pol_params = trained_policy_params(exp, state)[seed_index]
    if policy == "trained":
        pol = exp.algo.policy
    elif policy == "sampled":
        if exp.algo.sampled_policy is None:
            raise ConfigError(f"--policy sampled: algorithm {cfg.algo!r} has no sampled policy")
        pol = exp.algo.sampled_policy
    else:
        pol, pol_params = make_policy(env.config, policy), None

    def frame_of(s: Any) -> dict[str, Any]:
        return drawing.slot_frame(env.config, params, s)

    def observe(carry: Any, step: rollout.Step) -> tuple[Any, dict[str, Any]]:
        return carry, jax.vmap(frame_of)(step.next_env_state)

    @jax.jit
    def play(key: Any) -> tuple[dict[str, Any], Any, Any]:
        k_reset, k_run = jax.random.split(key)
        obs, es = rollout.reset_batch(env, params, k_reset, 1)
        first = jax.vmap(frame_of)(es)
        _, _, _, outs = rollout.play(
            env,
            params,
            obs,
            es,
            rollout.slot_keys(k_run, env.config.episode_slots),
            rollout.batch_policy(pol, pol_params, params),
            observe=observe,
        )
        return first, outs, es.trace_seed[0]

    first, outs, seed = jax.device_get(play(jax.random.PRNGKey(episode_seed)))
    out: dict[str, Any] = {k: np.concatenate([np.asarray(first[k]), np.asarray(outs[k])[:, 0]], axis=0) for k in first}
    out.update(drawing.scene(env, params, int(seed)))
    name = out.pop("map")
    where = cfg.scenario if name is None else f"{name} (of {cfg.scenario})"
    out["title"] = f"{cfg.algo} ({policy}) on {where}, N={cfg.num_uavs}"
    return out


def _draw(ax: Any, ep: dict[str, Any], t: int, trail: bool = True) -> None:
    drawing.draw_frame(ax, drawing.frame_at(ep, t), t, ep["uav_xyz"][: t + 1] if trail else None)


def render_episode(ep: dict[str, Any], output: str | Path, frames: int | None = None) -> Path:
    """Write ``ep`` (from :func:`rollout_episode`) as a PNG (4 snapshots) or GIF."""
    out = Path(output)
    t_max = ep["uav_xyz"].shape[0] - 1 if frames is None else min(frames, ep["uav_xyz"].shape[0] - 1)
    if out.suffix.lower() == ".png":
        fig, axes = plt.subplots(2, 2, figsize=(10, 10), constrained_layout=True)
        for ax, t in zip(axes.flat, np.linspace(0, t_max, 4).round().astype(int), strict=True):
            _draw(ax, ep, int(t))
        sm = ScalarMappable(Normalize(1.0, 4.5), "RdYlGn")
        fig.colorbar(sm, ax=axes, shrink=0.6, label="vehicle MOS (edge: serving UAV colour)")
        fig.suptitle(ep["title"] + "  (X = UAV, circle = coverage, ^ = BS)")
        fig.savefig(out, dpi=110)
        plt.close(fig)
    elif out.suffix.lower() == ".gif":
        fig, ax = plt.subplots(figsize=(6, 6), constrained_layout=True)
        anim = animation.FuncAnimation(fig, lambda t: _draw(ax, ep, t), frames=t_max + 1)
        anim.save(out, writer=animation.PillowWriter(fps=8))
        plt.close(fig)
    else:
        raise ConfigError(f"-o {out}: expected a .png or .gif file name")
    return out


def render_run(
    run_dir: str | Path,
    output: str | Path,
    seed_index: int = 0,
    episode_seed: int = 0,
    frames: int | None = None,
    policy: str = "trained",
) -> Path:
    """Roll out one episode of ``run_dir`` and write it to ``output`` (.png or .gif)."""
    if Path(output).suffix.lower() not in (".png", ".gif"):
        raise ConfigError(f"-o {output}: expected a .png or .gif file name")
    return render_episode(rollout_episode(run_dir, seed_index, episode_seed, policy), output, frames)
