"""Readers of the files the experiment trackers write, and the tiny runs the tracker tests share (a helper
module, not collected by pytest; used by test_trackers.py and test_trackers_jobs.py).

TensorBoard event files are TFRecords (uint64 length, masked CRC-32C of it, the payload, its masked CRC-32C)
of ``Event`` protos; a W&B offline run's ``run-<id>.wandb`` is a LevelDB-style log (7-byte header, 32 KiB
blocks of chunks with a CRC-32, a uint16 length and a type) of ``Record`` protos. Both are parsed here.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections import defaultdict
from pathlib import Path
from typing import Any

from jaxmec.experiment.rundir import read_metrics

#: 2 seeds x 4 updates of the (cheap, non-learning) random policy: 2 envs x 5 slots = 10 env steps per update.
TINY = [
    "--algo",
    "random",
    "--scenario",
    "synthetic",
    "--uavs",
    "2",
    "--envs",
    "2",
    "--seeds",
    "2",
    "--total-steps",
    "40",
    "--no-progress",
    "--set",
    "env.episode_slots=5",
    "--set",
    "updates_per_chunk=1",
    "--set",
    "checkpoint_every=1",
]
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
            head = data[pos : pos + 8]
            (n,) = struct.unpack("<Q", head)
            assert struct.unpack("<I", data[pos + 8 : pos + 12])[0] == _masked_crc32c(head), f
            payload = data[pos + 12 : pos + 12 + n]
            assert struct.unpack("<I", data[pos + 12 + n : pos + 16 + n])[0] == _masked_crc32c(payload), f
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
    return {
        v.tag: v.tensor.string_val[0].decode()
        for e in tb_events(run)
        for v in e.summary.value
        if v.tag.endswith("/text_summary")
    }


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
        crc, n, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if kind == 0 and n == 0:
            break
        chunk = data[pos + 7 : pos + 7 + n]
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
                r.update(
                    name=rec.run.display_name,
                    group=rec.run.run_group,
                    job_type=rec.run.job_type,
                    config={u.key: json.loads(u.value_json) for u in rec.run.config.update},
                )
                r["folders"].append(folder)
                current = r
            elif kind == "history":
                current["history"].append(
                    {(i.key or "/".join(i.nested_key)): json.loads(i.value_json) for i in rec.history.item}
                )
            elif kind == "summary":
                current["summary"].update(
                    {(u.key or "/".join(u.nested_key)): json.loads(u.value_json) for u in rec.summary.update}
                )
    return runs


def assert_curves_equal_metrics(
    curves_of_seed: dict[int, dict[str, list[tuple[int, float]]]], out: Path, rel: float
) -> None:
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
