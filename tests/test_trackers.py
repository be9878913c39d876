"""Experiment trackers (``--logger tensorboard|wandb``): the written files read back, one curve per seed equal
to ``metrics.jsonl``, the config, the evaluation, resume without duplicated steps, and clear errors.

TensorBoard event files are TFRecords (uint64 length, masked CRC-32C of it, the payload, its masked CRC-32C)
of ``Event`` protos; a W&B offline run's ``run-<id>.wandb`` is a LevelDB-style log (7-byte header, 32 KiB
blocks of chunks with a CRC-32, a uint16 length and a type) of ``Record`` protos. Both are parsed here.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import zlib
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from jaxmec.commands import main
from jaxmec.commands.train import LOGGERS as CLI_LOGGERS
from jaxmec.errors import ConfigError
from jaxmec.experiment import trackers
from jaxmec.experiment.config import config_dict, train_config
from jaxmec.experiment.reproduce import jobs as reproduce_jobs
from jaxmec.experiment.reproduce.profiles import PROFILES, Job
from jaxmec.experiment.rundir import read_metrics
from jaxmec.experiment.sweep.run import run_sweep
from jaxmec.experiment.train import train

# wandb's own telemetry imports deprecated opentelemetry modules (nothing of jaxmec's).
pytestmark = pytest.mark.filterwarnings("ignore:The opentelemetry:DeprecationWarning")

#: 2 seeds x 4 updates of the (cheap, non-learning) random policy: 2 envs x 5 slots = 10 env steps per update.
TINY = ["--algo", "random", "--scenario", "synthetic", "--uavs", "2", "--envs", "2", "--seeds", "2",
        "--total-steps", "40", "--no-progress", "--set", "env.episode_slots=5",
        "--set", "updates_per_chunk=1", "--set", "checkpoint_every=1"]
STEPS_PER_UPDATE = 10
EVAL = ["--episodes", "1", "--replicates", "2", "--no-oracle", "--no-references"]
SWEEP = """\
[base]
algo = "random"
scenario = "synthetic"
num_seeds = 2
total_steps = 20
updates_per_chunk = 1
checkpoint_every = 1
[base.ppo]
num_envs = 2
[base.env]
episode_slots = 5
num_uavs = 2
[grid]
"env_params.uav_power_w" = [0.5, 2.0]
[sweep]
eval_episodes = 1
"""


# ----------------------------------------------------------------------------- readers
def _masked_crc32c(data: bytes) -> int:
    from tensorboardX.crc32c import crc32c

    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def tb_events(run: Path) -> list[Any]:
    """Every ``Event`` of a TensorBoard run folder, files in name order (the order TensorBoard reads them)."""
    from tensorboardX.proto.event_pb2 import Event

    out = []
    for f in sorted(run.glob("events.out.tfevents.*")):
        data, pos = f.read_bytes(), 0
        while pos < len(data):
            head = data[pos:pos + 8]
            (n,) = struct.unpack("<Q", head)
            assert struct.unpack("<I", data[pos + 8:pos + 12])[0] == _masked_crc32c(head), f
            payload = data[pos + 12:pos + 12 + n]
            assert struct.unpack("<I", data[pos + 12 + n:pos + 16 + n])[0] == _masked_crc32c(payload), f
            event = Event()
            event.ParseFromString(payload)
            out.append(event)
            pos += 16 + n
    return out


def tb_scalars(run: Path, purge: bool = True) -> dict[str, list[tuple[int, float]]]:
    """``tag -> [(step, value)]`` as TensorBoard shows it: a restart (``SessionLog.START`` at step p, what
    ``purge_step`` writes) drops the earlier points at steps >= p (``purge=False``: every point written)."""
    from tensorboardX.proto.event_pb2 import SessionLog

    curves: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for e in tb_events(run):
        if purge and e.HasField("session_log") and e.session_log.status == SessionLog.START:
            for tag in curves:
                curves[tag] = [(s, v) for s, v in curves[tag] if s < e.step]
        for v in e.summary.value:
            if v.HasField("simple_value"):
                curves[v.tag].append((e.step, v.simple_value))
    return dict(curves)


def tb_texts(run: Path) -> dict[str, str]:
    return {v.tag: v.tensor.string_val[0].decode() for e in tb_events(run) for v in e.summary.value
            if v.tag.endswith("/text_summary")}


def tb_hparams(run: Path) -> dict[str, Any]:
    from tensorboardX.proto.plugin_hparams_pb2 import HParamsPluginData

    for e in tb_events(run):
        for v in e.summary.value:
            if v.tag == "_hparams_/session_start_info":
                data = HParamsPluginData()
                data.ParseFromString(v.metadata.plugin_data.content)
                hp = data.session_start_info.hparams
                return {k: (x.string_value or x.number_value or x.bool_value) for k, x in hp.items()}
    return {}


def wandb_records(path: Path) -> list[Any]:
    """The ``Record`` protos of a ``.wandb`` file (CRC-32 of type byte + data checked)."""
    from wandb.proto.wandb_internal_pb2 import Record

    data, block = path.read_bytes(), 32768
    assert data[:4] == b":W&B", path
    pos, out, buf = 7, [], b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a chunk header is padding
            pos += block - pos % block
            continue
        crc, n, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0 and n == 0:
            break
        chunk = data[pos + 7:pos + 7 + n]
        assert crc == zlib.crc32(chunk, zlib.crc32(bytes([kind]))) & 0xFFFFFFFF, path
        pos += 7 + n
        buf = chunk if kind in (1, 2) else buf + chunk
        if kind in (1, 4):  # full, last
            rec = Record()
            rec.ParseFromString(buf)
            out.append(rec)
    return out


def wandb_runs(logs: Path) -> dict[str, dict[str, Any]]:
    """``run id -> {"name", "group", "job_type", "config", "history": [row], "summary"}`` over every offline
    folder of that id (a resumed run is a new folder with the same id)."""
    runs: dict[str, dict[str, Any]] = {}
    for folder in sorted(logs.glob("wandb/offline-run-*")):
        for rec in wandb_records(next(folder.glob("run-*.wandb"))):
            kind = rec.WhichOneof("record_type")
            if kind == "run":
                r = runs.setdefault(rec.run.run_id, {"history": [], "summary": {}, "folders": []})
                r.update(name=rec.run.display_name, group=rec.run.run_group, job_type=rec.run.job_type,
                         config={u.key: json.loads(u.value_json) for u in rec.run.config.update})
                r["folders"].append(folder)
                current = r
            elif kind == "history":
                current["history"].append({(i.key or "/".join(i.nested_key)): json.loads(i.value_json)
                                           for i in rec.history.item})
            elif kind == "summary":
                current["summary"].update({(u.key or "/".join(u.nested_key)): json.loads(u.value_json)
                                           for u in rec.summary.update})
    return runs


def _assert_curves_equal_metrics(curves_of_seed: dict[int, dict[str, list[tuple[int, float]]]], out: Path,
                                 rel: float) -> None:
    """Each seed's ``train/<metric>`` curve has one point per update, at env_steps, equal to metrics.jsonl."""
    rows = read_metrics(out)
    seeds = sorted({r["seed"] for r in rows})
    assert sorted(curves_of_seed) == seeds
    for s in seeds:
        mine = [r for r in rows if r["seed"] == s]
        for metric in ("mean_mos", "episode_return", "offloading_rate", "move_rate"):
            want = [(r["env_steps"], r[metric]) for r in mine]
            got = curves_of_seed[s][f"train/{metric}"]
            assert [st for st, _ in got] == [st for st, _ in want], (s, metric)
            assert all(math.isclose(g, w, rel_tol=rel) for (_, g), (_, w) in zip(got, want, strict=True)), (s, metric)
        assert [v for _, v in curves_of_seed[s]["progress/update"]] == [r["update"] for r in mine]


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
    _assert_curves_equal_metrics(curves, tb_run, rel=1e-6)  # TensorBoard keeps float32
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
            (step, pytest.approx(trained["replicates"][s]["mean_mos"], rel=1e-6))]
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
    _assert_curves_equal_metrics(curves, wandb_run, rel=0.0)  # JSON: exactly the same numbers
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
    rows = [{"update": u, "seed": s, "env_steps": 7 * u, "mean_mos": float(s + u),
             "episode_return": float("nan") if u == 1 else 1.0, "policy_loss": None, "sps": 9.0, "wall_time_s": 0.5}
            for u in (1, 2) for s in range(3)]
    assert trackers.row_scalars(rows[0]) == {"progress/update": 1.0, "train/mean_mos": 1.0, "progress/sps": 9.0,
                                             "progress/wall_time_s": 0.5}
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
        _assert_curves_equal_metrics(curves, cell, rel=1e-6)
        res = json.loads((cell / "eval.json").read_text())
        ev = tb_scalars(root / "eval")
        assert ev["eval/trained/mean_mos"] == [(20, pytest.approx(res["policies"]["trained"]["mean_mos"]["mean"]))]
        assert json.loads((cell / "run.json").read_text())["loggers"] == ["tensorboard"]


def test_reproduce_passes_the_logger_to_every_job(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The logger travels in the args tuple of ``run_job`` (what the pool and Ray get), not in profile.json."""
    seen = []

    def fake_run_job(out: Path, job: Job, entry: dict, *args: Any) -> tuple[dict, bool]:
        seen.append(args)
        return {**entry, "status": "done"}, True

    monkeypatch.setattr(reproduce_jobs, "run_job", fake_run_job)
    out = tmp_path / "rep"
    reproduce_jobs.run_all(PROFILES["quick"], out, progress=False, logger="tensorboard")
    assert seen and all(a[-1] == "tensorboard" for a in seen)
    assert "logger" not in json.dumps(json.loads((out / "profile.json").read_text()))


def test_reproduce_job_logs_training_and_evaluation(tmp_path: Path) -> None:
    pytest.importorskip("tensorboardX")
    over = {"algo": "random", "scenario": "synthetic", "num_seeds": 2, "total_steps": 20, "updates_per_chunk": 1,
            "checkpoint_every": 1, "ppo": {"num_envs": 2}, "env": {"episode_slots": 5, "num_uavs": 2}}
    job = Job(name="tiny", kind="curve", map="synthetic", algo="random", num_uavs=2, reward="mos", references=False,
              config=config_dict(train_config(over)))
    entry = {"status": "pending", "kind": "curve", "train_s": None, "eval_s": None}
    entry, finished = reproduce_jobs.run_job(tmp_path, job, entry, 1, False, False, "tensorboard")
    assert finished and entry["status"] == "done"
    rdir = reproduce_jobs.run_dir(tmp_path, job)
    curves = {s: tb_scalars(rdir / "logs" / "tensorboard" / f"seed_{s}") for s in (0, 1)}
    _assert_curves_equal_metrics(curves, rdir, rel=1e-6)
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
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, logger: str,
        package: str) -> None:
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
