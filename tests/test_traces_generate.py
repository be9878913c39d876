"""``jaxmec traces generate`` (procedural maps) and map sets (``maps.toml``, ``generated:K``).

The recipe draws and option checks are pure and fast; the networks are written with SUMO's tools (about a
second each); one end-to-end generation builds two small maps (5 min recorded, 2 trace seeds, 64 slots).
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import jaxmec.traces.generate as gen
from jaxmec.commands import main
from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces import load, mapset, procedural, save
from jaxmec.traces.generate import GenerateConfig, generate
from jaxmec.traces.multimap import load_maps
from jaxmec.traces.network import read_net
from jaxmec.traces.scenarios import scenario_names
from jaxmec.traces.synthetic import make_synthetic_trace

SMALL = {"num_seeds": 2, "duration_s": 300.0, "warmup_s": 60.0, "max_slots": 64}


# ---------------------------------------------------------------- recipes


@settings(max_examples=40, deadline=None)
@given(family=st.sampled_from(procedural.FAMILIES), seed=st.integers(0, 2**32 - 1))
def test_recipe_draws_lie_in_their_ranges_and_repeat(family: str, seed: int) -> None:
    a = procedural.draw_recipe(family, np.random.default_rng(seed))
    assert a == procedural.draw_recipe(family, np.random.default_rng(seed))
    for key, (lo, hi) in procedural.SHAPE_RANGES[family].items():
        assert lo <= a.shape[key] <= hi, key
        assert isinstance(a.shape[key], int) == (key in procedural.INTEGER_KEYS)
    lo, hi = procedural.COMMON_RANGES["bs_fraction"]
    assert all(lo <= f <= hi for f in a.bs_fraction)
    lo, hi = procedural.COMMON_RANGES["vehicles_fraction"]
    assert lo <= a.vehicles_fraction <= hi
    assert (a.junction_type, a.tls_type) in procedural.CONTROLS
    assert family != "motorway" or a.junction_type == "priority"


def test_netgenerate_args_carry_the_recipe() -> None:
    r = procedural.Recipe(
        "spider", {"arms": 8, "circles": 4, "radius_m": 120.0, "lanes": 2, "speed_mps": 13.89}, "traffic_light",
        "actuated", 90.0, 0.5, (0.4, 0.6), 7,
    )  # fmt: skip
    args = procedural.netgenerate_args(r)
    pairs = dict(zip(args[:-1], args[1:], strict=True))
    assert pairs["--spider.arm-number"] == "8" and pairs["--spider.circle-number"] == "4"
    assert "--spider.omit-center" in args  # 8 arms
    assert pairs["--default.lanenumber"] == "2" and pairs["--tls.default-type"] == "actuated"
    assert pairs["--tls.cycle.time"] == "90" and pairs["--seed"] == "7"
    prio = dataclasses.replace(r, junction_type="priority", tls_type=None)
    assert "--tls.default-type" not in procedural.netgenerate_args(prio)


@pytest.mark.parametrize("family", procedural.FAMILIES)
def test_each_family_writes_a_connected_network_reproducibly(family: str, tmp_path: Path) -> None:
    recipe = procedural.draw_recipe(family, np.random.default_rng((3, procedural.FAMILIES.index(family))))
    a, b = tmp_path / "a.net.xml", tmp_path / "b" / "b.net.xml"
    b.parent.mkdir()
    procedural.write_network(recipe, a)
    procedural.write_network(recipe, b)
    digest = lambda p: hashlib.sha256(p.read_bytes().split(b"<net ", 1)[1]).hexdigest()
    assert digest(a) == digest(b)
    net = read_net(a)
    x0, y0, x1, y1 = net.bbox
    assert len(net.edge_ids) >= 8 and len(net.block_ids) >= 4
    if family in ("corridor", "motorway"):  # long and thin
        assert (x1 - x0) > 2 * (y1 - y0)


# ---------------------------------------------------------------- options


@pytest.mark.parametrize(
    ("change", "flag"),
    [
        ({"count": 0}, "--count"),
        ({"seed": -1}, "--seed"),
        ({"num_seeds": 1}, "--num-seeds"),
        ({"jobs": 0}, "--jobs"),
        ({"max_slots": 2}, "--max-slots"),
        ({"families": ("grid", "ring")}, "--families"),
        ({"families": ("grid", "grid")}, "--families"),
        ({"families": ()}, "--families"),
        ({"duration_s": 305.0}, "duration_s"),
        ({"dt_s": 0.0}, "dt_s"),
    ],
)
def test_options_out_of_range_are_refused_before_anything_is_written(change: dict, flag: str, tmp_path: Path) -> None:
    out = tmp_path / "maps"
    with pytest.raises(ConfigError, match=flag):
        generate(dataclasses.replace(GenerateConfig(**SMALL), **change), out)
    assert not out.exists()


def test_cli_refuses_a_bad_option_with_exit_status_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["traces", "generate", "-o", str(tmp_path / "m"), "--count", "3", "--families", "grid,ring"]) == 2
    assert "--families" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


# ---------------------------------------------------------------- map sets


def test_map_set_round_trip_and_expansion(tmp_path: Path) -> None:
    bank = make_synthetic_trace(1, num_seeds=2, num_frames=120)
    save(bank, tmp_path / "sub" / "one.npz")
    entries = [mapset.MapEntry(path="sub/one.npz", family="synthetic"), mapset.MapEntry(name="grid10")]
    path = mapset.write_map_set(tmp_path / "set.toml", entries, comment="two maps")
    assert mapset.read_map_set(path) == entries
    names = scenario_names(f"{path},berlin")
    assert names == [str((tmp_path / "sub" / "one.npz").resolve()), "grid10", "berlin"]
    maps = load_maps(str(path))
    assert maps.num_maps == 2 and maps.banks[0].num_seeds == 2


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        ('[[map]]\npath = "missing.npz"\n', TraceError, r"map 1: .*missing\.npz does not exist"),
        ('[[map]]\nname = "grid10"\npath = "x.npz"\n', ConfigError, "exactly one of path"),
        ('[[map]]\nname = "grid10"\nweight = 2\n', ConfigError, "unknown key"),
        ('[[map]]\nname = ""\n', ConfigError, "non-empty string"),
        ("maps = 3\n", ConfigError, r"\[\[map\]\]"),
        ("[[map]\n", ConfigError, "not a readable TOML"),
    ],
)
def test_bad_map_sets_name_the_file_and_the_map(text: str, error: type, match: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(error, match=match) as info:
        scenario_names(str(path))
    assert str(path) in str(info.value)


def test_map_set_with_another_dt_is_refused(tmp_path: Path) -> None:
    bank = make_synthetic_trace(2, num_seeds=2, num_frames=120)
    save(dataclasses.replace(bank, dt_s=5.0), tmp_path / "dt5.npz")
    entries = [mapset.MapEntry(name="grid10"), mapset.MapEntry(path="dt5.npz")]
    path = mapset.write_map_set(tmp_path / "set.toml", entries)
    with pytest.raises(TraceError, match="dt_s"):
        load_maps(str(path))


def test_train_refuses_a_map_set_naming_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "set.toml"
    path.write_text('[[map]]\nname = "grid10"\n\n[[map]]\npath = "gone.npz"\n')
    run = tmp_path / "run"
    assert main(["train", "--scenario", str(path), "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "gone.npz does not exist" in err and "map 2" in err
    assert not run.exists()


def test_generated_scenario_names(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(mapset.MAP_CACHE_ENV, str(tmp_path))
    names = scenario_names("generated:6:3")
    folder = tmp_path / f"generated-s3-v{mapset.GENERATOR_VERSION}"
    fams = [*procedural.FAMILIES, procedural.FAMILIES[0]]
    assert names == [str(folder / f"{f}-{i:03d}.npz") for i, f in enumerate(fams)]
    assert scenario_names("generated:2") == [n.replace("generated-s3", "generated-s0") for n in names[:2]]
    for bad in ("generated:0", "generated:x", "generated:2:1:1", "generated:"):
        with pytest.raises(ConfigError, match="generated:K"):
            scenario_names(bad)


# ---------------------------------------------------------------- end to end


def test_generate_builds_healthy_maps_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = GenerateConfig(count=2, seed=5, families=("grid", "motorway"), **SMALL)
    entries = generate(cfg, tmp_path)
    assert [e.path for e in entries] == ["grid-000.npz", "motorway-001.npz"]
    for i, e in enumerate(entries):
        bank = load(tmp_path / str(e.path))
        gen = bank.meta["generator"]
        assert (gen["seed"], gen["index"], gen["family"]) == (5, i, e.family)
        assert bank.meta["health"]["in_area_mean"] > 0 and bank.num_seeds == 2
        frac = np.asarray(bank.bs_position) / np.asarray(bank.area)
        assert np.allclose(frac, gen["recipe"]["bs_fraction"], atol=1e-4)
    assert mapset.read_map_set(tmp_path / "maps.toml") == entries
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.npz")}
    capsys.readouterr()
    generate(cfg, tmp_path)  # everything there already: nothing rebuilt
    assert "2 of 2 map(s) already" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.glob("*.npz")} == before
    assert load_maps(str(tmp_path / "maps.toml")).num_maps == 2


def test_generated_maps_are_built_once_into_the_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv(mapset.MAP_CACHE_ENV, str(tmp_path))
    calls = []

    def fake_generate(cfg: GenerateConfig, out: Path, log: object = None) -> list:
        calls.append((cfg.count, cfg.seed, cfg.families, Path(out)))
        for p in mapset.generated_paths(cfg.count, cfg.seed):
            Path(p).parent.mkdir(parents=True, exist_ok=True)
            Path(p).touch()
        return []

    monkeypatch.setattr(gen, "generate", fake_generate)
    gen.materialise(["grid10", "generated:3:4"])
    gen.materialise(["generated:3:4", "generated:2:4"])  # all there: nothing built
    assert calls == [(3, 4, procedural.FAMILIES, mapset.generated_folder(4))]
