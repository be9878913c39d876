"""Evaluation of a group's cells in one compiled program (the same numbers as ``jaxmec eval``'s ``trained`` row).

For each cell, seed ``s``'s policy plays ``episodes`` episodes on the held-out trace seeds with the
episode draws of replicate ``s`` (``fold_in(PRNGKey(seed), s)``), exactly as
:func:`jaxmec.experiment.evaluate.evaluate_run` does for its ``trained`` policy; here the ``C * S``
(cell, seed) replicas are vmapped through :func:`jaxmec.experiment.evaluate.make_episode_runner`
with the cells' eval ``EnvParams`` stacked (:func:`jaxmec.experiment.sweep.train.stack_env_params`),
so a group compiles one evaluation program instead of one per cell. Every policy receives the env
params as an argument (the one policy signature), so the greedy heuristic vmaps like the learners.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.experiment import rundir, trackers
from jaxmec.experiment.evaluate import make_episode_runner, replicate_table, summarise
from jaxmec.experiment.files import atomic_write_text
from jaxmec.experiment.loop import concat_replicas
from jaxmec.experiment.sweep.spec import Group, SweepSpec
from jaxmec.experiment.sweep.train import build_group, stack_env_params

#: Eval metrics shown per cell in the results tables (of the trained policy), mean and 95% CI across seeds.
RESULT_METRICS: tuple[str, ...] = ("mean_mos", "offloading_rate", "uavs_offloading")


def summary(res: dict[str, Any]) -> dict[str, Any]:
    """``{metric: {"mean", "ci95", "n"}}`` of an eval result's ``trained`` policy."""
    pol = res["policies"]["trained"]
    return {m: {k: pol[m][k] for k in ("mean", "ci95", "n")} for m in RESULT_METRICS}


def evaluate_group(
    spec: SweepSpec,
    group: Group,
    out: Path,
    banks: dict[str, Any],
    episodes: int,
    seed: int,
    cell_ids: set[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Evaluate the group's cells (those in ``cell_ids``, default all); ``{cell id: summary}``.

    Writes each cell's ``eval.json`` in the format of ``jaxmec eval`` (``policies.trained`` only) and logs it
    to the cell's experiment trackers, as ``jaxmec eval`` does.
    """
    chosen = [i for i, c in enumerate(group.cells) if cell_ids is None or c.id in cell_ids]
    if not chosen:
        return {}
    gb = build_group(spec, group, banks)
    exp = gb.exp
    seeds = exp.cfg.num_seeds
    cells = [group.cells[i] for i in chosen]
    states = [rundir.load_trained_state(out / c.dirname, exp.abstract_state)[0] for c in cells]
    flat = exp.algo.policy_params(concat_replicas(states))  # leaves [C * S, ...]
    env = exp.eval_env[0]
    stacked, axes = stack_env_params([gb.eval_params[i] for i in chosen], seeds)
    base = jax.random.PRNGKey(seed)
    keys = jnp.stack([jax.random.fold_in(base, s) for s in range(seeds)] * len(cells))  # [C * S, 2]
    play = make_episode_runner(env, exp.algo.policy, episodes)
    per_slot = jax.device_get(jax.jit(jax.vmap(play, in_axes=(0, axes, 0)))(flat, stacked, keys))
    out_sums = {}
    for i, c in enumerate(cells):
        reps = [summarise({k: np.asarray(v)[i * seeds + s] for k, v in per_slot.items()}) for s in range(seeds)]
        res = {
            "run": str(out / c.dirname),
            "algo": c.cfg.algo,
            "scenario": c.cfg.scenario,
            "num_uavs": c.cfg.num_uavs,
            "episodes_per_replicate": episodes,
            "episode_slots": env.config.episode_slots,
            "held_out_trace_seeds": exp.held_out_trace_seeds,
            "seed": seed,
            "policies": {"trained": replicate_table(reps)},
            "sweep": {"group": group.id, "cells_in_program": len(cells)},
        }
        atomic_write_text(out / c.dirname / "eval.json", json.dumps(res, indent=2) + "\n")
        trackers.log_eval_to_run(out / c.dirname, res)  # to the cell's experiment trackers (run.json's loggers)
        out_sums[c.id] = summary(res)
    return out_sums
