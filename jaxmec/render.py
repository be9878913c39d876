"""Draw one evaluation episode of a run: UAVs, coverage, vehicles, BS (matplotlib).

``render_run(run_dir, "episode.png")`` draws four snapshots of the episode
(with the UAV trajectories so far); ``"episode.gif"`` animates every slot.
Vehicles are coloured by MOS (red 1 -> green 4.5); a vehicle served by a UAV
has the UAV's colour as its edge, the UAVs' coverage circles have radius
``coverage_radius_m``; the BS is the black triangle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError


def rollout_episode(
    run_dir: str | Path, seed_index: int = 0, episode_seed: int = 0, policy: str = "trained"
) -> dict[str, Any]:
    """Play one held-out episode; returns per-slot NumPy arrays for drawing.

    Keys: ``uav_xyz [T+1, N, 3]``, ``vehicle_xy [T+1, M, 2]``, ``present [T+1, M]``,
    ``mos [T+1, M]``, ``serving [T+1, M]`` (0 = BS, n = UAV n), ``mean_mos [T+1]``,
    ``offloading_rate [T+1]``, plus ``area``, ``bs``, ``radius``, ``roads``.
    """
    import jax
    import jax.numpy as jnp

    from jaxmec.evaluate import load_run, random_policy, static_policy

    cfg, algo, env, params, state = load_run(run_dir)
    if not 0 <= seed_index < cfg.num_seeds:
        raise ConfigError(f"--train-seed: expected 0..{cfg.num_seeds - 1}, got {seed_index}")
    pol_params = jax.tree.map(lambda x: x[seed_index], algo.policy_params(state))
    act = {"trained": algo.act, "random": random_policy, "static": static_policy}[policy]
    key = jax.random.PRNGKey(episode_seed)
    k_reset, key = jax.random.split(key)
    obs, st = jax.jit(env.reset)(k_reset, params)
    step = jax.jit(env.step_env)
    act_j = jax.jit(act)
    evaluate = jax.jit(env.evaluate)
    frames: list[dict[str, Any]] = []

    def snap(st: Any) -> None:
        res = evaluate(key, st.uav_cell, st.trace_seed, st.start_frame + st.t, params)
        assoc = np.asarray(res.association)
        frames.append(
            {
                "uav_xyz": np.asarray(res.uav_xyz),
                "vehicle_xy": np.asarray(res.vehicle_xy),
                "present": np.asarray(res.present),
                "mos": np.asarray(res.mos),
                "serving": assoc.argmax(0),
                "mean_mos": float(res.metrics["mean_mos"]),
                "offloading_rate": float(res.metrics["offloading_rate"]),
            }
        )

    snap(st)
    for _ in range(env.config.episode_slots):
        key, k_act, k_env = jax.random.split(key, 3)
        actions = act_j(pol_params, obs, k_act)
        obs, st, *_ = step(k_env, st, jnp.asarray(actions), params)
        snap(st)
    out = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
    tr = params.trace
    out.update(
        area=np.asarray(tr.area),
        bs=np.asarray(params.bs_position_m),
        radius=float(params.coverage_radius_m),
        roads=np.asarray(tr.road_segments),
        title=f"{cfg.algo} ({policy}) on {cfg.scenario}, N={cfg.num_uavs}",
    )
    return out


def _draw(ax: Any, ep: dict[str, Any], t: int, trail: bool = True) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    ax.clear()
    x_m, y_m = ep["area"]
    if ep["roads"].size:
        ax.add_collection(LineCollection(ep["roads"], colors="0.85", linewidths=0.6, zorder=0))
    n = ep["uav_xyz"].shape[1]
    colours = plt.get_cmap("tab10")(np.arange(n) % 10)
    pres = ep["present"][t]
    vxy = ep["vehicle_xy"][t][pres]
    serving = ep["serving"][t][pres]
    edge = np.where(serving[:, None] > 0, colours[np.maximum(serving - 1, 0)], (0.3, 0.3, 0.3, 1))
    ax.scatter(
        vxy[:, 0], vxy[:, 1], c=ep["mos"][t][pres], cmap="RdYlGn", vmin=1.0, vmax=4.5,
        s=18, edgecolors=edge, linewidths=1.0, zorder=2,
    )
    ax.scatter(*ep["bs"], marker="^", s=160, c="k", zorder=4, label="BS")
    for i in range(n):
        u = ep["uav_xyz"][t, i]
        ax.add_patch(Circle(u[:2], ep["radius"], fill=False, ec=colours[i], lw=1.2, alpha=0.8))
        if trail:
            tr = ep["uav_xyz"][: t + 1, i]
            ax.plot(tr[:, 0], tr[:, 1], "-", color=colours[i], lw=1.0, alpha=0.6, zorder=3)
        ax.scatter(u[0], u[1], marker="X", s=90, color=colours[i], edgecolors="k", zorder=5)
    ax.set_xlim(0, x_m)
    ax.set_ylim(0, y_m)
    ax.set_aspect("equal")
    ax.set_title(
        f"slot {t}: mean MOS {ep['mean_mos'][t]:.2f}, offloaded {ep['offloading_rate'][t]:.0%}",
        fontsize=9,
    )
    ax.tick_params(labelsize=7)


def render_episode(ep: dict[str, Any], output: str | Path, frames: int | None = None) -> Path:
    """Write ``ep`` (from :func:`rollout_episode`) as a PNG (4 snapshots) or GIF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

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
