"""What is knowing the next frame worth? The lookahead planner given three kinds of knowledge of the vehicles.

Usage::

    python benchmarks/planner_information.py [--scenarios grid10,berlin] [--uavs 5,10] [--episodes 32]
        [--out benchmarks/results/planner_information.json]

A learner chooses its move from an observation of the frame just played, while the slot it moves into plays the
*next* frame (``dt`` = 10 s later on the shipped maps, where a vehicle drives ~65-80 m, more than a raster cell).
This script measures how much of the oracle's gain the movement-limited lookahead planner
(:func:`jaxmec.agents.oracle.lookahead_actions`, one pass of coordinate ascent on the slot's true total MOS)
reaches when it knows:

* ``lookahead`` (next frame): the true positions of the frame about to be played, as in ``jaxmec eval`` (a
  reference no mover can fly);
* ``lookahead_current``: the true positions of the current frame, exactly (what a mover with perfect knowledge
  of the present could know; far more than the learner's 50 m raster shows);
* ``lookahead_extrapolated``: the current frame moved one slot ahead by each vehicle's last displacement,
  ``x(t+1) ~ 2 x(t) - x(t-1)`` (the same vehicle id in both frames; a vehicle seen once stays where it is), i.e.
  constant-velocity motion prediction from the last two frames.

Every row plays the evaluation's episodes (held-out trace seed, ``--episodes`` per replicate, 4 replicates,
``jaxmec eval``'s seed), so the shares compare with every learner's in docs/training.md. The greedy heuristic
is played too, as the usual reference.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import machine_info, print_table, write_json  # noqa: E402

from jaxmec.agents import oracle  # noqa: E402
from jaxmec.agents.reference import greedy_targets, make_greedy_policy  # noqa: E402
from jaxmec.experiment.config import TrainConfig  # noqa: E402
from jaxmec.experiment.evaluate import add_oracle_references, evaluate_policies  # noqa: E402
from jaxmec.experiment.experiment import Experiment  # noqa: E402
from jaxmec.sim.params import map_view  # noqa: E402

#: ``jaxmec eval``'s defaults: the same episodes as every table of docs/training.md.
EVAL_SEED = 12345
REPLICATES = 4


def extrapolated_trace_params(params: Any) -> Any:
    """``params`` whose trace frame ``f`` holds what is known at frame ``f - 1``, moved one slot ahead.

    Frame ``f`` of the result: the vehicles present at ``f - 1``, at ``2 x(f-1) - x(f-2)`` where the slot held the
    same vehicle at ``f - 2`` (clipped to the area), else at ``x(f-1)``. Frame 0 is the true frame 0 (nothing is
    known before it). A planner reading frame ``t + 1`` of these params thus sees a constant-velocity prediction
    made from frames ``t - 1`` and ``t``.
    """
    tr = params.trace
    p, pr, vid = np.asarray(tr.positions), np.asarray(tr.present), np.asarray(tr.vehicle_ids)
    if p.ndim != 4:
        raise SystemExit("planner_information.py: expected a single-map trace bank (positions [S, T, M, 2])")
    fp, fpr = p.copy(), pr.copy()
    fp[:, 1:], fpr[:, 1:] = p[:, :-1], pr[:, :-1]
    same = (vid[:, 1:-1] == vid[:, :-2]) & pr[:, 1:-1] & pr[:, :-2]  # [S, T-2, M]
    ahead = np.clip(2.0 * p[:, 1:-1] - p[:, :-2], 0.0, np.asarray(tr.area))
    fp[:, 2:] = np.where(same[..., None], ahead, p[:, 1:-1])
    return params.replace(trace=tr.replace(positions=jnp.asarray(fp, jnp.float32), present=jnp.asarray(fpr)))


def extrapolating_planner(cfg: Any, predicted: Any) -> Any:
    """The lookahead planner reading ``predicted``'s frame ``t + 1`` (see :func:`extrapolated_trace_params`); its
    ties break toward the greedy heuristic's targets on the true current frame, as the planner's do."""
    k_eval = jax.random.PRNGKey(0)

    def act(policy_params: Any, obs: Any, env_state: Any, env_params: Any, key: Any) -> Any:
        seed, frame = env_state.trace_seed, env_state.start_frame + env_state.t
        view = map_view(env_params, seed)
        tie = greedy_targets(
            cfg, env_state.uav_cell, view.trace.positions[seed, frame], view.trace.present[seed, frame], view
        )
        return oracle.lookahead_actions(cfg, k_eval, env_state.uav_cell, seed, frame + 1, predicted, tie)

    return act


def measure(scenario: str, uavs: int, episodes: int) -> dict[str, Any]:
    """The rows of one map and fleet size (``add_oracle_references`` adds oracle, lookahead and BS only)."""
    base = TrainConfig()
    exp = Experiment.build(
        dataclasses.replace(base, scenario=scenario, env=dataclasses.replace(base.env, num_uavs=uavs))
    )
    env, params = exp.eval_env
    cfg = env.config
    policies = {
        "greedy": (make_greedy_policy(cfg), [None] * REPLICATES),
        "lookahead_current": (oracle.make_lookahead_policy(cfg, reads_next_frame=False), [None] * REPLICATES),
        "lookahead_extrapolated": (extrapolating_planner(cfg, extrapolated_trace_params(params)), [None] * REPLICATES),
    }
    t0 = time.perf_counter()
    res = evaluate_policies(env, params, policies, episodes, EVAL_SEED)
    add_oracle_references(env, params, res, episodes, EVAL_SEED, REPLICATES)
    return {
        "scenario": scenario,
        "uavs": uavs,
        "episodes_per_replicate": episodes,
        "held_out_trace_seeds": exp.held_out_trace_seeds,
        "wall_s": round(time.perf_counter() - t0, 1),
        "policies": {
            k: {"mean_mos": v["mean_mos"], "share_of_oracle_gain": v["share_of_oracle_gain"]} for k, v in res.items()
        },
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default="grid10,berlin")
    ap.add_argument("--uavs", default="5,10")
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--out", default="benchmarks/results/planner_information.json")
    args = ap.parse_args(argv)
    cases = [measure(s, int(n), args.episodes) for s in args.scenarios.split(",") for n in args.uavs.split(",")]
    order = ("greedy", "lookahead_extrapolated", "lookahead_current", "lookahead", "oracle")
    rows = [
        {
            "map": c["scenario"],
            "N": c["uavs"],
            "policy": k,
            "mean MOS": f"{c['policies'][k]['mean_mos']['mean']:.4f} +- {c['policies'][k]['mean_mos']['ci95']:.4f}",
            "share": f"{c['policies'][k]['share_of_oracle_gain']['mean']:.3f} +- "
            f"{c['policies'][k]['share_of_oracle_gain']['ci95']:.3f}",
        }
        for c in cases
        for k in order
    ]
    print_table(rows, ["map", "N", "policy", "mean MOS", "share"])
    print("wrote", write_json(args.out, {"machine": machine_info(), "cases": cases}))


if __name__ == "__main__":
    main()
