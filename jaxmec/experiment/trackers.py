"""Experiment trackers: the training curves, config and evaluation of a run in TensorBoard or W&B.

``jaxmec train --logger tensorboard|wandb`` (also ``jaxmec sweep`` / ``jaxmec reproduce``, one run
folder per cell / job) writes, beside the run's own files::

    RUN/logs/tensorboard/seed_<s>/    one TensorBoard run per training seed (tensorboardX event files)
    RUN/logs/tensorboard/eval/        the evaluation's mean and 95% CI per policy (``jaxmec eval``)
    RUN/logs/wandb/offline-run-*/     one Weights & Biases offline run per training seed (and per
                                      ``jaxmec eval``); upload with ``wandb sync``
    RUN/logs/wandb/jaxmec.json        each seed's W&B run id and the last env step logged

Every (update, seed) row of ``metrics.jsonl`` becomes one point of its seed's curves at
``env_steps`` (vmapped seeds are separate runs, never merged): the algorithm's metrics as
``train/<metric>``, ``update``/``sps``/``wall_time_s`` as ``progress/<key>``; NaN values are
skipped. The config is logged once per seed (TensorBoard: hyper-parameters of the flattened dotted
config plus ``train_seed``, and the JSON as text ``config``; W&B: the nested config plus
``train_seed``). The evaluation logs ``eval/<policy>/<metric>`` (mean) and ``..._ci95`` (the 95%
half-width), each replicate's value to the matching training seed's run, and the printed table.

The packages are optional (``pip install 'jaxmec[tensorboard]'`` / ``'jaxmec[wandb]'``) and imported
only through :func:`jaxmec.extras.require`; :func:`check_logger` runs before anything is written.
The logger is not part of the config: ``run.json`` records ``logger`` (this call's) and ``loggers``
(all used on the run, which ``jaxmec eval`` logs to). On resume TensorBoard's writers purge the
steps after the restored checkpoint (``purge_step``), and W&B continues the same runs (their ids
are kept; ``resume="allow"``) and skips the rows already logged.
"""

from __future__ import annotations

import html
import json
import math
import numbers
import os
import secrets
import string
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from jaxmec.errors import ConfigError
from jaxmec.experiment import rundir
from jaxmec.experiment.evaluate import format_table
from jaxmec.experiment.files import atomic_write_text, read_json
from jaxmec.extras import require

#: The choices of ``--logger``.
LOGGERS: tuple[str, ...] = ("none", "tensorboard", "wandb")
#: ``logger -> the optional package it needs``.
PACKAGES: dict[str, str] = {"tensorboard": "tensorboardX", "wandb": "wandb"}
#: The trackers' folder in a run folder.
LOG_DIR: str = "logs"
#: W&B's per-run-folder state (run ids, last env step logged), in ``RUN/logs/wandb/``.
WANDB_STATE: str = "jaxmec.json"
#: Row keys logged under ``progress/`` (the algorithm's metrics go under ``train/``).
PROGRESS_KEYS: tuple[str, ...] = ("update", "sps", "wall_time_s")
#: Row keys that are not scalars: the seed picks the run, env_steps is the x axis.
INDEX_KEYS: tuple[str, ...] = ("seed", "env_steps")
#: The metrics the TensorBoard hyper-parameter table shows beside the hyper-parameters.
HPARAM_METRICS: tuple[str, ...] = ("train/mean_mos", "train/episode_return", "eval/trained/mean_mos")


class Tracker(Protocol):
    """Where the loop sends a run's rows (:func:`open_tracker` opens one)."""

    def log_rows(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Log metric rows (one per update and seed; keys as ``metrics.jsonl``'s)."""

    def log_eval(self, result: Mapping[str, Any]) -> None:
        """Log an evaluation result (:func:`jaxmec.experiment.evaluate.evaluate_run`'s dict)."""

    def close(self) -> None:
        """Flush and close (idempotent)."""


class NullTracker:
    """``--logger none``: logs nothing."""

    def log_rows(self, rows: Sequence[Mapping[str, Any]]) -> None:
        pass

    def log_eval(self, result: Mapping[str, Any]) -> None:
        pass

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------- helpers
def check_logger(logger: str) -> str:
    """``logger`` if it is one of :data:`LOGGERS` and its package imports; ConfigError otherwise."""
    if logger not in LOGGERS:
        raise ConfigError(f"--logger: expected one of {', '.join(LOGGERS)}, got {logger!r}")
    if logger in PACKAGES:
        require(PACKAGES[logger], f"--logger {logger}")
    return logger


def _finite(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def row_scalars(row: Mapping[str, Any]) -> dict[str, float]:
    """The tagged scalars of a metrics row: ``train/<metric>``, ``progress/<key>``; NaN and None skipped."""
    return {
        (f"progress/{k}" if k in PROGRESS_KEYS else f"train/{k}"): float(v)
        for k, v in row.items()
        if k not in INDEX_KEYS and _finite(v)
    }


def flat_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, bool | int | float | str]:
    """A nested config as dotted keys; values other than bool/int/float/str as JSON text (None: ``null``)."""
    out: dict[str, bool | int | float | str] = {}
    for k, v in config.items():
        if isinstance(v, Mapping):
            out.update(flat_config(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v if isinstance(v, bool | int | float | str) else json.dumps(v)
    return out


def eval_scalars(result: Mapping[str, Any]) -> tuple[dict[str, float], list[dict[str, float]]]:
    """``(aggregate, per replicate)`` of an evaluation result.

    ``aggregate``: ``eval/<policy>/<metric>`` = the mean and ``eval/<policy>/<metric>_ci95`` = the
    95% half-width; ``per replicate[r]``: ``eval/<policy>/<metric>`` = replicate ``r``'s value
    (replicate ``r`` of every policy plays the episodes of training seed ``r``'s replicate).
    """
    agg: dict[str, float] = {}
    reps: list[dict[str, float]] = []
    for pol, row in result["policies"].items():
        for metric, v in row.items():
            if metric == "replicates":
                for r, rep in enumerate(v):
                    reps += [{} for _ in range(r + 1 - len(reps))]
                    reps[r].update({f"eval/{pol}/{m}": float(x) for m, x in rep.items() if _finite(x)})
            elif isinstance(v, Mapping):
                if _finite(v.get("mean")):
                    agg[f"eval/{pol}/{metric}"] = float(v["mean"])
                if _finite(v.get("ci95")):
                    agg[f"eval/{pol}/{metric}_ci95"] = float(v["ci95"])
    return agg, reps


def eval_step(run_dir: Path, result: Mapping[str, Any]) -> int:
    """The env step of the evaluated checkpoint (its update times the run's ``steps_per_update``)."""
    info = rundir.read_run_info(run_dir)
    update = result.get("checkpoint_update")
    if update is None:
        update = info.get("updates_done") or info.get("num_updates") or 0
    return int(update) * int(info.get("steps_per_update") or 1)


def recorded_loggers(run_dir: str | Path) -> list[str]:
    """The trackers a run has logged its training to (``run.json``'s ``loggers``; [] if none)."""
    got = rundir.read_run_info(Path(run_dir)).get("loggers") or []
    return [x for x in got if x in PACKAGES] if isinstance(got, list) else []


def resolve_logger(logger: str | None, run_dir: str | Path, resume: bool) -> str:
    """``logger``, or when it is None the run's last logger on ``resume`` (``run.json``'s ``logger``) else ``none``."""
    if logger is not None:
        return logger
    last = rundir.read_run_info(Path(run_dir)).get("logger") if resume else None
    return last if last in LOGGERS else "none"


def run_info_entries(logger: str, previous: Sequence[str] = ()) -> dict[str, Any]:
    """``run.json``'s entries: ``logger`` (this call's) and ``loggers`` (every one used, in order)."""
    used = list(dict.fromkeys([*previous, logger]))
    return {"logger": logger, "loggers": [x for x in used if x in PACKAGES]}


def _new_id() -> str:
    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


# ----------------------------------------------------------------------------- TensorBoard
class TensorBoardTracker:
    """One tensorboardX ``SummaryWriter`` per training seed, ``RUN/logs/tensorboard/seed_<s>/``.

    ``resume_step``: the env step of the restored checkpoint (a resume): the writers purge later
    steps (``purge_step = resume_step + 1``). The config is written to a seed's folder that has no
    event file yet. ``purpose="eval"`` opens the writers to add the evaluation only.
    """

    def __init__(
        self,
        run_dir: Path,
        num_seeds: int,
        config: Mapping[str, Any],
        resume_step: int | None = None,
        purpose: str = "train",
    ) -> None:
        self.tbx = require("tensorboardX", "--logger tensorboard")
        self.run_dir = Path(run_dir)
        self.root = self.run_dir / LOG_DIR / "tensorboard"
        purge = resume_step + 1 if resume_step is not None and purpose == "train" else None
        # The config goes into a seed's run once: when it is new (also when a resume switches to TensorBoard).
        fresh = [not any((self.root / f"seed_{s}").glob("events.out.tfevents.*")) for s in range(num_seeds)]
        self.writers = [self._writer(f"seed_{s}", purge) for s in range(num_seeds)]
        if purpose == "train":
            hparams = require("tensorboardX.summary", "--logger tensorboard").hparams
            text = "    " + json.dumps(dict(config), indent=2, sort_keys=True).replace("\n", "\n    ")
            for s, w in enumerate(self.writers):
                if not fresh[s]:
                    continue
                for summary in hparams({**flat_config(config), "train_seed": s}, dict.fromkeys(HPARAM_METRICS, 0.0)):
                    w.file_writer.add_summary(summary, 0)
                w.add_text("config", text, 0)
                w.flush()

    def _writer(self, name: str, purge_step: int | None = None) -> Any:
        # The suffix keeps two writers opened in the same second from truncating each other's file
        # (tensorboardX names event files by the second) and sorts them in the order they were opened.
        return self.tbx.SummaryWriter(
            str(self.root / name),
            purge_step=purge_step,
            flush_secs=30,
            filename_suffix=f".{time.time_ns()}.{os.getpid()}",
        )

    def log_rows(self, rows: Sequence[Mapping[str, Any]]) -> None:
        for row in rows:
            w = self.writers[int(row["seed"])]
            for tag, v in row_scalars(row).items():
                w.add_scalar(tag, v, int(row["env_steps"]))

    def log_eval(self, result: Mapping[str, Any]) -> None:
        step = eval_step(self.run_dir, result)
        agg, reps = eval_scalars(result)
        for w, rep in zip(self.writers, reps, strict=False):
            for tag, v in rep.items():
                w.add_scalar(tag, v, step)
        w = self._writer("eval")
        try:
            for tag, v in agg.items():
                w.add_scalar(tag, v, step)
            w.add_text("eval/table", "    " + format_table(dict(result)).replace("\n", "\n    "), step)
        finally:
            w.close()

    def close(self) -> None:
        for w in self.writers:
            w.close()
        self.writers = []


# ----------------------------------------------------------------------------- Weights & Biases
class WandbTracker:
    """One W&B run per training seed (offline unless ``$WANDB_MODE`` says otherwise), ``RUN/logs/wandb/``.

    The runs of a run folder form a group named after the folder; seed ``s``'s run is
    ``<folder>-seed<s>``. Their ids are kept in ``RUN/logs/wandb/jaxmec.json`` with the last env
    step logged, so that a resume (``resume_step`` given) or ``jaxmec eval`` (``purpose="eval"``)
    continues the same runs and recomputed rows are not logged twice.
    """

    def __init__(
        self,
        run_dir: Path,
        num_seeds: int,
        config: Mapping[str, Any],
        resume_step: int | None = None,
        purpose: str = "train",
    ) -> None:
        self.wandb = require("wandb", "--logger wandb")
        self.run_dir = Path(run_dir)
        self.config = dict(config)
        self.group = self.run_dir.resolve().name
        self.state_path = self.run_dir / LOG_DIR / "wandb" / WANDB_STATE
        state = self._state() if (resume_step is not None or purpose == "eval") else {}
        ids = state.get("run_ids")
        if not (isinstance(ids, list) and len(ids) == num_seeds):
            ids, state = [_new_id() for _ in range(num_seeds)], {}
        self.ids: list[str] = ids
        self.logged = int(state.get("logged_env_steps", -1))
        self.runs = [
            self._init(ids[s], f"{self.group}-seed{s}", {**self.config, "train_seed": s}, "train")
            for s in range(num_seeds)
        ]
        if not state:
            self._save_state()

    def _state(self) -> dict[str, Any]:
        if not self.state_path.is_file():
            return {}
        got = read_json(self.state_path, "W&B state file")
        return got if isinstance(got, dict) else {}

    def _save_state(self) -> None:
        atomic_write_text(
            self.state_path,
            json.dumps({"group": self.group, "run_ids": self.ids, "logged_env_steps": self.logged}, indent=2) + "\n",
        )

    def _init(self, run_id: str, name: str, config: dict[str, Any], job_type: str) -> Any:
        wandb = self.wandb
        self.state_path.parent.mkdir(parents=True, exist_ok=True)
        run = wandb.init(
            project=None if os.environ.get("WANDB_PROJECT") else "jaxmec",
            mode=None if os.environ.get("WANDB_MODE") else "offline",
            dir=str(self.run_dir / LOG_DIR),
            group=self.group,
            name=name,
            id=run_id,
            job_type=job_type,
            config=config,
            reinit="create_new",
            resume="allow",
            settings=wandb.Settings(
                silent=True, console="off", disable_git=True, save_code=False, disable_job_creation=True
            ),
        )
        run.define_metric("env_steps")
        run.define_metric("*", step_metric="env_steps")
        return run

    def log_rows(self, rows: Sequence[Mapping[str, Any]]) -> None:
        new = [r for r in rows if int(r["env_steps"]) > self.logged]
        for row in new:
            # W&B's own step is the update (monotonic over resumes); the charts' x axis is env_steps.
            self.runs[int(row["seed"])].log(
                {"env_steps": int(row["env_steps"]), **row_scalars(row)}, step=int(row["update"])
            )
        if new:
            self.logged = max(self.logged, *(int(r["env_steps"]) for r in new))
            self._save_state()

    def log_eval(self, result: Mapping[str, Any]) -> None:
        step = eval_step(self.run_dir, result)
        agg, reps = eval_scalars(result)
        for run, rep in zip(self.runs, reps, strict=False):
            run.summary.update({**rep, "eval/env_steps": step})
        info = {k: result.get(k) for k in ("episodes_per_replicate", "seed", "checkpoint_update")}
        run = self._init(_new_id(), f"{self.group}-eval", {**self.config, "eval": info}, "eval")
        try:
            rows = [
                [pol, m, v["mean"], v.get("ci95"), v.get("n")]
                for pol, row in result["policies"].items()
                for m, v in row.items()
                if isinstance(v, Mapping)
            ]
            table = self.wandb.Table(columns=["policy", "metric", "mean", "ci95", "n"], data=rows)
            text = self.wandb.Html(f"<pre>{html.escape(format_table(dict(result)))}</pre>")
            run.log({"env_steps": step, **agg, "eval/table": table, "eval/text": text})
            run.summary.update(agg)
        finally:
            run.finish()

    def close(self) -> None:
        for run in self.runs:
            run.finish()
        self.runs = []


# ----------------------------------------------------------------------------- the factory
def open_tracker(
    logger: str,
    run_dir: str | Path,
    num_seeds: int,
    config: Mapping[str, Any],
    resume_step: int | None = None,
    purpose: str = "train",
) -> Tracker:
    """The tracker of ``logger`` (one of :data:`LOGGERS`) for a run folder of ``num_seeds`` seeds.

    ``config``: the nested config (``config.json``'s dict). ``resume_step``: the env step of the
    restored checkpoint when resuming (None for a new run). ``purpose``: ``train`` or ``eval``
    (append an evaluation to the run's existing tracker files).
    """
    check_logger(logger)
    if purpose not in ("train", "eval"):
        raise ValueError(f"open_tracker: purpose must be 'train' or 'eval', got {purpose!r}")
    if logger == "none":
        return NullTracker()
    cls = TensorBoardTracker if logger == "tensorboard" else WandbTracker
    return cls(Path(run_dir), num_seeds, config, resume_step, purpose)


def log_eval_to_run(run_dir: str | Path, result: Mapping[str, Any], loggers: Sequence[str] | None = None) -> list[str]:
    """Log ``result`` to the run's trackers (``loggers``, default :func:`recorded_loggers`); returns them."""
    run_dir = Path(run_dir)
    loggers = recorded_loggers(run_dir) if loggers is None else [x for x in loggers if x != "none"]
    if not loggers:
        return []
    config = read_json(run_dir / "config.json", "run directory")
    for logger in loggers:
        tracker = open_tracker(logger, run_dir, int(config["num_seeds"]), config, purpose="eval")
        try:
            tracker.log_eval(result)
        finally:
            tracker.close()
    return list(loggers)
