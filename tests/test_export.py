"""``jaxmec export`` / ``jaxmec.load_policy`` / ``jaxmec eval --policy``: the exported policy is the run's."""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny_cli import tiny

import jaxmec
from jaxmec.commands import main
from jaxmec.errors import ConfigError
from jaxmec.experiment.evaluate import load_run, trained_policy_params
from jaxmec.experiment.export import export_run
from jaxmec.experiment.policyfile import FORMAT_VERSION, OBSERVATION_FIELDS, flatten_params, load_policy
from jaxmec.sim.config import ACTION_SETS

TINY = tiny(40)


def shared_tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny run of this module and tests/test_eval_scenario.py (which only add eval_*.json to it): trained
    once per session, under a lock, in the folder the session's xdist workers share (they also share the
    session's XLA compilation cache, tests/conftest.py)."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "jaxmec-tiny-run"
    root.mkdir(exist_ok=True)
    out = root / "run"
    with open(root / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = (out / "run.json").is_file() and json.loads((out / "run.json").read_text())["status"] == "finished"
        if not done:
            shutil.rmtree(out, ignore_errors=True)
            assert main(["train", "--out", str(out), *TINY]) == 0
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = shared_tiny_run(tmp_path_factory)
    base = tmp_path_factory.mktemp("export")
    files = {"run": out}
    for s in (0, 1):
        files[f"p{s}"] = base / f"seed{s}.zip"
        assert main(["export", "--run", str(out), "-o", str(files[f"p{s}"]), "--train-seed", str(s)]) == 0
    return files


def observations(exp, n: int = 6):
    """``n`` observations of the run's env (reset with different keys), each ``[N, ...]`` as NumPy."""
    env, params = exp.eval_env
    obs, _ = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(7), n), params)
    obs = jax.device_get(obs)
    return obs, [jax.tree.map(lambda x, i=i: np.asarray(x[i]), obs) for i in range(n)]


# ----------------------------------------------------------------------------- the file
def test_manifest_records_the_training_command(run: dict[str, Path]) -> None:
    commands = load_policy(run["p0"]).manifest["training"]["commands"]
    assert commands == [shlex.join(["jaxmec", "train", "--out", str(run["run"]), *TINY])]


def test_file_holds_manifest_and_the_seeds_parameters(run: dict[str, Path]) -> None:
    with zipfile.ZipFile(run["p1"]) as zf:
        assert sorted(zf.namelist()) == ["manifest.json", "params.npz"]
        m = json.loads(zf.read("manifest.json"))
        with np.load(io.BytesIO(zf.read("params.npz")), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    assert m["format"] == "jaxmec-policy" and m["format_version"] == FORMAT_VERSION
    assert m["jaxmec_version"] == jaxmec.__version__ and m["algo"] == "magcdrl" and m["network"]["use_gat"]
    assert m["num_agents"] == 3 and m["num_actions"] == 9
    assert m["action_set"]["moves"] == ACTION_SETS["planar9"].tolist()
    assert m["training"]["train_seed"] == 1 and m["training"]["checkpoint_update"] == 2
    assert m["training"]["scenario"] == "synthetic" and m["training"]["eval_trace_seeds"] == 1
    exp, state = load_run(run["run"])
    obs, _ = observations(exp, 1)
    for k in OBSERVATION_FIELDS:  # the spec is the env's real observation (one env: drop the batch axis)
        x = getattr(obs, k)
        assert m["observation"]["fields"][k] == {"shape": list(x.shape[1:]), "dtype": x.dtype.name}, k
    assert m["observation"]["env_fields"]["window_size"] == exp.cfg.env.window_size
    # Only seed 1's network parameters: no optimizer state, no other seed.
    want = flatten_params(trained_policy_params(exp, state)[1])
    other = flatten_params(trained_policy_params(exp, state)[0])
    assert sorted(arrays) == sorted(want) and all(k.startswith("params/") for k in arrays)
    for k in want:
        np.testing.assert_array_equal(arrays[k], want[k], err_msg=k)
    assert any(not np.array_equal(arrays[k], other[k]) for k in want)
    assert m["parameters"]["count"] == sum(a.size for a in want.values())
    assert m["parameters"]["sha256"] == hashlib.sha256(zipfile.ZipFile(run["p1"]).read("params.npz")).hexdigest()


def test_act_is_the_runs_policy_bitwise(run: dict[str, Path]) -> None:
    exp, state = load_run(run["run"])
    batch, obs = observations(exp)
    det, samp = jax.jit(exp.algo.policy), jax.jit(exp.algo.sampled_policy)
    for s in (0, 1):
        pol = jaxmec.load_policy(run[f"p{s}"])
        assert (pol.num_agents, pol.num_actions, pol.algo) == (3, 9, "magcdrl")
        assert pol.spec == pol.manifest["observation"]
        params = trained_policy_params(exp, state)[s]
        for i, o in enumerate(obs):
            got = pol.act(o)
            assert got.dtype == np.int32 and got.shape == (3,)
            np.testing.assert_array_equal(got, det(params, o, None, None, None))
            as_dict = {k: getattr(o, k) for k in OBSERVATION_FIELDS}
            np.testing.assert_array_equal(pol.act(as_dict), got)
            np.testing.assert_array_equal(pol.act(jax.tree.map(jax.numpy.asarray, o)), got)  # JAX arrays
            for j in range(4):
                key = jax.random.PRNGKey(100 * i + j)
                np.testing.assert_array_equal(pol.act(o, key), samp(params, o, None, None, key))
        # A batch of observations: the same actions as one at a time.
        np.testing.assert_array_equal(pol.act(batch), np.stack([pol.act(o) for o in obs]))


def test_obs_shapes_are_checked(run: dict[str, Path]) -> None:
    pol = load_policy(run["p0"])
    o = {k: np.zeros(v["shape"], v["dtype"]) for k, v in pol.spec["fields"].items()}
    assert pol.act(o).shape == (3,)
    # Any number of agents: the weights are shared (here 2 and 7 agents for a policy trained with 3).
    for n in (2, 7):
        assert pol.act({k: np.resize(v, (n, *v.shape[1:])) for k, v in o.items()}).shape == (n,)
    with pytest.raises(ConfigError, match=r"obs\.global_map: .*leading axes and N: \[2\]\), got \[3, 5, 5, 4\]"):
        pol.act({**o, "local": o["local"][:2]})
    with pytest.raises(ConfigError, match=r"obs\.action_mask: expected shape \[\.\.\., N, 9\].*got \[3, 7\]"):
        pol.act({**o, "action_mask": o["action_mask"][:, :7]})
    with pytest.raises(ConfigError, match="missing field 'vector'"):
        pol.act({k: v for k, v in o.items() if k != "vector"})
    with pytest.raises(ConfigError, match=r"obs\.vector: expected shape \[\.\.\., N, 6\].*N: \[2, 3\]"):
        pol.act({**{k: np.stack([v, v]) for k, v in o.items()}, "vector": o["vector"]})
    with pytest.raises(ConfigError, match=r"N = 65 agents; this policy tells at most 64"):
        pol.act({k: np.resize(v, (65, *v.shape[1:])) for k, v in o.items()})


# ----------------------------------------------------------------------------- broken files
def rewrite(src: Path, dst: Path, edit=None, params: bytes | None = None, fix_sha: bool = True) -> Path:
    """A copy of policy file ``src`` with its manifest edited (``edit(m)``) and/or other params bytes."""
    with zipfile.ZipFile(src) as zf:
        m, raw = json.loads(zf.read("manifest.json")), zf.read("params.npz")
    raw = raw if params is None else params
    if edit is not None:
        edit(m)
    if fix_sha:
        m["parameters"]["sha256"] = hashlib.sha256(raw).hexdigest()
    with zipfile.ZipFile(dst, "w") as zf:
        zf.writestr("manifest.json", json.dumps(m))
        zf.writestr("params.npz", raw)
    return dst


def test_load_errors_are_clear(run: dict[str, Path], tmp_path: Path) -> None:
    src = run["p0"]
    cases = []
    with pytest.raises(ConfigError, match="not found"):
        load_policy(tmp_path / "absent.zip")
    (tmp_path / "junk.zip").write_bytes(b"not a zip at all" * 8)
    cases.append((tmp_path / "junk.zip", "corrupt or not a zip"))
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    cases.append((truncated, "corrupt or not a zip"))
    with zipfile.ZipFile(tmp_path / "nomanifest.zip", "w") as zf:
        zf.writestr("params.npz", b"x")
    cases.append((tmp_path / "nomanifest.zip", "no manifest.json"))
    raw = zipfile.ZipFile(src).read("params.npz")
    flipped = raw[:-40] + bytes(b ^ 0xFF for b in raw[-40:])
    cases.append((rewrite(src, tmp_path / "sha.zip", params=flipped, fix_sha=False), "does not match the SHA-256"))
    cases.append((rewrite(src, tmp_path / "fmt.zip", lambda m: m.update(format="other")), "expected format"))
    cases.append(
        (
            rewrite(
                src, tmp_path / "new.zip", lambda m: m.update(format_version=FORMAT_VERSION + 1, jaxmec_version="9.0")
            ),
            rf"format version {FORMAT_VERSION + 1} \(written by jaxmec 9\.0\).*upgrade jaxmec",
        )
    )
    cases.append((rewrite(src, tmp_path / "old.zip", lambda m: m.update(format_version=0)), "re-export it"))
    cases.append(
        (
            rewrite(src, tmp_path / "env.zip", lambda m: m["env"].update(window_size=9)),
            "env config does not match the observation spec: env.window_size = 9",
        )
    )
    cases.append((rewrite(src, tmp_path / "n.zip", lambda m: m["env"].update(num_uavs=4)), "env.num_uavs = 4"))
    cases.append(
        (
            rewrite(src, tmp_path / "net.zip", lambda m: m["network"].update(embed_dim=16)),
            r"parameter 'params/[a-z_0-9]+/kernel': expected shape \[\d+, \d+\] float32, got \[\d+, \d+\]",
        )
    )
    cases.append((rewrite(src, tmp_path / "algo.zip", lambda m: m.update(algo="qlearning")), "algo: expected one of"))
    cases.append(
        (
            rewrite(src, tmp_path / "bad.zip", lambda m: m["observation"].update(env_fields=[1])),
            "manifest.json: malformed",
        )
    )
    for path, msg in cases:
        with pytest.raises(ConfigError, match=msg):
            load_policy(path)
        assert main(["eval", "--policy", str(path), "--scenario", "synthetic", "--episodes", "1"]) == 2, path
        assert not list(tmp_path.glob("*_eval_*.json")), path


# ----------------------------------------------------------------------------- export refusals
def test_export_refuses_and_writes_nothing(run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    r = str(run["run"])
    keep = tmp_path / "keep.zip"
    keep.write_bytes(b"precious")
    refusals = [
        (["--run", r, "-o", str(keep)], "exists; pass --overwrite"),
        (["--run", r, "-o", str(tmp_path)], "is a directory"),
        (["--run", r, "-o", str(tmp_path / "a.zip"), "--train-seed", "2"], r"--train-seed: expected 0\.\.1"),
        (["--run", r, "-o", str(tmp_path / "a.zip"), "--train-seed", "-1"], "--train-seed"),
        (["--run", r, "-o", str(tmp_path / "a.zip"), "--step", "7"], "no checkpoint 7"),
        (["--run", str(tmp_path / "norun"), "-o", str(tmp_path / "a.zip")], "config.json: not found"),
    ]
    cfg = json.loads((run["run"] / "config.json").read_text())
    for algo, why in (("qlearning", "env state"), ("om-qlearning", "env state"), ("greedy", "reference policy")):
        fake = tmp_path / algo
        fake.mkdir()
        (fake / "config.json").write_text(json.dumps({**cfg, "algo": algo}))
        refusals.append((["--run", str(fake), "-o", str(tmp_path / "a.zip")], f"algo '{algo}'.*{why}.*magcdrl, ac"))
    for args, msg in refusals:
        assert main(["export", *args]) == 2, args
        err = capsys.readouterr().err
        assert err.startswith("jaxmec: error:") and "Traceback" not in err, err
        assert re.search(msg, err), (msg, err)
    assert keep.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["greedy", "keep.zip", "om-qlearning", "qlearning"]


def test_overwrite_and_equal_exports_are_equal_files(run: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "p.zip"
    out.write_bytes(b"old")
    export_run(run["run"], out, train_seed=0, overwrite=True)
    assert out.read_bytes() == run["p0"].read_bytes()  # deterministic: same run and seed, same bytes
    assert [p.name for p in tmp_path.iterdir()] == ["p.zip"]  # no temporary left


def test_import_jaxmec_stays_free_of_jax() -> None:
    code = (
        "import sys, jaxmec; a = 'jax' in sys.modules; assert 'load_policy' in jaxmec.__all__; "
        "f = jaxmec.load_policy; print(a, 'jax' in sys.modules, f.__module__)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["False", "True", "jaxmec.experiment.policyfile"]


# ----------------------------------------------------------------------------- eval --policy
def compare_policy_and_run(
    run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture, scenario: str, flags: list[str], rows: set[str]
) -> None:
    """``eval --policy seed<s>.zip`` equals ``eval --run`` on ``scenario``: every reference / oracle row, and
    replicate ``s`` of the trained rows (the run's replicate ``s`` is training seed ``s``'s policy)."""
    flags = ["--scenario", scenario, "--episodes", "2", "--replicates", "2", *flags]
    assert main(["eval", "--run", str(run["run"]), *flags, "-o", str(tmp_path / "run.json")]) == 0
    by_run = json.loads((tmp_path / "run.json").read_text())
    for s in (0, 1):
        pol = tmp_path / f"seed{s}.zip"
        shutil.copy(run[f"p{s}"], pol)
        assert main(["eval", "--policy", str(pol), *flags]) == 0
        out = capsys.readouterr().out
        assert f"policy seed{s}.zip (training seed {s}) trained on synthetic, evaluated on {scenario}" in out
        res = json.loads((tmp_path / f"seed{s}_eval_{scenario}.json").read_text())
        assert res["train_seed"] == s and (res["trained_on"], res["evaluated_on"]) == ("synthetic", scenario)
        assert res["held_out_trace_seeds"] == by_run["held_out_trace_seeds"] == 1
        assert set(res["policies"]) == set(by_run["policies"]) == rows
        for name in rows - {"trained", "trained_sampled"}:
            assert res["policies"][name] == by_run["policies"][name], name
        for name in ("trained", "trained_sampled"):
            assert res["policies"][name]["replicates"][s] == by_run["policies"][name]["replicates"][s], name


def test_eval_policy_equals_eval_run(run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    compare_policy_and_run(
        run, tmp_path, capsys, "synthetic", ["--no-references", "--no-oracle"], {"trained", "trained_sampled"}
    )


@pytest.mark.slow
def test_eval_policy_equals_eval_run_with_references_and_oracle_on_berlin(
    run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    compare_policy_and_run(
        run,
        tmp_path,
        capsys,
        "berlin",
        [],
        {"trained", "trained_sampled", "random", "static", "greedy", "oracle", "lookahead", "bs_only"},
    )


def test_eval_flags_are_checked(run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    p, r = str(run["p0"]), str(run["run"])
    for args, msg in (
        (["--run", r, "--policy", p, "--scenario", "synthetic"], "--run / --policy: give one of them, not both"),
        ([], "--run / --policy: expected one of them"),
        (["--policy", p], "--policy: needs --scenario"),
        (["--policy", p, "--scenario", "synthetic", "--step", "2"], "--step: only with --run"),
        (["--policy", p, "--scenario", ""], "--scenario: expected a map"),
        (["--policy", p, "--scenario", str(tmp_path / "nope.npz")], "--scenario .*nope.npz.*not found"),
        (["--policy", p, "--scenario", "synthetic", "-o", str(tmp_path)], "is a directory"),
        (["--policy", p, "--scenario", "synthetic", "--replicates", "0"], "--replicates: expected a positive"),
    ):
        assert main(["eval", *args]) == 2, args
        err = capsys.readouterr().err
        assert msg in err or re.search(msg, err), (msg, err)
    assert not list(run["p0"].parent.glob("*_eval_*.json")) and not list(tmp_path.iterdir())


@pytest.mark.slow
def test_ac_exports_without_the_gat(tmp_path: Path) -> None:
    out = tmp_path / "ac"
    assert main(["train", "--out", str(out), "--algo", "ac", *TINY]) == 0
    assert main(["export", "--run", str(out), "-o", str(tmp_path / "ac.zip")]) == 0
    pol = load_policy(tmp_path / "ac.zip")
    assert pol.algo == "ac" and not pol.manifest["network"]["use_gat"]
    assert not any("gat" in k for k in flatten_params(pol.params))
    exp, state = load_run(out)
    _, obs = observations(exp, 3)
    det, params = jax.jit(exp.algo.policy), trained_policy_params(exp, state)[0]
    for o in obs:
        np.testing.assert_array_equal(pol.act(o), det(params, o, None, None, None))
