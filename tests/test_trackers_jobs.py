"""Experiment trackers in sweeps and reproduce jobs (each cell / job logs its own curves and evaluation), and
clear errors before anything is written (an unknown ``--logger``, a missing optional package).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from tracker_files import (
    EVAL,
    SWEEP,
    TINY,
    assert_curves_equal_metrics,
    tb_scalars,
)

from jaxmec.commands import main
from jaxmec.errors import ConfigError
from jaxmec.experiment import trackers
from jaxmec.experiment.config import config_dict, train_config
from jaxmec.experiment.reproduce import jobs as reproduce_jobs
from jaxmec.experiment.reproduce.profiles import PROFILES, Job
from jaxmec.experiment.sweep.run import run_sweep
from jaxmec.experiment.train import train

# wandb's own telemetry imports deprecated opentelemetry modules (nothing of jaxmec's).
pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry:DeprecationWarning")


# ----------------------------------------------------------------------------- sweep and reproduce
def test_sweep_logs_each_cell(tmp_path: Path) -> None:
    pytest.importorskip("tensorboardX")
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SWEEP)
    out = tmp_path / "sw"
    assert main(["sweep", str(cfg), "--out", str(out), "--logger", "tensorboard", "--no-progress"]) == 0
    cells = sorted((out / "cells").iterdir())
    assert len(cells) == 2
    for cell in cells:
        root = cell / "logs" / "tensorboard"
        curves = {s: tb_scalars(root / f"seed_{s}") for s in (0, 1)}
        assert_curves_equal_metrics(curves, cell, rel=1e-6)
        res = json.loads((cell / "eval.json").read_text())
        ev = tb_scalars(root / "eval")
        assert ev["eval/trained/mean_mos"] == [(20, pytest.approx(res["policies"]["trained"]["mean_mos"]["mean"]))]
        assert json.loads((cell / "run.json").read_text())["loggers"] == ["tensorboard"]


def test_reproduce_passes_the_logger_to_every_job(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The logger travels in the args tuple of ``run_job`` (what the pool and Ray get), not in the table's spec."""
    seen = []

    def fake_run_job(out: Path, job: Job, entry: dict, *args: Any) -> tuple[dict, bool]:
        seen.append(args)
        return {**entry, "status": "done"}, True

    monkeypatch.setattr(reproduce_jobs, "run_job", fake_run_job)
    out = tmp_path / "rep"
    reproduce_jobs.run_all(PROFILES["quick"], out, progress=False, logger="tensorboard")
    assert seen and all(a[-1] == "tensorboard" for a in seen)
    assert "logger" not in json.dumps(json.loads((out / "jobs.json").read_text())["spec"])


def test_reproduce_job_logs_training_and_evaluation(tmp_path: Path) -> None:
    pytest.importorskip("tensorboardX")
    over = {
        "algo": "random",
        "scenario": "synthetic",
        "num_seeds": 2,
        "total_steps": 20,
        "updates_per_chunk": 1,
        "checkpoint_every": 1,
        "ppo": {"num_envs": 2},
        "env": {"episode_slots": 5, "num_uavs": 2},
    }
    job = Job(
        name="tiny",
        kind="curve",
        map="synthetic",
        algo="random",
        num_uavs=2,
        reward="mos",
        references=False,
        config=config_dict(train_config(over)),
    )
    entry = {"status": "pending", "kind": "curve", "train_s": None, "eval_s": None}
    entry, finished = reproduce_jobs.run_job(tmp_path, job, entry, 1, False, False, "tensorboard")
    assert finished and entry["status"] == "done"
    rdir = reproduce_jobs.run_dir(tmp_path, job)
    curves = {s: tb_scalars(rdir / "logs" / "tensorboard" / f"seed_{s}") for s in (0, 1)}
    assert_curves_equal_metrics(curves, rdir, rel=1e-6)
    assert "eval/trained/mean_mos" in tb_scalars(rdir / "logs" / "tensorboard" / "eval")


# ----------------------------------------------------------------------------- errors
def _hide(monkeypatch: pytest.MonkeyPatch, package: str) -> None:
    """Make ``jaxmec.extras.require`` find ``package`` missing."""
    import jaxmec.extras

    real = jaxmec.extras.importlib.import_module

    def fake(name: str, *args: Any) -> Any:
        if name.split(".")[0] == package:
            raise ModuleNotFoundError(f"No module named {package!r}")
        return real(name, *args)

    monkeypatch.setattr(jaxmec.extras.importlib, "import_module", fake)


def test_unknown_logger_is_refused_before_anything_is_written(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        main(["train", *TINY, "--out", str(out), "--logger", "mlflow"])
    assert exc.value.code == 2 and "invalid choice: 'mlflow'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--logger: expected one of none, tensorboard, wandb, got 'mlflow'"):
        train(train_config({"algo": "random"}), out, logger="mlflow")
    with pytest.raises(ConfigError, match="--logger"):
        run_sweep(tmp_path / "missing.toml", tmp_path / "sw", logger="mlflow")
    with pytest.raises(ConfigError, match="--logger"):
        reproduce_jobs.run_all(PROFILES["quick"], tmp_path / "rep", logger="mlflow")
    with pytest.raises(ConfigError, match="--logger"):
        trackers.open_tracker("mlflow", out, 1, {})
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(("logger", "package"), [("tensorboard", "tensorboardX"), ("wandb", "wandb")])
def test_missing_package_is_a_clear_error_before_anything_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, logger: str, package: str
) -> None:
    _hide(monkeypatch, package)
    out = tmp_path / "run"
    assert main(["train", *TINY, "--out", str(out), "--logger", logger]) == 2
    err = capsys.readouterr().err
    assert f"--logger {logger} needs the optional package {package!r}" in err
    assert f"pip install 'jaxmec[{logger}]'" in err
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SWEEP)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "sw"), "--logger", logger]) == 2
    assert f"pip install 'jaxmec[{logger}]'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=rf"jaxmec\[{logger}\]"):
        reproduce_jobs.run_all(PROFILES["quick"], tmp_path / "rep", logger=logger)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.toml"]
    # `jaxmec eval` of a run that logged to it: refused before evaluating, unless --no-log.
    out.mkdir()
    (out / "run.json").write_text(json.dumps({"logger": logger, "loggers": [logger]}))
    assert main(["eval", "--run", str(out), *EVAL]) == 2
    err = capsys.readouterr().err
    assert f"pip install 'jaxmec[{logger}]'" in err and "--no-log" in err
    assert main(["eval", "--run", str(out), *EVAL, "--no-log"]) == 2  # now it gets as far as the missing config
    assert "config.json" in capsys.readouterr().err
