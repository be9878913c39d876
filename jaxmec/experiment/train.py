"""Train (or continue) one run folder: ``jaxmec train``.

:func:`train` checks the run folder and builds the :class:`~jaxmec.experiment.experiment.Experiment`
before anything is written (bad input, an over-large run and a folder that is not empty are
refused first), then creates the folder, takes its lock, restores the newest good checkpoint on
``resume`` (the result equals an uninterrupted run) and hands over to the one training loop,
:func:`jaxmec.experiment.loop.train_loop`, with the device layout of ``--devices``/``--shard``.
A diverged run raises :class:`~jaxmec.errors.TrainingError` (the last good checkpoint is kept).
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, TrainingError
from jaxmec.experiment import devices, loop, machine, programs, rundir, storage, trackers
from jaxmec.experiment.config import TrainConfig, config_dict, save_json
from jaxmec.experiment.experiment import Experiment
from jaxmec.experiment.memory import check_memory, estimate_memory
from jaxmec.sim.params import EnvParams


def run_info(exp: Experiment) -> dict[str, Any]:
    """The facts of a run's ``run.json`` (its status is added by the loop)."""
    algo = exp.algo
    return {
        "algo": algo.name,
        "describe": algo.describe,
        "num_updates": algo.num_updates,
        "steps_per_update": algo.steps_per_update,
        "num_agents": exp.env.num_agents,
        "num_actions": exp.env.num_actions,
        "metric_names": list(algo.metric_names),
        "versions": rundir.versions(),
        "host": machine.cpu_details(),
    }


def schedule_of(cfg: TrainConfig, num_updates: int, stop_after: int | None = None) -> loop.Schedule:
    """The loop's :class:`~jaxmec.experiment.loop.Schedule` from a training config."""
    return loop.Schedule(num_updates, cfg.updates_per_chunk, cfg.checkpoint_every, cfg.keep_checkpoints, stop_after)


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    memory_limit: str | int | None = None,
    num_devices: int | None = None,
    shard: str = "auto",
    logger: str | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Train (or continue) a run in ``out_dir``; returns a summary dict.

    ``command``: the command line of this call (``jaxmec train ...``), appended to ``run.json``'s ``commands``
    (the first is the one that started the run); ``jaxmec export`` copies them into the policy's manifest.

    ``num_devices``/``shard``: how many devices (default all of ``jax.devices()``) and which axes to
    shard (``auto``, ``env``, ``seed``, ``none``); see :mod:`jaxmec.experiment.devices`.
    ``logger``: the experiment tracker (``none``, ``tensorboard``, ``wandb``; see
    :mod:`jaxmec.experiment.trackers`), not part of the config: a resume may change it; None = the
    run's last logger on ``resume`` (``run.json``), else ``none``.
    ``stop_after``: stop after this many updates *in this call* (a checkpoint is written there);
    ``--resume`` continues. ``resume`` with a larger ``cfg.total_steps`` than the saved run's
    *extends* it (finished or not): training continues from the newest good checkpoint up to the
    new budget, ``config.json`` takes the new ``total_steps`` and ``run.json`` lists the extension
    (``extensions``: from/to ``total_steps``, ``at_update``). The schedules that depend on the budget
    (PPO's linearly annealed learning rate, the imitation horizon) are those of the new budget from
    the resume point on: the learning rate at update ``u`` is ``lr * (1 - u / U_new)``, so it steps up
    from its value at the old end (0 for a finished run) to ``lr * (1 - U_old / U_new)`` and anneals
    to 0 at the new end; Q-learning's epsilon schedule counts iterations and is unchanged.
    ``memory_limit``: bytes (or ``"8G"``, ``"none"``), see
    :func:`jaxmec.experiment.memory.memory_limit`. The summary has ``interrupted`` = the signal's
    name when SIGINT/SIGTERM stopped the run (after a checkpoint).
    """
    out_dir = Path(out_dir)
    if stop_after is not None and stop_after < 1:
        raise ConfigError(f"--stop-after-updates: expected a positive integer, got {stop_after}")
    # Everything that can fail on bad input happens before anything is written.
    logger = trackers.resolve_logger(logger, out_dir, resume)
    trackers.check_logger(logger)
    cfg = rundir.check_run_dir(out_dir, cfg, resume, overwrite)
    extension = rundir.extension_of(out_dir, cfg) if resume else None
    exp = Experiment.build(cfg)
    check_memory(estimate_memory(exp.cfg, exp.env, exp.env_params, exp.algo, exp.abstract_state), memory_limit)
    layout = devices.make_layout(
        cfg.num_seeds, cfg.ppo.num_envs, shard, num_devices, devices.env_shardable(exp.abstract_state)
    )
    primary = devices.is_primary()
    if primary:
        storage.warn_if_short(out_dir, estimate_run_bytes(exp))
    devices.barrier("jaxmec-run-dir-checked")  # every process checked before process 0 writes
    if not resume and primary:
        _create_run_dir(out_dir, exp, overwrite)
    devices.barrier("jaxmec-run-dir-created")
    with rundir.run_lock(out_dir) if primary else contextlib.nullcontext():
        return _train_locked(exp, out_dir, resume, progress, stop_after, layout, logger, extension, command)


def initial_state_and_first_chunk(
    exp: Experiment,
    schedule: loop.Schedule,
    layout: devices.Layout,
    shardings: Any,
    abstract: Any,
    env_params: EnvParams,
) -> tuple[Any, dict[int, Any]]:
    """A new run's initial state and its first chunk's program (``{chunk size: compiled}``), the two compiled
    at the same time (:func:`jaxmec.experiment.programs.compile_concurrently`): the same programs and results,
    2-4 s sooner on 2 cores (XLA's compile of one program already keeps part of the second core busy).
    ``abstract``: the state's shapes (and shardings, when ``layout`` has a mesh)."""
    init_fn, init_args = exp.init_program(out_shardings=shardings)
    k = loop.chunk_size(schedule, 0, loop.target_update(schedule, 0))
    if k <= 0:
        return init_fn(*init_args), {}
    got = programs.compile_concurrently(
        {
            "init": programs.Program(init_fn, init_args),
            "chunk": programs.Program(loop.jit_chunk(exp.algo, k, layout, shardings), (abstract, env_params)),
        }
    )
    return got["init"](*init_args), {k: got["chunk"]}


def estimate_run_bytes(exp: Experiment) -> int:
    """The run folder's size at its largest (:func:`jaxmec.experiment.storage.estimate_run_bytes`): the kept
    checkpoints of the training state and one metrics row per update and seed."""
    cfg, n_up = exp.cfg, exp.algo.num_updates
    n_ckpt = n_up // cfg.checkpoint_every + 1 if cfg.checkpoint_every else 1
    return storage.estimate_run_bytes(
        storage.state_bytes(exp.abstract_state), cfg.keep_checkpoints, n_ckpt, n_up * cfg.num_seeds
    )


def _create_run_dir(out_dir: Path, exp: Experiment, overwrite: bool) -> None:
    """:func:`jaxmec.experiment.rundir.create_run_dir`; a folder the storage refuses is a `StorageError`."""
    try:
        rundir.create_run_dir(out_dir, exp.cfg, overwrite)
    except OSError as exc:
        cause = storage.storage_cause(exc)
        if cause is None:
            raise
        need = storage.state_bytes(exp.abstract_state)
        raise storage.storage_error(out_dir, cause, need, 0, started=False) from exc


def _train_locked(
    exp: Experiment,
    out_dir: Path,
    resume: bool,
    progress: bool,
    stop_after: int | None,
    layout: devices.Layout,
    logger: str = "none",
    extension: dict[str, int] | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    cfg, algo = exp.cfg, exp.algo
    primary = devices.is_primary()
    before = rundir.read_run_info(out_dir) if resume else {}
    extensions = list(before.get("extensions", []))
    commands = [*before.get("commands", []), *([command] if command else [])]
    if extension is not None:
        # Under the lock, after every check: the run's budget becomes the new one (see :func:`train`).
        if primary:
            save_json(cfg, out_dir / "config.json")
    sharded = layout.mesh is not None
    abstract, env_params, shardings = exp.abstract_state, exp.env_params, None
    if sharded:
        shardings = devices.state_shardings(abstract, layout)
        abstract = devices.with_shardings(abstract, shardings)
        env_params = devices.put_replicated(env_params, layout)
    state, done, rows = _resume_point(exp, out_dir, abstract) if resume else (None, 0, [])
    schedule = schedule_of(cfg, algo.num_updates, stop_after)
    compiled: dict[int, Any] = {}
    if state is None:  # new run, or crashed before the first checkpoint: start over
        state, compiled = initial_state_and_first_chunk(exp, schedule, layout, shardings, abstract, env_params)
    if extension is not None:
        extensions.append({**extension, "at_update": done})
    info = _loop_info(exp, out_dir, layout, logger, resume, extensions)
    if commands:
        info["commands"] = commands
    tracker = trackers.open_tracker(
        logger if primary else "none",
        out_dir,
        cfg.num_seeds,
        config_dict(cfg),
        resume_step=done * algo.steps_per_update if resume else None,
    )
    result = loop.train_loop(
        algo,
        [loop.RunState(out_dir, rows, tracker=tracker)],
        state,
        env_params,
        schedule,
        cfg.num_seeds,
        done,
        info,
        layout=layout,
        shardings=shardings,
        progress=progress,
        compiled=compiled,
    )
    return _summary(result, out_dir, algo.num_updates, cfg.num_seeds)


def _resume_point(exp: Experiment, out_dir: Path, abstract: Any) -> tuple[Any, int, list[dict[str, Any]]]:
    """``(state or None, updates done, metrics rows)`` to resume ``out_dir`` from: its newest checkpoint that
    restores (stale temporaries removed, corrupt ones moved aside) and its rows up to it (the later ones are
    recomputed; the metrics files are rewritten)."""
    primary = devices.is_primary()
    state, done = None, 0
    if primary:
        rundir.remove_stale_temps(out_dir)
    restored = rundir.restore_latest_good(out_dir, abstract, move_corrupt=primary)
    if restored is not None:
        state, done = restored
    # Rows after the restored checkpoint are recomputed: drop them, keep one row per (update, seed).
    rows = rundir.rows_up_to(out_dir, done)
    missing = done * exp.cfg.num_seeds - len(rows)
    if missing > 0:
        print(
            f"jaxmec: warning: {out_dir / 'metrics.jsonl'} lacks {missing} row(s) up to update "
            f"{done}; they are not recomputed",
            file=sys.stderr,
        )
    if primary:
        rundir.write_metrics(out_dir, rows, rundir.csv_columns(exp.algo.metric_names))
    devices.barrier("jaxmec-resume-prepared")
    return state, done, rows


def _loop_info(
    exp: Experiment, out_dir: Path, layout: devices.Layout, logger: str, resume: bool, extensions: list[Any]
) -> dict[str, Any]:
    """The facts the loop writes to ``run.json``: :func:`run_info`, the budget extensions, the device layout
    and the experiment trackers."""
    info = run_info(exp)
    if extensions:
        info["extensions"] = extensions
    if layout.mesh is not None:
        info["layout"] = layout.describe()
    info.update(trackers.run_info_entries(logger, trackers.recorded_loggers(out_dir) if resume else ()))
    return info


def _summary(result: loop.LoopResult, out_dir: Path, num_updates: int, num_seeds: int) -> dict[str, Any]:
    """What :func:`train` returns (TrainingError when the run diverged)."""
    run = result.runs[0]
    if run.status == "failed":
        raise TrainingError(run.error or "training diverged")
    last = run.rows[-num_seeds:] if run.rows else []
    summary: dict[str, Any] = {
        "out_dir": str(out_dir),
        "updates": result.updates,
        "num_updates": num_updates,
        "mean_mos": float(np.nanmean([r["mean_mos"] for r in last])) if last else float("nan"),
        "wall_time_s": run.rows[-1]["wall_time_s"] if run.rows else 0.0,
    }
    if result.interrupted and result.signum is not None:
        summary["interrupted"] = result.interrupted
        summary["signal"] = int(result.signum)
    return summary
