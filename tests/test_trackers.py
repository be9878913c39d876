"""Experiment trackers (``--logger tensorboard|wandb``): the written files read back, one curve per seed equal
to ``metrics.jsonl``, the config, the evaluation, resume without duplicated steps, and clear errors.
The sweep, reproduce and error cases are in test_trackers_jobs.py; the file readers in tracker_files.py.

TensorBoard event files are TFRecords (uint64 length, masked CRC-32C of it, the payload, its masked CRC-32C)
of ``Event`` protos; a W&B offline run's ``run-<id>.wandb`` is a LevelDB-style log (7-byte header, 32 KiB
blocks of chunks with a CRC-32, a uint16 length and a type) of ``Record`` protos. Both are parsed here.
"""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path

import pytest
from tracker_files import (
    EVAL,
    STEPS_PER_UPDATE,
    TINY,
    assert_curves_equal_metrics,
    tb_events,
    tb_hparams,
    tb_scalars,
    tb_texts,
    wandb_runs,
)

from jaxmec.commands import main
from jaxmec.commands.train import LOGGERS as CLI_LOGGERS
from jaxmec.experiment import trackers

# wandb's own telemetry imports deprecated opentelemetry modules (nothing of jaxmec's).
pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry:DeprecationWarning")


# ----------------------------------------------------------------------------- runs
def _split_run(out: Path, logger: str) -> Path:
    """Train 3 updates, lose checkpoint 3 (as if killed after update 3 was logged), resume to 4, evaluate."""
    assert main(["train", *TINY, "--out", str(out), "--logger", logger, "--stop-after-updates", "3"]) == 0
    shutil.rmtree(out / "checkpoints" / "3")
    # W&B's resume names its logger; TensorBoard's does not: --resume keeps the run's last logger.
    again = ["--logger", logger] if logger == "wandb" else []
    assert main(["train", *TINY, "--out", str(out), *again, "--resume"]) == 0
    assert main(["eval", "--run", str(out), *EVAL]) == 0
    return out


@pytest.fixture(scope="module")
def tb_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("tensorboardX")
    return _split_run(tmp_path_factory.mktemp("tb") / "run", "tensorboard")


@pytest.fixture(scope="module")
def wandb_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("wandb")
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("WANDB_MODE", raising=False)  # offline, whatever the environment says
        mp.delenv("WANDB_PROJECT", raising=False)
        return _split_run(tmp_path_factory.mktemp("wb") / "run", "wandb")


def test_cli_choices_are_the_trackers() -> None:
    assert CLI_LOGGERS == trackers.LOGGERS


def test_tensorboard_one_curve_per_seed_equal_to_metrics(tb_run: Path) -> None:
    root = tb_run / "logs" / "tensorboard"
    assert sorted(p.name for p in root.iterdir()) == ["eval", "seed_0", "seed_1"]
    curves = {s: tb_scalars(root / f"seed_{s}") for s in (0, 1)}
    assert_curves_equal_metrics(curves, tb_run, rel=1e-6)  # TensorBoard keeps float32
    assert curves[0]["train/mean_mos"] != curves[1]["train/mean_mos"]  # the seeds are not merged
    info = json.loads((tb_run / "run.json").read_text())
    assert info["logger"] == "tensorboard" and info["loggers"] == ["tensorboard"]


def test_tensorboard_resume_purges_the_recomputed_steps(tb_run: Path) -> None:
    seed0 = tb_run / "logs" / "tensorboard" / "seed_0"
    raw = [st for st, _ in tb_scalars(seed0, purge=False)["train/mean_mos"]]
    assert raw == [10, 20, 30, 30, 40]  # update 3 written twice (before the loss and after the resume) ...
    shown = [st for st, _ in tb_scalars(seed0)["train/mean_mos"]]
    assert shown == [10, 20, 30, 40]  # ... but the resumed writer purges steps > 20, the restored checkpoint's


def test_tensorboard_config_as_hparams_and_text(tb_run: Path) -> None:
    cfg = json.loads((tb_run / "config.json").read_text())
    for s in (0, 1):
        run = tb_run / "logs" / "tensorboard" / f"seed_{s}"
        hp = tb_hparams(run)
        assert hp["algo"] == "random" and hp["num_seeds"] == 2 and hp["env.num_uavs"] == 2
        assert hp["env.episode_slots"] == 5 and hp["train_seed"] == s
        assert hp["env_params.deployment_cells"] == "null"  # non-scalars as JSON text
        texts = tb_texts(run)
        assert json.loads(texts["config/text_summary"]) == cfg
        assert len([e for e in tb_events(run) if any(v.tag == "config/text_summary" for v in e.summary.value)]) == 1


def test_tensorboard_eval_scalars(tb_run: Path) -> None:
    res = json.loads((tb_run / "eval.json").read_text())
    trained = res["policies"]["trained"]
    step = res["checkpoint_update"] * STEPS_PER_UPDATE
    ev = tb_scalars(tb_run / "logs" / "tensorboard" / "eval")
    assert ev["eval/trained/mean_mos"] == [(step, pytest.approx(trained["mean_mos"]["mean"], rel=1e-6))]
    assert ev["eval/trained/mean_mos_ci95"] == [(step, pytest.approx(trained["mean_mos"]["ci95"], rel=1e-6))]
    assert "eval/trained/offloading_rate" in ev
    for s in (0, 1):
        curves = tb_scalars(tb_run / "logs" / "tensorboard" / f"seed_{s}")
        assert curves["eval/trained/mean_mos"] == [
            (step, pytest.approx(trained["replicates"][s]["mean_mos"], rel=1e-6))
        ]
    table = tb_texts(tb_run / "logs" / "tensorboard" / "eval")["eval/table/text_summary"]
    assert "trained" in table and "mean_mos" in table


def test_wandb_one_run_per_seed_equal_to_metrics(wandb_run: Path) -> None:
    runs = wandb_runs(wandb_run / "logs")
    state = json.loads((wandb_run / "logs" / "wandb" / trackers.WANDB_STATE).read_text())
    assert state["group"] == "run" and len(state["run_ids"]) == 2
    train_runs = {rid: r for rid, r in runs.items() if r["job_type"] == "train"}
    assert sorted(train_runs) == sorted(state["run_ids"])  # the resume and the eval continued the same runs
    curves = {}
    for s, rid in enumerate(state["run_ids"]):
        r = runs[rid]
        assert r["name"] == f"run-seed{s}" and r["group"] == "run"
        assert len(r["folders"]) == 3  # training, its resume, the evaluation
        assert r["config"]["train_seed"] == s and r["config"]["num_seeds"] == 2
        assert r["config"]["env"]["num_uavs"] == 2 and r["config"]["algo"] == "random"
        rows = [h for h in r["history"] if "env_steps" in h]
        assert [h["_step"] for h in rows] == [1, 2, 3, 4]  # the recomputed update 3 is not logged again
        curves[s] = defaultdict(list)
        for h in rows:
            for k, v in h.items():
                if k.startswith(("train/", "progress/")):
                    curves[s][k].append((h["env_steps"], v))
    assert_curves_equal_metrics(curves, wandb_run, rel=0.0)  # JSON: exactly the same numbers
    info = json.loads((wandb_run / "run.json").read_text())
    assert info["logger"] == "wandb" and info["loggers"] == ["wandb"]


def test_wandb_eval(wandb_run: Path) -> None:
    res = json.loads((wandb_run / "eval.json").read_text())
    trained = res["policies"]["trained"]
    runs = wandb_runs(wandb_run / "logs")
    state = json.loads((wandb_run / "logs" / "wandb" / trackers.WANDB_STATE).read_text())
    for s, rid in enumerate(state["run_ids"]):
        assert runs[rid]["summary"]["eval/trained/mean_mos"] == trained["replicates"][s]["mean_mos"]
    (ev,) = [r for r in runs.values() if r["job_type"] == "eval"]
    assert ev["name"] == "run-eval" and ev["group"] == "run"
    assert ev["summary"]["eval/trained/mean_mos"] == trained["mean_mos"]["mean"]
    assert ev["summary"]["eval/trained/mean_mos_ci95"] == trained["mean_mos"]["ci95"]
    assert ev["config"]["eval"]["checkpoint_update"] == res["checkpoint_update"]
    (row,) = [h for h in ev["history"] if "eval/table/_type" in h]
    assert row["env_steps"] == res["checkpoint_update"] * STEPS_PER_UPDATE
    assert row["eval/table/_type"] == "table-file" and row["eval/text/_type"] == "html-file"
    (folder,) = ev["folders"]
    table = json.loads((folder / "files" / row["eval/table/path"]).read_text())
    assert table["columns"] == ["policy", "metric", "mean", "ci95", "n"]
    assert ["trained", "mean_mos", trained["mean_mos"]["mean"], trained["mean_mos"]["ci95"], 2] in table["data"]
    assert "mean_mos" in (folder / "files" / row["eval/text/path"]).read_text()


# ----------------------------------------------------------------------------- the trackers alone
def test_rows_nan_skipped_and_seeds_apart(tmp_path: Path) -> None:
    """Rows straight to the trackers: NaN / None values are skipped, each seed has its own curve."""
    pytest.importorskip("tensorboardX")
    rows = [
        {
            "update": u,
            "seed": s,
            "env_steps": 7 * u,
            "mean_mos": float(s + u),
            "episode_return": float("nan") if u == 1 else 1.0,
            "policy_loss": None,
            "sps": 9.0,
            "wall_time_s": 0.5,
        }
        for u in (1, 2)
        for s in range(3)
    ]
    assert trackers.row_scalars(rows[0]) == {
        "progress/update": 1.0,
        "train/mean_mos": 1.0,
        "progress/sps": 9.0,
        "progress/wall_time_s": 0.5,
    }
    t = trackers.open_tracker("tensorboard", tmp_path, 3, {"a": {"b": [1, 2]}, "c": None})
    t.log_rows(rows)
    t.close()
    t.close()  # idempotent
    for s in range(3):
        curves = tb_scalars(tmp_path / "logs" / "tensorboard" / f"seed_{s}")
        assert curves["train/mean_mos"] == [(7, s + 1.0), (14, s + 2.0)]
        assert curves["train/episode_return"] == [(14, 1.0)]
        assert "train/policy_loss" not in curves
        assert tb_hparams(tmp_path / "logs" / "tensorboard" / f"seed_{s}")["a.b"] == "[1, 2]"
    # A resume from env step 7: step 14 is recomputed (replaced), the config is not written again.
    t = trackers.open_tracker("tensorboard", tmp_path, 3, {"a": {"b": [1, 2]}, "c": None}, resume_step=7)
    t.log_rows([{**r, "mean_mos": -1.0} for r in rows if r["update"] == 2])
    t.close()
    for s in range(3):
        run = tmp_path / "logs" / "tensorboard" / f"seed_{s}"
        assert tb_scalars(run)["train/mean_mos"] == [(7, s + 1.0), (14, -1.0)]
        assert sum(v.tag == "config/text_summary" for e in tb_events(run) for v in e.summary.value) == 1
    assert isinstance(trackers.open_tracker("none", tmp_path, 3, {}), trackers.NullTracker)
