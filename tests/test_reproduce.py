"""`jaxmec reproduce`: job lists, claims on fixed fake numbers (they flip when the numbers flip),
the report generator, and the quick profile end to end (resumable)."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.errors import ConfigError
from jaxmec.experiment.reproduce import claims as cl
from jaxmec.experiment.reproduce.collect import CLAIM_FIELDS, CURVE_FIELDS, EVAL_FIELDS, read_csv, write_csv
from jaxmec.experiment.reproduce.profiles import CASE_FREE, INFORMATION, PAPER, QUICK, Profile, make_jobs
from jaxmec.experiment.reproduce.report import render_report, share_of_oracle_gain, write_outputs

MAPS = ("grid10", "berlin")
COUNTS = (1, 2, 4, 6)
FAKE = Profile(name="fake", curve_uavs=6, uav_counts=COUNTS, num_seeds=5, episodes=100, eval_episodes=4, curve_bins=10)


# ----------------------------------------------------------------------------- fake numbers
def fake_rows(mos_of, off_of, ret_of, reps: int = 5, noise: float = 0.01, case: str = "global"):
    """Eval and curve rows of one information case with means given per (method, N); deterministic +-noise."""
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
                            "case": case,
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
                    "case": case,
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
                            "case": case,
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


def local_reversed(m, n):  # the local case: AC above M-AGCDRL (the order fails there only)
    return as_paper({"magcdrl": "ac", "ac": "magcdrl"}.get(m, m), n)


def both_cases():
    """Fake rows of both cases: the global ones follow the paper, the local ones swap M-AGCDRL and AC."""
    curves, evals = fake_rows(as_paper, saturating, ret_paper, case="global")
    c2, e2 = fake_rows(local_reversed, saturating, ret_paper, case="local")
    e2 = [r for r in e2 if r["reward"] == "mos"]  # the reward comparison runs in the global case only
    return curves + c2, evals + e2


def test_report_generator_writes_figures_tables_and_flips_its_claims(tmp_path):
    curves, evals = both_cases()
    report = write_outputs(tmp_path, FAKE, curves, evals, {"command": "jaxmec reproduce --profile fake", "wall": "1 s"})
    text = report.read_text()
    head = text.split("## Global information")[0]
    assert "✅ holds" in head and "| global | grid10 | ✅ holds" in head
    for case in ("global", "local"):
        for name in (
            "fig6_grid10_reward",
            "fig7_berlin_reward",
            "fig8_uavs_offloading",
            "fig9_offloading_vs_n",
            "fig10_mos_vs_n",
            *(("reward_mode",) if case == "global" else ()),
        ):
            png = tmp_path / "figures" / f"{name}_{case}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
            assert f"figures/{name}_{case}.png" in text
    assert not (tmp_path / "figures" / "reward_mode_local.png").exists()
    # The report names both cases and what an agent sees in each; a section per case.
    assert "**global**: each agent sees the whole environment" in head
    assert "**local**: an agent sees only itself and what lies within `env_params.sensing_range_m` = 500 m" in head
    assert "## Global information" in text and "## Local information" in text
    assert "### local, berlin: every method at N = 6" in text
    # Per case claims: the same order holds globally and fails locally, where AC leads.
    claims = read_csv(tmp_path / "claims.csv", CLAIM_FIELDS)
    verdict = {(c["id"], c["case"], c["map"]): c["verdict"] for c in claims}
    for map_ in MAPS:
        assert verdict["order-mos", "global", map_] == "holds" and verdict["order-mos", "local", map_] == "fails"
        assert verdict["mos-rises", "local", map_] == "holds"
        assert ("reward-mode", "global", map_) in verdict and ("reward-mode", "local", map_) not in verdict
    assert len(claims) == 5 * len(MAPS) + 4 * len(MAPS)
    rows = read_csv(tmp_path / "eval.csv", EVAL_FIELDS)
    assert rows[0]["num_uavs"] == 1 and {r["case"] for r in rows} == {"global", "local"}
    assert len(read_csv(tmp_path / "curves.csv", CURVE_FIELDS)) == len(curves)
    assert "share of oracle gain" in text and "| M-AGCDRL |" in text
    # the same generator on reversed numbers says "fails"
    curves2, evals2 = fake_rows(lambda m, n: 6.0 - as_paper(m, n), saturating, lambda m: 1000.0 - ret_paper(m))
    claims2 = cl.case_claims(curves2, evals2, ["global"], list(MAPS), FAKE.curve_uavs, list(COUNTS), "global")
    text2 = render_report(dataclasses.replace(FAKE, information=("global",)), claims2, evals2, {}, {"command": "x"})
    table = text2.split("## Global information")[0]
    assert table.count("❌ fails") >= 3 * len(MAPS) and "✅ holds" in table  # offloading still saturates
    assert "## Local information" not in text2 and "**local**" not in table


def test_read_csv_names_the_bad_column(tmp_path):
    write_csv(tmp_path / "e.csv", [{"map": "grid10"}], ("map",))
    with pytest.raises(ConfigError, match="missing column"):
        read_csv(tmp_path / "e.csv", EVAL_FIELDS)
    (tmp_path / "c.csv").write_text(",".join(CURVE_FIELDS) + "\ngrid10,magcdrl,x,mos,0,0,1,2,3\n")
    with pytest.raises(ConfigError, match=r"c.csv:2: column num_uavs"):
        read_csv(tmp_path / "c.csv", CURVE_FIELDS)


# ----------------------------------------------------------------------------- profiles and jobs
LOCAL = dataclasses.replace(PAPER, information=("local",))


@pytest.mark.parametrize("profile", [QUICK, PAPER, LOCAL], ids=["quick", "paper", "paper-local"])
def test_job_list_covers_every_cell_of_every_case_once(profile):
    jobs = make_jobs(profile)
    names = [j.name for j in jobs]
    assert len(names) == len(set(names))
    counts = sorted({profile.curve_uavs, *profile.uav_counts})
    for map_ in profile.maps:
        for n in counts:
            cell = [j for j in jobs if j.map == map_ and j.num_uavs == n and j.reward == "mos"]
            assert sum(j.references for j in cell) == 1  # the references once per (map, N), for every case
            assert next(j for j in cell if j.references).algo == "magcdrl"
            for case in profile.information:
                assert sorted(j.algo for j in cell if case in j.cases) == sorted(profile.learners), (map_, n, case)
    for j in jobs:
        assert j.name.endswith(f"-{j.tag}") and j.config["env"]["observe_others"] is INFORMATION[j.cases[0]]
        shared = j.algo in CASE_FREE and len(profile.information) > 1
        assert (j.tag == "shared") is shared and (j.cases == profile.information if shared else len(j.cases) == 1)
    # Per case the M-AGCDRL and AC jobs; Q-learning's once for all cases; the reward jobs in one case.
    per_case = len(profile.maps) * len(counts) * (len(profile.learners) - 1)
    assert len(jobs) == per_case * len(profile.information) + per_case // 2 + len(profile.reward_maps)
    assert [j.cases for j in jobs if j.reward == "paper"] == [(profile.reward_case,)] * len(profile.reward_maps)
    slots = profile.overrides_dict().get("env", {}).get("episode_slots", 100)
    for j in jobs:
        assert j.config["total_steps"] == profile.episodes_of(j.algo) * slots, j.name
    assert {j.config["num_seeds"] for j in jobs} == {profile.num_seeds}
    if profile is PAPER:
        assert profile.episodes == 5000 and profile.num_seeds >= 5 and set(profile.maps) == {"grid10", "berlin"}
        assert profile.episodes_of("qlearning") >= profile.episodes  # a tuned, never smaller, baseline budget
        assert profile.information == ("global", "local") and len(jobs) == 52 and profile.reward_case == "global"
        assert "grid10-qlearning-n10-mos-shared" in names and "berlin-ac-n7-mos-local" in names
    if profile is LOCAL:  # one case: no job is shared, the reward comparison moves to it
        assert len(jobs) == 32 and "grid10-qlearning-n10-mos-local" in names and profile.reward_case == "local"


def test_qlearning_reads_nothing_the_information_case_changes():
    """``CASE_FREE``: the same keys give Q-learning the same tables and actions in both cases, while the
    observation maps the PPO learners read differ."""
    from small_env import small_env, small_trace

    from jaxmec.agents import qlearning

    trace = small_trace()
    out = {}
    for case, others in INFORMATION.items():
        env, params = small_env(trace, num_uavs=3, observe_others=others)
        algo = qlearning.build(env, params, 3 * 4 * 20, qlearning.QLearningConfig(num_envs=4, epsilon=0.5))
        state, _ = jax.jit(algo.make_chunk(3))(algo.init(jax.random.PRNGKey(0), params), params)
        obs, es = env.reset(jax.random.PRNGKey(1), params)
        act = algo.policy(state, obs, es, params, jax.random.PRNGKey(2))
        out[case] = (state.q, act, obs)
    (q_g, a_g, o_g), (q_l, a_l, o_l) = out["global"], out["local"]
    assert float(jnp.abs(q_g).sum()) > 0
    np.testing.assert_array_equal(np.asarray(q_g), np.asarray(q_l))
    np.testing.assert_array_equal(np.asarray(a_g), np.asarray(a_l))
    for field in ("action_mask", "uav_positions_m", "vector"):
        np.testing.assert_array_equal(np.asarray(getattr(o_g, field)), np.asarray(getattr(o_l, field)))
    assert not np.array_equal(np.asarray(o_g.global_map), np.asarray(o_l.global_map))


def test_eval_rows_serve_the_cases_of_the_job_and_the_references_every_case():
    from jaxmec.experiment.reproduce.collect import curve_rows, eval_rows

    jobs = {j.name: j for j in make_jobs(QUICK)}
    rep = {"mean_mos": 3.0, "offloading_rate": 0.2}
    result = {"policies": {p: {"replicates": [rep, rep]} for p in ("trained", "oracle")}}
    shared = eval_rows(jobs["grid10-qlearning-n2-mos-shared"], {"policies": {"trained": result["policies"]["trained"]}})
    assert sorted(r["case"] for r in shared) == ["global", "global", "local", "local"]
    refs = eval_rows(jobs["grid10-magcdrl-n2-mos-global"], result, QUICK.information)
    assert sorted((r["policy"], r["case"]) for r in refs if r["replicate"] == 0) == [
        ("oracle", "global"),
        ("oracle", "local"),
        ("trained", "global"),
    ]
    metrics = [{"seed": 0, "update": u, "env_steps": 40 * u, "episode_return": 1.0, "mean_mos": 3.0} for u in (1, 2)]
    assert {r["case"] for r in curve_rows(jobs["berlin-ac-n1-mos-local"], metrics, 40, 2)} == {"local"}
    assert len(curve_rows(jobs["berlin-qlearning-n1-mos-shared"], metrics, 40, 2)) == 4


def test_profile_validation():
    with pytest.raises(ConfigError, match="num_seeds"):
        Profile(name="x", num_seeds=1)
    with pytest.raises(ConfigError, match="reward_maps"):
        Profile(name="x", maps=("grid10",), reward_maps=("berlin",))
    with pytest.raises(ConfigError, match="UAV counts"):
        Profile(name="x", uav_counts=(0,))
    for bad in ((), ("global", "global"), ("partial",)):
        with pytest.raises(ConfigError, match="information must list distinct cases"):
            Profile(name="x", information=bad)
    with pytest.raises(ConfigError, match="env.observe_others is set by the information cases"):
        Profile(name="x", overrides=(("env.observe_others", False),))


def test_information_flag_selects_cases():
    from jaxmec.experiment.reproduce.profiles import parse_information
    from jaxmec.experiment.reproduce.run import plan, select_profile

    assert parse_information(None) is None
    assert parse_information("local, global") == ("global", "local")  # canonical order
    assert parse_information("local") == ("local",)
    for bad in ("", "global,partial"):
        with pytest.raises(ConfigError, match="--information"):
            parse_information(bad)
    assert select_profile("paper").information == ("global", "local")
    assert select_profile("paper", ("local",)).information == ("local",)
    text = plan("quick", ("global",))
    assert text.endswith(f"{len(make_jobs(dataclasses.replace(QUICK, information=('global',))))} jobs")
    assert "-local " not in text and "cases=global " in text


def test_out_dir_is_never_clobbered(tmp_path):
    from jaxmec.experiment.reproduce.jobs import prepare_out

    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("precious")
    with pytest.raises(ConfigError, match="holds no reproduction"):
        prepare_out(tmp_path / "other", QUICK, overwrite=False)
    assert (tmp_path / "other" / "keep.txt").read_text() == "precious"
    prepare_out(tmp_path / "r", QUICK, overwrite=False)
    changed = dataclasses.replace(QUICK, num_seeds=3)
    with pytest.raises(ConfigError, match="another spec.*differs in num_seeds"):
        prepare_out(tmp_path / "r", changed, overwrite=False)
    with pytest.raises(ConfigError, match="another spec.*differs in information"):  # another set of cases
        prepare_out(tmp_path / "r", dataclasses.replace(QUICK, information=("global",)), overwrite=False)
    table = prepare_out(tmp_path / "r", QUICK, overwrite=False).data["jobs"]  # same profile: resumed
    assert {e["status"] for e in table.values()} == {"pending"}
    assert table["grid10-qlearning-n2-mos-shared"]["cases"] == ["global", "local"]
    assert table["grid10-ac-n1-mos-local"]["cases"] == ["local"] and table["grid10-magcdrl-n1-mos-global"]["references"]


def test_workers_get_one_device_and_the_longest_jobs_first():
    from jaxmec.experiment.reproduce.jobs import job_cost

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
    claim_rows = [ln for ln in text.splitlines() if ln.startswith("| ") and " | grid10 | " in ln]
    assert len([ln for ln in claim_rows if " | global | " in ln]) == 5  # the reward-mode question: global only
    assert len([ln for ln in claim_rows if " | local | " in ln]) == 4
    assert "## Global information" in text and "## Local information" in text
    assert "**local**: an agent sees only itself" in text
    for case in ("global", "local"):
        pngs = ["fig6_grid10_reward", "fig10_mos_vs_n"] + (["fig7_berlin_reward"] if "berlin" in profile.maps else [])
        for png in pngs:
            assert (out / "figures" / f"{png}_{case}.png").stat().st_size > 1000
    evals = read_csv(out / "eval.csv", EVAL_FIELDS)
    methods = {(r["case"], r["map"], r["method"]) for r in evals}
    for case in ("global", "local"):
        for map_ in profile.maps:
            for m in ("magcdrl", "ac", "qlearning", "random", "static", "greedy", "lookahead", "oracle", "bs_only"):
                assert (case, map_, m) in methods, (case, map_, m)
    assert {r["map"] for r in evals} == set(profile.maps)
    assert all(np.isfinite(r["mean_mos"]) for r in evals)
    # The shared Q-learning job's rows are the same numbers in both cases; the learners' local jobs differ.
    q = {
        c: [r["mean_mos"] for r in evals if r["case"] == c and r["method"] == "qlearning"] for c in ("global", "local")
    }
    assert q["global"] == q["local"]
    configs = {n: json.loads((out / "runs" / n / "config.json").read_text()) for n in jobs}
    assert all(cfg["env"]["observe_others"] is n.endswith(("-global", "-shared")) for n, cfg in configs.items())
    curves = read_csv(out / "curves.csv", CURVE_FIELDS)
    assert {r["algo"] for r in curves} == {"magcdrl", "ac", "qlearning"}
    assert {r["case"] for r in curves} == {"global", "local"}

    # Resume: a job that lost its evaluation is evaluated again, nothing is retrained.
    victim = f"{profile.maps[-1]}-ac-n1-mos-local"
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
