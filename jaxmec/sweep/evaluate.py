"""Evaluation of a group's cells in one compiled program (same numbers as ``jaxmec eval``'s ``trained`` row).

For each cell, seed ``s``'s greedy policy plays ``episodes`` episodes on the held-out trace
seeds with the episode draws of replicate ``s`` (``fold_in(PRNGKey(seed), s)``), exactly as
:func:`jaxmec.evaluate.evaluate_run` does for its ``trained`` policy; here the ``C * S``
(cell, seed) replicas are vmapped through :func:`jaxmec.evaluate.make_episode_runner` with the
cells' eval ``EnvParams`` stacked (:func:`jaxmec.sweep.train.stack_env_params`), so a group
compiles one evaluation program instead of one per cell. Algorithms whose policy reads the env
state and closes over concrete parameters (``greedy``) are evaluated cell by cell with
:func:`jaxmec.evaluate.evaluate_run`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.sweep.spec import Group, SweepSpec

#: Eval metrics reported per cell (of the greedy trained policy), mean and 95% CI across seeds.
RESULT_METRICS: tuple[str, ...] = ("mean_mos", "offloading_rate", "uavs_offloading")


def summary(res: dict[str, Any]) -> dict[str, Any]:
    """``{metric: {"mean", "ci95", "n"}}`` of an eval result's ``trained`` policy."""
    pol = res["policies"]["trained"]
    return {m: {k: pol[m][k] for k in ("mean", "ci95", "n")} for m in RESULT_METRICS}


def evaluate_cell(cell_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
    """:func:`jaxmec.evaluate.evaluate_run` of one cell (trained policy only); writes ``eval.json``."""
    from jaxmec.evaluate import evaluate_run
    from jaxmec.runner import atomic_write_text

    res = evaluate_run(cell_dir, episodes=episodes, seed=seed, references=False, oracle=False)
    atomic_write_text(cell_dir / "eval.json", json.dumps(res, indent=2) + "\n")
    return summary(res)


def evaluate_group(
    spec: SweepSpec, group: Group, out: Path, traces: dict[str, Any], episodes: int, seed: int,
    cell_ids: set[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Evaluate the group's cells (those in ``cell_ids``, default all); ``{cell id: summary}``.

    Writes each cell's ``eval.json`` in the format of ``jaxmec eval`` (``policies.trained`` only).
    """
    import jax
    import jax.numpy as jnp

    from jaxmec import runner
    from jaxmec.evaluate import EVAL_METRICS, _summarise, make_episode_runner, mean_ci
    from jaxmec.sweep.train import build_group, stack_env_params

    cells = [c for c in group.cells if cell_ids is None or c.id in cell_ids]
    if not cells:
        return {}
    _, plist, algo = build_group(spec, group, traces)
    if getattr(algo.act, "needs_env_state", False):
        return {c.id: evaluate_cell(out / c.dirname, episodes, seed) for c in cells}
    cfg0 = cells[0].cfg
    seeds = cfg0.num_seeds
    abstract = runner.abstract_states(cfg0, algo, plist[0])
    params = [algo.policy_params(runner.restore_state(out / c.dirname, abstract)[0]) for c in cells]
    flat = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *params)  # leaves [C * S, ...]
    bank = traces[cfg0.scenario]
    built = [runner.build_env(c.cfg, "eval", bank) for c in cells]
    env = built[0][0]
    stacked, axes = stack_env_params([p for _, p in built], seeds)
    base = jax.random.PRNGKey(seed)
    keys = jnp.stack([jax.random.fold_in(base, s) for s in range(seeds)] * len(cells))  # [C * S, 2]
    play = make_episode_runner(env, algo.act, episodes)
    per_slot = jax.device_get(jax.jit(jax.vmap(play, in_axes=(0, axes, 0)))(flat, stacked, keys))
    n_bank = int(bank.num_seeds)
    held_out = cfg0.eval_trace_seeds if n_bank > cfg0.eval_trace_seeds > 0 else 0
    out_sums = {}
    for i, c in enumerate(cells):
        reps = [_summarise({k: np.asarray(v)[i * seeds + s] for k, v in per_slot.items()}) for s in range(seeds)]
        res = {
            "run": str(out / c.dirname), "algo": c.cfg.algo, "scenario": c.cfg.scenario,
            "num_uavs": c.cfg.num_uavs, "episodes_per_replicate": episodes,
            "episode_slots": env.config.episode_slots, "held_out_trace_seeds": held_out, "seed": seed,
            "policies": {"trained": {"replicates": reps, **{m: mean_ci([r[m] for r in reps]) for m in EVAL_METRICS}}},
            "sweep": {"group": group.id, "cells_in_program": len(cells)},
        }
        runner.atomic_write_text(out / c.dirname / "eval.json", json.dumps(res, indent=2) + "\n")
        out_sums[c.id] = summary(res)
    return out_sums
