"""Fuzzing the inputs (hypothesis, derandomized): config, CLI, trace files, run directories.

Every bad input must give a clear ``jaxmec: error: ...`` (or argparse usage) message
and a nonzero exit status: no traceback, and nothing that existed is overwritten or
lost. Training is never started: ``$JAXMEC_MEMORY_LIMIT`` is set to 1 byte where a
fuzzed command line could be valid, so a valid one is refused (after every other
check) before anything is compiled or written.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxmec.commands import main
from jaxmec.errors import ConfigError, JaxmecError, TraceError
from jaxmec.experiment.config import TrainConfig, save_json, train_config
from jaxmec.experiment.memory import MEMORY_LIMIT_ENV
from jaxmec.traces.io import load, save
from jaxmec.traces.schema import ARRAY_SCHEMA, SCHEMA_VERSION
from jaxmec.validation import load_toml, parse_set

FUZZ = settings(
    derandomize=True,
    max_examples=40,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

TINY_SETS = [
    "ppo.num_steps=4",
    "ppo.num_minibatches=1",
    "ppo.num_envs=2",
    "env.episode_slots=6",
    "network.embed_dim=4",
    "network.local_features=4",
    "network.global_features=4",
    "network.gat_head_dim=2",
    "network.head_hidden=[4]",
]


def _tiny_cfg() -> TrainConfig:
    sets = parse_set(TINY_SETS)
    sets.setdefault("env", {})["num_uavs"] = 2
    return train_config(
        {
            "scenario": "synthetic",
            "num_seeds": 1,
            "total_steps": 64,
            "checkpoint_every": 2,
            "updates_per_chunk": 1,
            **sets,
        }
    )


def _snapshot(root: Path) -> dict[str, str]:
    """``relative path -> sha256`` of every file under ``root``."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _assert_kept(before: dict[str, str], root: Path) -> None:
    after = _snapshot(root)
    for name, digest in before.items():
        assert after.get(name) == digest, f"{name} was changed or removed"


def _run_cli(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse: usage errors (2)
        rc = exc.code if isinstance(exc.code, int) else 1
    err = capsys.readouterr().err
    return rc, err


def _assert_clean_failure(rc: int, err: str) -> None:
    assert rc != 0, err
    assert "Traceback" not in err, err
    assert err.strip(), "no message"
    assert "jaxmec: error:" in err or "usage:" in err, err


# ----------------------------------------------------------------------------- config
FIELDS = {
    "": [
        "algo",
        "scenario",
        "num_uavs",
        "num_seeds",
        "total_steps",
        "seed",
        "updates_per_chunk",
        "checkpoint_every",
        "keep_checkpoints",
        "eval_trace_seeds",
        "network",
        "ppo",
        "env",
        "env_params",
        "baselines",
        "bogus",
    ],
    "ppo": [
        "num_envs",
        "num_steps",
        "lr",
        "anneal_lr",
        "update_epochs",
        "num_minibatches",
        "gamma",
        "gae_lambda",
        "clip_eps",
        "ent_coef",
        "vf_coef",
        "max_grad_norm",
        "norm_adv",
        "clip_value",
        "reward_scale",
        "imitation_coef",
        "imitation_share",
        "lr_typo",
    ],
    "network": [
        "encoder",
        "local_features",
        "global_features",
        "local_channels",
        "local_stride",
        "global_channels",
        "embed_dim",
        "gat_version",
        "gat_heads",
        "gat_head_dim",
        "use_gat",
        "adjacency",
        "comm_range_m",
        "head_hidden",
        "critic",
        "agent_id_bits",
        "nonsense",
    ],
}
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
)
values = st.recursive(
    scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=5), c, max_size=3), max_leaves=6
)


@st.composite
def config_dicts(draw: st.DrawFn) -> dict:
    data: dict = {}
    for _ in range(draw(st.integers(1, 4))):
        section = draw(st.sampled_from(["", "", "ppo", "network"]))
        key = draw(st.sampled_from(FIELDS[section]))
        if section:
            node = data.setdefault(section, {})
            if not isinstance(node, dict):
                continue
            node[key] = draw(values)
        else:
            data[key] = draw(values)
    return data


@FUZZ
@given(config_dicts())
def test_fuzz_config_loader(data: dict) -> None:
    """Garbage configs raise ConfigError naming a field, or give a valid TrainConfig."""
    try:
        cfg = train_config(data)
    except ConfigError as exc:
        msg = str(exc)
        named = [f"{s}.{k}" if s else k for s, ks in FIELDS.items() for k in ks]
        assert any(n in msg for n in named) or msg.startswith("config:"), msg
    else:
        assert isinstance(cfg, TrainConfig)


@FUZZ
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_fuzz_toml_files(tmp_path_factory: pytest.TempPathFactory, raw: bytes) -> None:
    p = tmp_path_factory.mktemp("toml") / "c.toml"
    p.write_bytes(raw)
    try:
        data = load_toml(p)
        train_config(data)
    except ConfigError as exc:
        assert str(exc)


def test_config_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not UTF-8"):
        (tmp_path / "bin.toml").write_bytes(b"\xff\xfe = 1")
        load_toml(tmp_path / "bin.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_toml(tmp_path)


# ----------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """An existing (fake) run directory, a bad TOML, bad traces, a path that must stay absent."""
    import orbax.checkpoint as ocp

    root = tmp_path_factory.mktemp("fuzz")
    run = root / "existing_run"
    run.mkdir()
    save_json(_tiny_cfg(), run / "config.json")
    (run / "metrics.jsonl").write_text('{"update": 1, "seed": 0}\n')
    (run / "keep.txt").write_text("precious")
    # A checkpoint of some other state: never restores into this config's training state.
    mngr = ocp.CheckpointManager((run / "checkpoints").absolute())
    mngr.save(2, args=ocp.args.StandardSave({"w": np.zeros(3, np.float32)}))
    mngr.wait_until_finished()
    mngr.close()
    (root / "bad.toml").write_text("[ppo]\nnum_envs = 'many'\n")
    (root / "bad.npz").write_bytes(b"PK\x03\x04 definitely not a zip")
    (root / "notes.txt").write_text("hello")
    return {"root": root, "run": run, "absent": root / "absent_run"}


FRAGMENTS = [
    "--out",
    "--envs",
    "--seeds",
    "--uavs",
    "--total-steps",
    "--seed",
    "--algo",
    "--scenario",
    "--set",
    "--config",
    "--resume",
    "--overwrite",
    "--stop-after-updates",
    "--memory-limit",
    "--no-progress",
    "--run",
    "--episodes",
    "--replicates",
    "-o",
    "--lam",
    "--json",
    "-3",
    "0",
    "1",
    "2",
    "abc",
    "1e9",
    "99999999999999999999",
    "",
    "=",
    "nan",
    "ppo.lr=2",
    "ppo.lr=1e30",
    "ppo.bogus=1",
    "network.embed_dim='x'",
    "env.reward=5",
    "env.window_size=4",
    "env_params.coverage_radius_m=-1",
    "env_params.nope=1",
    "a..b=1",
    "ppo=3",
    "ppo.num_envs.x=1",
    "seed=-1",
    "network.head_hidden=[0]",
    "network.encoder='conv'",
    "network.local_channels=[8,8,8,8,8]",
    "num_uavs=64",
    "1K",
    "banana",
    "synthetic",
    "nope",
    "qq",
    "magcdrl",
    "@RUN",
    "@ABSENT",
    "@BADTOML",
    "@BADNPZ",
    "@TXT",
    "@ROOT",
]


@FUZZ
@given(
    st.sampled_from([["train"], ["eval"], ["traces", "info"]]),
    st.lists(st.sampled_from(FRAGMENTS), max_size=8),
)
def test_fuzz_cli(
    workspace: dict[str, Path],
    capsys: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
    cmd: list[str],
    frags: list[str],
) -> None:
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "1")  # a valid train command is refused, not run
    subs = {
        "@RUN": workspace["run"],
        "@ABSENT": workspace["absent"],
        "@ROOT": workspace["root"],
        "@BADTOML": workspace["root"] / "bad.toml",
        "@BADNPZ": workspace["root"] / "bad.npz",
        "@TXT": workspace["root"] / "notes.txt",
    }
    argv = [*cmd, *(str(subs.get(f, f)) for f in frags)]
    if cmd == ["train"] and "--out" not in argv:
        argv += ["--out", str(workspace["absent"])]
    before = _snapshot(workspace["root"])
    rc, err = _run_cli(argv, capsys)
    if rc == 0 and cmd == ["traces", "info"]:  # e.g. "traces info synthetic"? must be a real bank
        return
    _assert_clean_failure(rc, err)
    _assert_kept(before, workspace["root"])
    assert not workspace["absent"].exists(), argv


# ----------------------------------------------------------------------------- traces
@pytest.fixture(scope="module")
def bank_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from jaxmec.traces.synthetic import make_synthetic_trace

    return save(
        make_synthetic_trace(0, num_seeds=2, num_frames=6, num_slots=8), tmp_path_factory.mktemp("bank") / "bank.npz"
    )


def _members(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write_npz(path: Path, members: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        for name, arr in members.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
            zf.writestr(f"{name}.npy", buf.getvalue())


def _check_trace_error(path: Path, capsys: pytest.CaptureFixture, must_name: str | None = None) -> None:
    try:
        load(path)
    except TraceError as exc:
        assert str(path) in str(exc)
        if must_name:
            assert must_name in str(exc), str(exc)
    else:
        assert must_name is None, "a broken bank loaded"
        return
    rc, err = _run_cli(["traces", "info", str(path)], capsys)
    _assert_clean_failure(rc, err)


@FUZZ
@given(st.data())
def test_fuzz_trace_bytes(
    bank_file: Path,
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture,
    data: st.DataObject,
) -> None:
    """Truncated or byte-flipped files: TraceError (or, if harmless, a valid bank)."""
    raw = bytearray(bank_file.read_bytes())
    if data.draw(st.booleans(), label="truncate"):
        raw = raw[: data.draw(st.integers(0, len(raw) - 1), label="length")]
    else:
        for _ in range(data.draw(st.integers(1, 8), label="flips")):
            i = data.draw(st.integers(0, len(raw) - 1), label="pos")
            raw[i] = data.draw(st.integers(0, 255), label="byte")
    p = tmp_path_factory.mktemp("mut") / "m.npz"
    p.write_bytes(bytes(raw))
    _check_trace_error(p, capsys)


FLOAT_FIELDS = [n for n, (dt, _) in ARRAY_SCHEMA.items() if dt == "float32"]


@FUZZ
@given(
    st.sampled_from(["dtype", "shape", "nan", "missing", "schema", "meta", "values"]),
    st.sampled_from(sorted(ARRAY_SCHEMA)),
    st.data(),
)
def test_fuzz_trace_structure(
    bank_file: Path,
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture,
    how: str,
    field: str,
    data: st.DataObject,
) -> None:
    """Wrong dtype / shape / NaN / missing arrays / schema version: TraceError naming it."""
    m = _members(bank_file)
    name: str | None = field
    if how == "dtype":
        new = data.draw(st.sampled_from(["float64", "int64", "bool", "int8", "float16"]))
        if np.dtype(new) == m[field].dtype:
            return
        m[field] = m[field].astype(new)
    elif how == "shape":
        a = m[field]
        op = data.draw(st.sampled_from(["drop", "add", "slice"]))
        if op == "drop" and a.ndim:
            m[field] = a.reshape(-1) if a.ndim > 1 else a[:1].reshape(())
        elif op == "add":
            m[field] = a[None]
        elif a.ndim and a.shape[-1] > 1:
            m[field] = a[..., :-1]
        else:
            return
    elif how == "nan":
        if field not in FLOAT_FIELDS or m[field].size == 0:
            return
        a = m[field].copy().reshape(-1)
        a[data.draw(st.integers(0, a.size - 1))] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        m[field] = a.reshape(m[field].shape)
    elif how == "missing":
        del m[field]
    elif how == "schema":
        meta = json.loads(str(m["meta_json"]))
        meta["schema_version"] = data.draw(st.sampled_from([0, 2, SCHEMA_VERSION + 10, "1", None, 1.5]))
        m["meta_json"] = np.asarray(json.dumps(meta))
        name = "schema_version"
    elif how == "meta":
        m["meta_json"] = data.draw(
            st.sampled_from([np.asarray("{not json"), np.asarray("[1]"), np.asarray(3), np.asarray(["a", "b"])])
        )
        name = "meta_json"
    else:  # out-of-range values
        if field not in ("area", "block_lane_length", "block_density", "overflow", "vehicle_ids"):
            return
        m[field] = (-np.abs(m[field]) - 1).astype(m[field].dtype)
    p = tmp_path_factory.mktemp("struct") / "s.npz"
    _write_npz(p, m)
    _check_trace_error(p, capsys, must_name=name)


# ----------------------------------------------------------------------------- run dirs
CHANGES = {
    "num_uavs": [3, "three", 0, None],
    "num_seeds": [2, -1],
    "seed": [1, 2**40],
    "ppo": [{"num_envs": 4}, {"lr": "fast"}, {"gamma": 2.0}, "garbage"],
    "network": [{"embed_dim": 8}, {"embed_dim": 0}, {"adjacency": "ring"}, [1, 2]],
    "bogus_key": [1],
    "env": [{"reward": "mos"}, {"window_size": 4}, 5],
}


@FUZZ
@given(st.sampled_from(sorted(CHANGES)), st.data(), st.booleans())
def test_fuzz_resume_incompatible(
    workspace: dict[str, Path],
    capsys: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
    key: str,
    data: st.DataObject,
    via_flag: bool,
) -> None:
    """``--resume`` of a run dir whose config.json was changed / whose checkpoint does not fit.

    ``via_flag``: the change comes as a ``--set`` flag (a changed config: refused as
    differing); otherwise config.json itself is edited (validated; a valid edit then
    meets a checkpoint of a different state, which must not restore).
    """
    monkeypatch.delenv(MEMORY_LIMIT_ENV, raising=False)
    value = data.draw(st.sampled_from(CHANGES[key]))
    run = workspace["run"]
    cfg_path = run / "config.json"
    original = cfg_path.read_text()
    before = _snapshot(workspace["root"])
    try:
        if via_flag:
            flat = {f"{key}.{k}": v for k, v in value.items()} if isinstance(value, dict) else {key: value}
            sets = [x for k, v in flat.items() for x in ("--set", f"{k}={json.dumps(v)}")]
            rc, err = _run_cli(["train", "--out", str(run), "--resume", "--no-progress", *sets], capsys)
        else:
            saved = json.loads(original)
            saved[key] = (
                {**saved[key], **value} if isinstance(value, dict) and isinstance(saved.get(key), dict) else value
            )
            cfg_path.write_text(json.dumps(saved))
            before = _snapshot(workspace["root"])
            rc, err = _run_cli(["train", "--out", str(run), "--resume", "--no-progress"], capsys)
        _assert_clean_failure(rc, err)
        assert key.split(".")[0] in err or "checkpoint" in err or "null" in err, err
        _assert_kept(before, workspace["root"])
    finally:
        cfg_path.write_text(original)


def test_incompatible_checkpoint_message(workspace: dict[str, Path], capsys: pytest.CaptureFixture) -> None:
    run = workspace["run"]
    before = _snapshot(workspace["root"])
    rc, err = _run_cli(["train", "--out", str(run), "--resume", "--no-progress"], capsys)
    _assert_clean_failure(rc, err)
    assert "checkpoints/2: cannot restore this checkpoint into the training state" in err, err
    rc, err = _run_cli(["eval", "--run", str(run), "--episodes", "1"], capsys)
    _assert_clean_failure(rc, err)
    assert "checkpoints/2" in err
    _assert_kept(before, workspace["root"])
    # A new run over it is refused without --overwrite.
    rc, err = _run_cli(["train", "--out", str(run), "--no-progress"], capsys)
    _assert_clean_failure(rc, err)
    assert "--overwrite" in err
    _assert_kept(before, workspace["root"])


def test_read_metrics_corrupt_line(tmp_path: Path) -> None:
    from jaxmec.experiment.rundir import read_metrics

    (tmp_path / "metrics.jsonl").write_text('{"update": 1, "seed": 0}\n{"upda')
    with pytest.raises(JaxmecError, match="line 2"):
        read_metrics(tmp_path)
