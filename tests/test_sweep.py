"""``jaxmec sweep``: validation, grouping, a tiny grouped sweep (one compile, equal to solo runs), resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxmec.commands import main
from jaxmec.errors import ConfigError
from jaxmec.experiment.loop import TRACE_COUNTS
from jaxmec.experiment.sweep import spec as sweep_spec

#: A tiny training config (synthetic trace, 2 UAVs, 2 envs x 5 slots, 4 updates, 2 seeds, 4-unit network).
BASE = """\
[base]
algo = "magcdrl"
scenario = "synthetic"
num_seeds = 2
total_steps = 40
updates_per_chunk = 2
checkpoint_every = 2
[base.ppo]
num_envs = 2
num_steps = 5
num_minibatches = 1
update_epochs = 1
[base.env]
episode_slots = 6
num_uavs = 2
[base.network]
embed_dim = 4
local_features = 4
global_features = 4
gat_head_dim = 4
gat_heads = 1
head_hidden = [4]
"""
GRID = """
[grid]
"env_params.uav_power_w" = [0.5, 2.0]

[sweep]
eval_episodes = 2
"""
LEARNING_COLS = ("mean_mos", "episode_return", "policy_loss", "value_loss", "entropy", "approx_kl")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _assert_same_rows(a: list[dict], b: list[dict]) -> None:
    assert [(r["update"], r["seed"]) for r in a] == [(r["update"], r["seed"]) for r in b]
    for ra, rb in zip(a, b, strict=True):
        for col in LEARNING_COLS:
            if ra[col] is None:
                assert rb[col] is None, col
            else:
                np.testing.assert_allclose(rb[col], ra[col], rtol=1e-4, atol=1e-5, err_msg=col)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"grid": {"bogus": [1]}}, r"\[grid\] bogus: unknown key"),
        ({"grid": {"ppo.lr_typo": [1e-3]}}, r"\[grid\] ppo\.lr_typo: unknown key"),
        ({"grid": {"env_params.uav_tx_power_dbm": [20]}}, r"\[grid\] env_params\.uav_tx_power_dbm: unknown key"),
        ({"grid": {"env": {"nope": [1]}}}, r"\[grid\] env\.nope: unknown key"),
        ({"grid": {"env.num_uavs": []}}, r"\[grid\] env\.num_uavs: empty list"),
        ({"grid": {"env.num_uavs": 3}}, r"\[grid\] env\.num_uavs: expected a list"),
        (
            {"grid": {"env.num_uavs": [2, "five"]}},
            r"\[grid\] env\.num_uavs\[1\] = 'five': env\.num_uavs: expected an integer",
        ),
        ({"grid": {"ppo.gamma": [0.9, 1.5]}}, r"\[grid\] ppo\.gamma\[1\] = 1\.5: ppo\.gamma"),
        ({"grid": {"env.num_uavs": [2, 2]}}, r"num_uavs\[1\]: 2 is listed twice"),
        ({"grid": {}}, r"\[grid\]: missing or empty"),
        ({"base": {"ppo": {"gamma": 2.0}}, "grid": {"env.num_uavs": [2]}}, r"\[base\] ppo\.gamma"),
        ({"grids": {}, "grid": {"env.num_uavs": [2]}}, r"grids: unknown table"),
        ({"grid": {"env.num_uavs": [2]}, "sweep": {"eval_episodes": 0}}, r"\[sweep\] eval_episodes"),
        (
            {"grid": {"ppo.num_envs": [2, 3]}, "base": {"ppo": {"num_minibatches": 2}}},
            r"\[grid\] ppo\.num_envs\[1\] = 3: ppo\.num_minibatches",
        ),
    ],
)
def test_spec_errors_name_file_and_key(data: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        sweep_spec.parse_spec(data, "my_sweep.toml")
    assert str(info.value).startswith("my_sweep.toml: ")


def test_dotted_tables_equal_quoted_keys() -> None:
    a = sweep_spec.parse_spec({"grid": {"env_params": {"uav_power_w": [1.0, 2.0]}}}, "a.toml")
    b = sweep_spec.parse_spec({"grid": {"env_params.uav_power_w": [1.0, 2.0]}}, "b.toml")
    assert a.grid == b.grid == {"env_params.uav_power_w": [1.0, 2.0]}


def test_bad_env_param_value_refused_before_anything_is_written(tmp_path: Path, capsys) -> None:
    cfg = _write(tmp_path / "s.toml", BASE + '[grid]\n"env_params.uav_power_w" = [1.0, -2.0]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    # The typed env_params table refuses the value when the grid is parsed, naming file, key and index.
    assert str(cfg) in err and "[grid] env_params.uav_power_w[1] = -2.0" in err and "(0, inf]" in err, err
    assert not out.exists()


def test_no_clobber(tmp_path: Path, capsys) -> None:
    cfg = _write(tmp_path / "s.toml", BASE + GRID)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"
    assert main(["sweep", str(cfg), "--out", str(out), "--resume"]) == 2
    assert "sweep.json not found" in capsys.readouterr().err


# ----------------------------------------------------------------------------- grouping
def test_grouping_dynamic_entries_share_a_program(tmp_path: Path, capsys) -> None:
    data = {
        "base": {"scenario": "synthetic"},
        "grid": {
            "algo": ["magcdrl", "ac"],
            "env.num_uavs": [2, 3],
            "env_params.uav_power_w": [0.5, 1.0, 2.0],
            "seed": [0, 1],
        },
    }
    spec = sweep_spec.parse_spec(data, "g.toml")
    assert len(spec.cells) == 2 * 2 * 3 * 2
    assert len(spec.groups) == 4  # algo x num_uavs; power and seed are dynamic
    for g in spec.groups:
        assert len(g.cells) == 6
        assert {c.cfg.algo for c in g.cells} == {g.cells[0].cfg.algo}
        assert {c.cfg.num_uavs for c in g.cells} == {g.cells[0].cfg.num_uavs}
        assert g.varying() == ["env_params.uav_power_w", "seed"]
    assert sorted(c.id for g in spec.groups for c in g.cells) == [c.id for c in spec.cells]
    # Static entries split groups even when they change no shape (ppo.lr, env.reward).
    two = sweep_spec.parse_spec(
        {"grid": {"ppo.lr": [1e-3, 2e-3], "env_params.coverage_radius_m": [200.0, 300.0]}}, "h.toml"
    )
    assert [len(g.cells) for g in two.groups] == [2, 2]
    assert sweep_spec.is_dynamic_key("env_params.los_preset") and not sweep_spec.is_dynamic_key("env.los_model")
    los = sweep_spec.parse_spec({"grid": {"env_params.los_preset": ["urban", "high-rise"]}}, "l.toml")
    assert [len(g.cells) for g in los.groups] == [2]
    assert "los_model" in sweep_spec.warnings(los)[0]
    los_ah = {"base": {"env": {"los_model": "al-hourani"}}, "grid": {"env_params.los_preset": ["urban", "suburban"]}}
    assert sweep_spec.warnings(sweep_spec.parse_spec(los_ah, "l.toml")) == []
    # --dry-run prints the plan and writes nothing.
    grid = '[grid]\nalgo = ["magcdrl", "static"]\n"env_params.uav_power_w" = [1.0, 2.0]\n'
    cfg = _write(tmp_path / "d.toml", BASE + grid)
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o"), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "4 cell(s) in 2 group(s)" in text and "group g01: 2 cell(s), one program" in text
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- runs
@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    base = tmp_path_factory.mktemp("sweep")
    cfg = _write(base / "power.toml", BASE + GRID)
    out = base / "out"
    before = dict(TRACE_COUNTS)
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 0
    after = dict(TRACE_COUNTS)
    traces = {k: v - before.get(k, 0) for k, v in after.items() if v != before.get(k, 0)}
    return {"base": base, "cfg": cfg, "out": out, "traces": traces}


def _jobs(out: Path) -> dict:
    return json.loads((out / "sweep.json").read_text())


def test_results_tables_and_run_folders(sweep_run: dict) -> None:
    out = sweep_run["out"]
    jobs = _jobs(out)
    assert [c["status"] for c in jobs["cells"]] == ["done", "done"]
    assert [g["status"] for g in jobs["groups"]] == ["done"]
    header, *lines = (out / "results.csv").read_text().splitlines()
    cols = header.split(",")
    for col in (
        "cell",
        "group",
        "env_params.uav_power_w",
        "final_train_mos",
        "eval_mean_mos",
        "eval_mean_mos_ci95",
        "eval_offloading_rate",
        "eval_uavs_offloading_ci95",
        "train_wall_time_s",
    ):
        assert col in cols, col
    assert len(lines) == 2
    md = (out / "results.md").read_text()
    assert md.count("| c00") == 2 and "±" in md
    for c in jobs["cells"]:
        run = out / c["dir"]
        for name in ("config.json", "run.json", "metrics.jsonl", "metrics.csv", "eval.json"):
            assert (run / name).is_file(), (run, name)
        assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "4"]
        assert json.loads((run / "run.json").read_text())["status"] == "finished"
        assert np.isfinite(c["eval"]["mean_mos"]["mean"]) and c["eval"]["mean_mos"]["n"] == 2
    # The two powers really differ (a stacked-params bug would make them equal).
    a, b = (_rows(out / c["dir"]) for c in jobs["cells"])
    assert a[0]["mean_mos"] != b[0]["mean_mos"]


def test_group_compiles_once(sweep_run: dict) -> None:
    # 4 updates in chunks of 2: one chunk shape, traced (hence compiled) once for both cells.
    assert sweep_run["traces"] == {"g00:k2": 1}
    assert _jobs(sweep_run["out"])["groups"][0]["chunk_traces"] == 1


def test_grouped_cell_equals_solo_train(sweep_run: dict) -> None:
    """Cell c001 (power 2.0, the second replica block of the program) == ``jaxmec train`` alone."""
    base, out = sweep_run["base"], sweep_run["out"]
    solo = base / "solo"
    cfg = _write(
        base / "solo.toml", BASE.replace("[base]\n", "").replace("[base.", "[") + "[env_params]\nuav_power_w = 2.0\n"
    )
    assert main(["train", "--config", str(cfg), "--out", str(solo), "--no-progress"]) == 0
    cell = out / _jobs(out)["cells"][1]["dir"]
    assert json.loads((cell / "config.json").read_text()) == json.loads((solo / "config.json").read_text())
    _assert_same_rows(_rows(solo), _rows(cell))
    from jaxmec.experiment.evaluate import load_run

    pa, pb = load_run(solo)[1].params, load_run(cell)[1].params
    for la, lb in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
        np.testing.assert_allclose(np.asarray(lb), np.asarray(la), rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_grouped_eval_equals_jaxmec_eval(sweep_run: dict) -> None:
    """The group's one-program evaluation of c001 == ``jaxmec eval``'s ``trained`` row on the same folder."""
    from jaxmec.experiment.evaluate import evaluate_run

    cell = sweep_run["out"] / _jobs(sweep_run["out"])["cells"][1]["dir"]
    ref = evaluate_run(cell, episodes=2, references=False, oracle_rows=False)["policies"]["trained"]
    got = json.loads((cell / "eval.json").read_text())["policies"]["trained"]
    for m in ("mean_mos", "offloading_rate", "uavs_offloading"):
        np.testing.assert_allclose(got[m]["mean"], ref[m]["mean"], rtol=1e-4, atol=1e-5, err_msg=m)


def test_resume_skips_finished_cells(sweep_run: dict, capsys) -> None:
    out, cfg = sweep_run["out"], sweep_run["cfg"]
    files = [p for p in (out / "cells").rglob("*") if p.is_file()]
    mtimes = {p: p.stat().st_mtime_ns for p in files}
    before = dict(TRACE_COUNTS)
    assert main(["sweep", str(cfg), "--out", str(out), "--resume", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "group g00: skipped" in err and "training" not in err and "evaluated" not in err
    assert dict(TRACE_COUNTS) == before
    assert {p: p.stat().st_mtime_ns for p in files} == mtimes
    # A changed sweep file is refused on --resume.
    changed = _write(sweep_run["base"] / "changed.toml", BASE + GRID.replace("2.0]", "3.0]"))
    assert main(["sweep", str(changed), "--out", str(out), "--resume"]) == 2
    assert "differs" in capsys.readouterr().err


def test_interrupted_group_resumes_from_checkpoint(sweep_run: dict, tmp_path: Path, capsys) -> None:
    """Drop the final checkpoints and mark the group unfinished: resume continues from update 2, same result."""
    out = tmp_path / "out"
    shutil.copytree(sweep_run["out"], out)
    jobs = _jobs(out)
    ref_rows = {c["id"]: _rows(out / c["dir"]) for c in jobs["cells"]}
    for c in jobs["cells"]:
        shutil.rmtree(out / c["dir"] / "checkpoints" / "4")
        (out / c["dir"] / "eval.json").unlink()
        c["status"], c["eval"] = "interrupted", None
    jobs["groups"][0]["status"] = "interrupted"
    (out / "sweep.json").write_text(json.dumps(jobs))
    args = ["sweep", str(sweep_run["cfg"]), "--out", str(out), "--resume", "--no-progress"]
    assert main([*args, "--no-eval"]) == 0
    err = capsys.readouterr().err
    assert "resuming from checkpoint 2 of 4" in err
    jobs = _jobs(out)
    assert [c["status"] for c in jobs["cells"]] == ["trained", "trained"]
    for c in jobs["cells"]:
        _assert_same_rows(ref_rows[c["id"]], _rows(out / c["dir"]))
        assert sorted(p.name for p in (out / c["dir"] / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "4"]
    assert "| trained |" in (out / "results.md").read_text()


@pytest.mark.parametrize("path", sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml")))
def test_shipped_examples_parse(path: Path) -> None:
    """Every example sweep file in examples/ is valid for this version of the config."""
    spec = sweep_spec.load_spec(path)
    assert spec.cells and spec.groups


def test_groups_run_in_worker_processes(tmp_path: Path, capsys) -> None:
    """``--workers 2``: the two groups (two algorithms) run at once in spawned workers, one CPU device each; the
    driver records both in sweep.json and writes the tables."""
    cfg = _write(tmp_path / "s.toml", BASE + '\n[grid]\nalgo = ["magcdrl", "ac"]\n\n[sweep]\neval_episodes = 2\n')
    out = tmp_path / "out"
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress", "--workers", "2"]) == 0
    err = capsys.readouterr().err
    assert "2 group(s) queued on 2 workers" in err, err
    jobs = _jobs(out)
    assert [c["status"] for c in jobs["cells"]] == ["done", "done"]
    assert [g["status"] for g in jobs["groups"]] == ["done", "done"]
    for c in jobs["cells"]:
        assert [r["update"] for r in _rows(out / c["dir"]) if r["seed"] == 0] == [1, 2, 3, 4]
        assert np.isfinite(c["eval"]["mean_mos"]["mean"])
    assert "| done |" in (out / "results.md").read_text()
    assert main(["sweep", str(cfg), "--out", str(out), "--workers", "2", "--backend", "ray", "--resume"]) == 2
    assert "--workers 2: with --backend ray" in capsys.readouterr().err
