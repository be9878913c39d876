"""`jaxmec reproduce`: job lists, claims on fixed fake numbers (they flip when the numbers flip),
the report generator, and the quick profile end to end (resumable)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from jaxmec.errors import ConfigError
from jaxmec.experiment.reproduce import claims as cl
from jaxmec.experiment.reproduce.collect import CURVE_FIELDS, EVAL_FIELDS, read_csv, write_csv
from jaxmec.experiment.reproduce.profiles import PAPER, QUICK, Profile, make_jobs
from jaxmec.experiment.reproduce.report import render_report, share_of_oracle_gain, write_outputs

MAPS = ("grid10", "berlin")
COUNTS = (1, 2, 4, 6)
FAKE = Profile(name="fake", curve_uavs=6, uav_counts=COUNTS, num_seeds=5, episodes=100, eval_episodes=4, curve_bins=10)


# ----------------------------------------------------------------------------- fake numbers
def fake_rows(mos_of, off_of, ret_of, reps: int = 5, noise: float = 0.01):
    """Eval and curve rows with means given per (method, N); deterministic +-noise around them."""
    rng = np.random.default_rng(0)
    evals, curves = [], []
    methods = (*cl.ORDER, "random", "static", "greedy", "oracle", "bs_only")
    for map_ in MAPS:
        for n in COUNTS:
            for m in methods:
                for r in range(reps):
                    jitter = noise * rng.standard_normal()
                    evals.append(
                        {
                            "map": map_,
                            "algo": m if m in cl.ORDER else "magcdrl",
                            "num_uavs": n,
                            "reward": "mos",
                            "policy": "trained" if m in cl.ORDER else m,
                            "method": m,
                            "replicate": r,
                            "mean_mos": mos_of(m, n) + jitter,
                            "offloading_rate": off_of(m, n) + jitter / 10,
                            "uavs_offloading": min(n, 0.8 * n) + jitter,
                            "outage_share": 0.1,
                            "episode_return": 0.0,
                        }
                    )
        for r in range(reps):  # the paper-reward M-AGCDRL at N = curve_uavs
            evals.append(
                {
                    "map": map_,
                    "algo": "magcdrl",
                    "num_uavs": FAKE.curve_uavs,
                    "reward": "paper",
                    "policy": "trained",
                    "method": "magcdrl",
                    "replicate": r,
                    "mean_mos": mos_of("magcdrl", FAKE.curve_uavs) - 0.2 + noise * rng.standard_normal(),
                    "offloading_rate": 0.3,
                    "uavs_offloading": 4.0,
                    "outage_share": 0.1,
                    "episode_return": 0.0,
                }
            )
        for m in cl.ORDER:
            for seed in range(reps):
                for b in range(10):
                    curves.append(
                        {
                            "map": map_,
                            "algo": m,
                            "num_uavs": FAKE.curve_uavs,
                            "reward": "mos",
                            "seed": seed,
                            "bin": b,
                            "episode": 10.0 * (b + 1),
                            "episode_return": ret_of(m) * (b + 1) / 10 + rng.standard_normal(),
                            "mean_mos": 3.0,
                        }
                    )
    return curves, evals


PAPER_ORDER = {
    "magcdrl": 3.4,
    "ac": 3.2,
    "qlearning": 3.0,
    "random": 2.9,
    "static": 2.7,
    "greedy": 3.1,
    "oracle": 3.6,
    "bs_only": 2.4,
}


def as_paper(m, n):
    return PAPER_ORDER[m] + (0.0 if m in ("bs_only",) else 0.05 * np.log(n))


def saturating(m, n):
    return 0.5 * (1 - np.exp(-n / 2.0))


def ret_paper(m):
    return {"magcdrl": 340.0, "ac": 320.0, "qlearning": 300.0}[m]


def by_id(claims, cid, map_="grid10"):
    return next(c for c in claims if c["id"] == cid and c["map"] == map_)


def test_claims_hold_on_numbers_that_follow_the_paper():
    curves, evals = fake_rows(as_paper, saturating, ret_paper)
    claims = cl.all_claims(curves, evals, list(MAPS), FAKE.curve_uavs, list(COUNTS))
    assert len(claims) == 5 * len(MAPS)
    for cid in ("order-reward", "order-mos", "offloading-saturates", "mos-rises"):
        assert by_id(claims, cid)["verdict"] == "holds", by_id(claims, cid)
    assert by_id(claims, "reward-mode")["verdict"] == "mos learns better"
    assert "M-AGCDRL" in by_id(claims, "order-mos")["evidence"]


def test_claims_flip_when_the_numbers_flip():
    flipped = {"magcdrl": 3.0, "ac": 3.2, "qlearning": 3.4}

    def mos(m, n):  # reversed order, MOS falling with N
        return flipped.get(m, PAPER_ORDER[m]) - 0.05 * n

    def linear(m, n):  # offloading keeps rising linearly (gain per UAV grows at the end)
        return 0.05 * n + (0.05 if n == COUNTS[-1] else 0.0)

    curves, evals = fake_rows(mos, linear, lambda m: {"magcdrl": 300.0, "ac": 320.0, "qlearning": 340.0}[m])
    claims = cl.all_claims(curves, evals, list(MAPS), FAKE.curve_uavs, list(COUNTS))
    for cid in ("order-reward", "order-mos", "offloading-saturates", "mos-rises"):
        assert by_id(claims, cid, "berlin")["verdict"] == "fails", by_id(claims, cid, "berlin")


def test_claims_within_noise_are_not_significant_and_missing_cells_not_assessable():
    def close(m, n):
        return {"magcdrl": 3.001, "ac": 3.0005, "qlearning": 3.0}.get(m, 2.5) + 0.001 * n

    curves, evals = fake_rows(close, saturating, ret_paper, noise=0.05)
    claims = cl.all_claims(curves, evals, list(MAPS), FAKE.curve_uavs, list(COUNTS))
    assert by_id(claims, "order-mos")["verdict"] == "not significant"
    no_q = [r for r in evals if r["method"] != "qlearning"]
    c = cl.all_claims([r for r in curves if r["algo"] != "qlearning"], no_q, ["grid10"], FAKE.curve_uavs, [1, 2])
    assert by_id(c, "order-mos")["verdict"] == "not assessable"
    assert by_id(c, "offloading-saturates")["verdict"] == "not assessable"  # only 2 UAV counts


def test_welch_interval():
    d = cl.welch([1.0, 1.1, 0.9, 1.0], [0.0, 0.1, -0.1, 0.0])
    assert d["significant"] and d["diff"] == pytest.approx(1.0)
    assert not cl.welch([1.0, 2.0], [1.5, 1.4])["significant"]
    assert not cl.welch([1.0], [0.0, 1.0])["significant"]  # too few values


def test_share_of_oracle_gain_pairs_replicates():
    _, evals = fake_rows(as_paper, saturating, ret_paper, noise=0.0)
    share = share_of_oracle_gain(evals, "grid10", "magcdrl", 1)
    assert share["mean"] == pytest.approx((3.4 - 2.4) / (3.6 - 2.4), abs=1e-6)
    assert share_of_oracle_gain(evals, "grid10", "magcdrl", 99) is None


def test_report_generator_writes_figures_tables_and_flips_its_claims(tmp_path):
    curves, evals = fake_rows(as_paper, saturating, ret_paper)
    report = write_outputs(tmp_path, FAKE, curves, evals, {"command": "jaxmec reproduce --profile fake", "wall": "1 s"})
    text = report.read_text()
    assert "✅ holds" in text and "❌ fails" not in text.split("## Figures")[0]
    for name in (
        "fig6_grid10_reward.png",
        "fig7_berlin_reward.png",
        "fig8_uavs_offloading.png",
        "fig9_offloading_vs_n.png",
        "fig10_mos_vs_n.png",
        "reward_mode.png",
    ):
        png = tmp_path / "figures" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"figures/{name}" in text
    assert read_csv(tmp_path / "eval.csv", EVAL_FIELDS)[0]["num_uavs"] == 1
    assert len(read_csv(tmp_path / "curves.csv", CURVE_FIELDS)) == len(curves)
    assert "share of oracle gain" in text and "| M-AGCDRL |" in text
    # the same generator on reversed numbers says "fails"
    curves2, evals2 = fake_rows(lambda m, n: 6.0 - as_paper(m, n), saturating, lambda m: 1000.0 - ret_paper(m))
    claims2 = cl.all_claims(curves2, evals2, list(MAPS), FAKE.curve_uavs, list(COUNTS))
    text2 = render_report(FAKE, claims2, evals2, {}, {"command": "x"})
    table = text2.split("## Figures")[0]
    assert table.count("❌ fails") >= 3 * len(MAPS) and "✅ holds" in table  # offloading still saturates


def test_read_csv_names_the_bad_column(tmp_path):
    write_csv(tmp_path / "e.csv", [{"map": "grid10"}], ("map",))
    with pytest.raises(ConfigError, match="missing column"):
        read_csv(tmp_path / "e.csv", EVAL_FIELDS)
    (tmp_path / "c.csv").write_text(",".join(CURVE_FIELDS) + "\ngrid10,magcdrl,x,mos,0,0,1,2,3\n")
    with pytest.raises(ConfigError, match=r"c.csv:2: column num_uavs"):
        read_csv(tmp_path / "c.csv", CURVE_FIELDS)


# ----------------------------------------------------------------------------- profiles and jobs
@pytest.mark.parametrize("profile", [QUICK, PAPER], ids=["quick", "paper"])
def test_job_list_covers_every_cell_once(profile):
    jobs = make_jobs(profile)
    names = [j.name for j in jobs]
    assert len(names) == len(set(names))
    counts = sorted({profile.curve_uavs, *profile.uav_counts})
    for map_ in profile.maps:
        for n in counts:
            cell = [j for j in jobs if j.map == map_ and j.num_uavs == n and j.reward == "mos"]
            assert sorted(j.algo for j in cell) == sorted(profile.learners)
            assert sum(j.references for j in cell) == 1
    assert sum(j.reward == "paper" for j in jobs) == len(profile.reward_maps)
    slots = profile.overrides_dict().get("env", {}).get("episode_slots", 100)
    for j in jobs:
        assert j.config["total_steps"] == profile.episodes_of(j.algo) * slots, j.name
    assert {j.config["num_seeds"] for j in jobs} == {profile.num_seeds}
    if profile is PAPER:
        assert profile.episodes == 5000 and profile.num_seeds >= 5 and set(profile.maps) == {"grid10", "berlin"}
        assert profile.episodes_of("qlearning") >= profile.episodes  # a tuned, never smaller, baseline budget


def test_profile_validation():
    with pytest.raises(ConfigError, match="num_seeds"):
        Profile(name="x", num_seeds=1)
    with pytest.raises(ConfigError, match="reward_maps"):
        Profile(name="x", maps=("grid10",), reward_maps=("berlin",))
    with pytest.raises(ConfigError, match="UAV counts"):
        Profile(name="x", uav_counts=(0,))


def test_out_dir_is_never_clobbered(tmp_path):
    from jaxmec.experiment.reproduce.jobs import prepare_out

    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("precious")
    with pytest.raises(ConfigError, match="holds no reproduction"):
        prepare_out(tmp_path / "other", QUICK, overwrite=False)
    assert (tmp_path / "other" / "keep.txt").read_text() == "precious"
    prepare_out(tmp_path / "r", QUICK, overwrite=False)
    changed = dataclasses.replace(QUICK, num_seeds=3)
    with pytest.raises(ConfigError, match="other settings.*num_seeds"):
        prepare_out(tmp_path / "r", changed, overwrite=False)
    table = prepare_out(tmp_path / "r", QUICK, overwrite=False)  # same profile: resumed
    assert {e["status"] for e in table.values()} == {"pending"}


def test_workers_get_one_device_and_the_longest_jobs_first():
    from jaxmec.experiment.reproduce.jobs import job_cost, one_device_flags

    assert one_device_flags("--a=1 --xla_force_host_platform_device_count=2 --b") == (
        "--a=1 --b --xla_force_host_platform_device_count=1"
    )
    assert one_device_flags("") == "--xla_force_host_platform_device_count=1"
    jobs = {(j.algo, j.num_uavs): j for j in make_jobs(PAPER)}
    assert job_cost(jobs["magcdrl", 10]) > job_cost(jobs["magcdrl", 7]) > job_cost(jobs["magcdrl", 1])
    assert job_cost(jobs["magcdrl", 10]) > job_cost(jobs["qlearning", 10])  # 4x the slots at a fifth the cost
    assert job_cost(jobs["ac", 1]) > job_cost(jobs["qlearning", 1])


# ----------------------------------------------------------------------------- end to end
#: The quick profile on one map: the same pipeline at about half the cost (CI runs this one; the
#: two-map profile, with the Berlin figure, is a slow test).
ONE_MAP = dataclasses.replace(QUICK, maps=("grid10",), reward_maps=("grid10",))


@pytest.mark.parametrize("profile", [ONE_MAP, pytest.param(QUICK, marks=pytest.mark.slow)], ids=["one-map", "quick"])
def test_quick_profile_end_to_end_and_resume(tmp_path, capsys, monkeypatch, profile):
    from jaxmec.commands import main
    from jaxmec.experiment.reproduce import run as reproduce_run

    # Workers receive their jobs, so the profile is swapped in the parent process only.
    monkeypatch.setitem(reproduce_run.PROFILES, "quick", profile)

    # The 2 worker processes (spawned) start JAX afresh: XLA's optimisation passes cost more than
    # they save on these tiny budgets, so they run unoptimised (the numbers are not checked). The
    # device count asks for 2 host devices: the workers must still run their jobs on one each.
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_force_host_platform_device_count=2")
    out = tmp_path / "quick"
    assert main(["reproduce", "--profile", "quick", "--out", str(out), "--no-progress", "--workers", "2"]) == 0
    jobs = json.loads((out / "jobs.json").read_text())["jobs"]
    assert len(jobs) == len(make_jobs(profile)) and {e["status"] for e in jobs.values()} == {"done"}
    for name in jobs:  # a sharded run records its layout; single-device runs do not
        assert "layout" not in json.loads((out / "runs" / name / "run.json").read_text()), name
    text = (out / "report.md").read_text()
    assert "quick profile" in text and "## The paper's claims" in text
    assert f"--out {out} --workers 2`" in text and "1 call of `jaxmec reproduce`" in text
    assert len([ln for ln in text.splitlines() if ln.startswith("| ") and " | grid10 | " in ln]) == 5
    pngs = ["fig6_grid10_reward.png", "fig10_mos_vs_n.png"]
    pngs += ["fig7_berlin_reward.png"] if "berlin" in profile.maps else []
    for png in pngs:
        assert (out / "figures" / png).stat().st_size > 1000
    evals = read_csv(out / "eval.csv", EVAL_FIELDS)
    methods = {(r["map"], r["method"]) for r in evals}
    for map_ in profile.maps:
        for m in ("magcdrl", "ac", "qlearning", "random", "static", "greedy", "lookahead", "oracle", "bs_only"):
            assert (map_, m) in methods, (map_, m)
    assert {r["map"] for r in evals} == set(profile.maps)
    assert all(np.isfinite(r["mean_mos"]) for r in evals)
    curves = read_csv(out / "curves.csv", CURVE_FIELDS)
    assert {r["algo"] for r in curves} == {"magcdrl", "ac", "qlearning"}

    # Resume: a job that lost its evaluation is evaluated again, nothing is retrained.
    victim = f"{profile.maps[-1]}-ac-n1-mos"
    (out / "runs" / victim / "eval.json").unlink()
    ckpt_before = sorted(p.name for p in (out / "runs" / victim).rglob("*"))
    mtimes = {n: (out / "runs" / n / "metrics.jsonl").stat().st_mtime_ns for n in jobs}
    capsys.readouterr()
    assert main(["reproduce", "--profile", "quick", "--out", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert victim in err and err.count("-> done") == 1, err
    assert (out / "runs" / victim / "eval.json").exists()
    calls = json.loads((out / "calls.json").read_text())
    assert [c["command"].endswith("--workers 2") for c in calls] == [True, False] and calls[1]["jobs_done"] == len(jobs)
    assert {n: (out / "runs" / n / "metrics.jsonl").stat().st_mtime_ns for n in jobs} == mtimes
    assert sorted(p.name for p in (out / "runs" / victim).rglob("*") if p.name != "eval.json") == [
        n for n in ckpt_before if n != "eval.json"
    ]
    # ... and --report-only rebuilds the report without running anything.
    (out / "report.md").unlink()
    assert main(["reproduce", "--profile", "quick", "--out", str(out), "--report-only"]) == 0
    assert "2 calls of `jaxmec reproduce`" in (out / "report.md").read_text()  # the wall time of both calls
