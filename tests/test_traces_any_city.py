"""Traces on road networks the built-in scenarios were not tuned on.

Every network here is generated in the test with SUMO's own tools (netgenerate ``--spider`` and
``--rand`` of two sizes, ``--grid``) or written as a small OpenStreetMap file; durations are
short (10 min) so that the calibrations, builds and checks stay fast. The health detector (stuck
vehicles, overflow, the gridlock measures, ``--strict``) is tested in test_traces_health.py.
"""

from __future__ import annotations

import bz2
import gzip
import math
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from generated_nets import generated_nets, netgenerate

from jaxmec.commands import main
from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces import TraceBank, load
from jaxmec.traces.build import BuildConfig, build, config_from_meta
from jaxmec.traces.calibrate import calibrate_period, default_target, next_period
from jaxmec.traces.health import assess, problems
from jaxmec.traces.network import read_net

SHORT = {"duration_s": 600.0, "warmup_s": 120.0, "dt_s": 10.0}
SHORT_ARGS = ["--duration", "600", "--warmup", "120", "--no-progress"]


@pytest.fixture(scope="module")
def nets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The generated networks of :func:`generated_nets.generated_nets`."""
    return generated_nets(tmp_path_factory.mktemp("nets"))


def _osm_grid(n: int, highway: str = "residential") -> str:
    """An OpenStreetMap XML grid of ``n x n`` nodes ~100 m apart, one way per row and column."""
    nodes = [
        f'<node id="{1 + i * n + j}" lat="{52.5 + 0.0009 * i:.6f}" lon="{13.4 + 0.00147 * j:.6f}"/>'
        for i in range(n)
        for j in range(n)
    ]
    ways = []
    for i in range(n):
        for k, refs in enumerate(([1 + i * n + j for j in range(n)], [1 + j * n + i for j in range(n)])):
            nds = "".join(f'<nd ref="{r}"/>' for r in refs)
            ways.append(f'<way id="{2 * i + k + 1}">{nds}<tag k="highway" v="{highway}"/></way>')
    return "\n".join(['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6">', *nodes, *ways, "</osm>", ""])


def _in_area_mean(bank: TraceBank) -> float:
    return (float(bank.present.sum()) + float(bank.overflow.sum())) / (bank.num_seeds * bank.num_frames)


# ---------------------------------------------------------------- calibration


@pytest.fixture(scope="module", params=["spider", "rand_large"])
def calibrated(
    request: pytest.FixtureRequest, nets: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path, float]:
    """A CLI build calibrated to a target: spider with --vehicles 30 (M = 64) and uniform
    demand, rand with the hotspot demand and the default target (70% of M = 40 -> 28)."""
    name = request.param
    out = tmp_path_factory.mktemp(f"cal_{name}") / f"{name}.npz"
    if name == "spider":
        extra, target = ["--vehicles", "30", "--max-slots", "64", "--hotspots", "none"], 30.0
    else:
        extra, target = ["--max-slots", "40"], 28.0
    argv = ["traces", "build", "--net", str(nets[name]), "--seeds", "0", "1", *SHORT_ARGS, *extra, "-o", str(out)]
    assert main(argv) == 0
    return name, out, target


def test_calibration_lands_within_15_percent(calibrated: tuple[str, Path, float]) -> None:
    """Mean stored vehicles per frame (over seeds and frames) within 15% of the target."""
    _, path, target = calibrated
    bank = load(path)
    present_mean = float(bank.present.sum(axis=2).mean())
    assert abs(present_mean / target - 1) <= 0.15, (present_mean, target)
    assert int(bank.overflow.sum()) == 0
    ins = bank.meta["insertion"]
    assert ins["target_vehicles"] == target
    pilots = ins["calibration"]
    assert 1 <= len(pilots) <= 8 and pilots[-1][0] == ins["period_s"]
    assert abs(pilots[-1][1] / target - 1) <= 0.05, "the last pilot met the 5% tolerance"
    assert bank.meta["config"]["target_vehicles"] == target


def test_calibrated_bank_is_healthy_and_info_prints_it(
    calibrated: tuple[str, Path, float], capsys: pytest.CaptureFixture
) -> None:
    _, path, target = calibrated
    bank = load(path)
    report = assess(bank)
    assert problems(report, target) == []
    assert bank.meta["health"] == report, "the build stored the report"
    assert main(["traces", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"mean {report['in_area_mean']:.1f}" in out
    assert f"{report['stuck_vehicles']} of {report['vehicles']} vehicles" in out
    assert f"overflow {report['overflow']} vehicle-frames" in out
    assert f"{100 * report['short_frame_share']:.1f}%" in out
    assert "health: ok" in out and "WARNING" not in out
    assert f"calibrated for --vehicles {target:g}" in out


def test_rebuild_from_meta_is_identical(calibrated: tuple[str, Path, float]) -> None:
    """A calibrated bank records its period: config_from_meta rebuilds seed 0 exactly."""
    _, path, _ = calibrated
    bank = load(path)
    cfg = config_from_meta(bank.meta, seeds=(0,))
    assert cfg.gridlock_measures and cfg.anti_gridlock == "auto"
    again = build(cfg, progress=False)
    for name in ("positions", "present", "speeds", "vehicle_ids", "block_density"):
        np.testing.assert_array_equal(getattr(again, name)[0], getattr(bank, name)[0], name)


def test_default_target_only_for_net_and_osm() -> None:
    assert default_target(BuildConfig(scenario=None, net="x.net.xml", max_slots=100)) == 70.0
    assert default_target(BuildConfig(scenario=None, osm="x.osm")) == 89.6
    assert default_target(BuildConfig(scenario="grid10")) is None
    assert default_target(BuildConfig(scenario=None, net="x", insertion_period_s=2.0)) is None
    assert default_target(BuildConfig(scenario=None, net="x", routes="r.rou.xml")) is None


def test_next_period_converges_on_a_power_law() -> None:
    """n = 120 / p^1.6 (congesting): the search reaches 5% within a few steps from far away."""
    n_of = lambda p: 120.0 / p**1.6
    for start in (0.05, 1.0, 30.0):
        tried = [(start, n_of(start))]
        while abs(tried[-1][1] / 40 - 1) > 0.05:
            p = next_period(tried, 40.0)
            tried.append((p, n_of(p)))
            assert len(tried) <= 8, tried


def test_next_period_stays_in_the_bracket() -> None:
    """At a cliff (gridlock above a demand) steps never leave the bracketing pilots."""
    n_of = lambda p: 500.0 if p < 1.8 else 40.0 / p
    tried = [(1.0, n_of(1.0)), (4.0, n_of(4.0))]
    for _ in range(6):
        p = next_period(tried, 30.0)
        lo = max(pp for pp, n in tried if n > 30)
        hi = min(pp for pp, n in tried if n < 30)
        assert lo < p < hi, (p, tried)
        tried.append((p, n_of(p)))


def test_calibration_failure_names_the_periods(nets: dict[str, Path]) -> None:
    cfg = BuildConfig(
        scenario=None, net=str(nets["rand_small"]), duration_s=300.0, warmup_s=60.0, max_slots=64, hotspots="none"
    )
    with pytest.raises(TraceError, match="2 pilot runs") as exc:
        calibrate_period(cfg, 30.0, progress=False, tolerance=1e-6, max_pilots=2)
    msg = str(exc.value)
    assert "--vehicles 30" in msg and msg.count("->") == 3  # closest + 2 tried
    with pytest.raises(ConfigError, match="--vehicles"):
        calibrate_period(cfg, 65.0, progress=False)  # more than M = 64


# ---------------------------------------------------------------- inputs


def _arrays_equal(a: TraceBank, b: TraceBank) -> bool:
    return all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ("positions", "present", "speeds", "vehicle_ids", "block_density")
    )


def test_compressed_net_inputs_give_the_same_bank(nets: dict[str, Path], tmp_path: Path) -> None:
    plain = nets["grid"]
    gz = tmp_path / "grid.net.xml.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes()))
    bz = tmp_path / "grid.net.xml.bz2"
    bz.write_bytes(bz2.compress(plain.read_bytes()))
    cfg = BuildConfig(
        scenario=None,
        net=str(plain),
        duration_s=200.0,
        warmup_s=60.0,
        insertion_period_s=3.0,
        max_slots=32,
        hotspots="none",
    )
    banks = [build(replace(cfg, net=str(p)), progress=False) for p in (plain, gz, bz)]
    assert banks[0].present.any()
    assert all(_arrays_equal(banks[0], b) for b in banks[1:])
    assert len({b.meta["network"]["net_sha256"] for b in banks}) == 1
    assert [b.meta["network"]["source"] for b in banks] == [plain.name, gz.name, bz.name]
    assert read_net(bz).stats == read_net(plain).stats


def test_osm_plain_gzip_bzip2(tmp_path: Path) -> None:
    text = _osm_grid(4).encode()
    files = [tmp_path / "city.osm", tmp_path / "city.osm.gz", tmp_path / "city.osm.bz2"]
    files[0].write_bytes(text)
    files[1].write_bytes(gzip.compress(text))
    files[2].write_bytes(bz2.compress(text))
    cfg = BuildConfig(
        scenario=None,
        osm=str(files[0]),
        duration_s=200.0,
        warmup_s=60.0,
        insertion_period_s=3.0,
        max_slots=32,
        hotspots="none",
    )
    banks = [build(replace(cfg, osm=str(f)), progress=False) for f in files]
    assert banks[0].num_blocks >= 4 and banks[0].present.any()
    assert all(_arrays_equal(banks[0], b) for b in banks[1:])
    assert len({b.meta["network"]["net_sha256"] for b in banks}) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f.name for f in files)


def test_no_passenger_roads_keeps_a_clear_error(tmp_path: Path) -> None:
    osm = tmp_path / "paths.osm"
    osm.write_text(_osm_grid(3, highway="footway"))
    with pytest.raises(TraceError, match=r"paths\.osm has no roads that allow 'passenger'"):
        build(BuildConfig(scenario=None, osm=str(osm), **SHORT), progress=False)
    net = netgenerate(tmp_path / "walk.net.xml", "--grid", "--grid.number", "2", "--default.allow", "pedestrian")
    with pytest.raises(TraceError, match=r"walk\.net\.xml has no lanes that allow 'passenger'"):
        build(BuildConfig(scenario=None, net=str(net), **SHORT), progress=False)


@pytest.mark.parametrize(
    ("flag", "name", "content", "needle"),
    [
        ("--net", "cut.net.xml.gz", lambda g: gzip.compress(g)[:200], "not readable"),
        ("--net", "bad.net.xml.bz2", lambda g: b"BZh9" + b"\0" * 64, "not a readable bzip2"),
        ("--net", "map.osm", lambda g: _osm_grid(2).encode(), "not a SUMO network.*--osm"),
        ("--net", "junk.net.xml", lambda g: b"hello", "not valid XML"),
        ("--osm", "net.osm", lambda g: g, "not OpenStreetMap XML.*--net"),
        ("--osm", "cut.osm.bz2", lambda g: bz2.compress(_osm_grid(3).encode())[:100], "not readable"),
        ("--osm", "empty.osm", lambda g: b"", "not"),
        ("--osm", "missing.osm", None, "does not exist"),
    ],
)
def test_bad_input_files_exit_2_naming_the_file(
    flag: str,
    name: str,
    content,
    needle: str,
    nets: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content(nets["grid"].read_bytes()))
    out = tmp_path / "o.npz"
    assert main(["traces", "build", flag, str(path), "--period", "3", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxmec: error: ") and str(path) in err
    assert any(re.search(needle, line) for line in err.splitlines()), err
    assert not out.exists()


def test_relative_paths_work(nets: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shutil.copy(nets["grid"], tmp_path / "g.net.xml")
    monkeypatch.chdir(tmp_path)
    argv = [
        "traces",
        "build",
        "--net",
        "g.net.xml",
        "--period",
        "3",
        "--duration",
        "100",
        "--warmup",
        "30",
        "--hotspots",
        "none",
        "--keep-work",
        "work",
        "--no-progress",
        "-o",
        "g.npz",
    ]
    assert main(argv) == 0
    assert load(tmp_path / "g.npz").present.any() and (tmp_path / "work" / "trips_s0.rou.xml").is_file()


# ---------------------------------------------------------------- flags


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--vehicles", "0"], "--vehicles: expected a target in (0, --max-slots = 128]"),
        (["--vehicles", "129"], "--vehicles: expected a target in (0, --max-slots = 128]"),
        (["--vehicles", "50", "--max-slots", "40"], "--max-slots = 40"),
        (["--vehicles", "nan"], "--vehicles"),
        (["--stuck-speed", "0"], "--stuck-speed: expected a speed > 0 m/s"),
        (["--stuck-time", "-5"], "--stuck-time: expected a duration > 0 s"),
        (["--stuck-time", "inf"], "--stuck-time"),
        (["--output-dir"], "-o/--output: '"),
        (["--output-txt"], "-o/--output: expected a .npz file name"),
    ],
)
def test_cli_flag_errors_exit_2_and_write_nothing(
    extra: list[str], needle: str, nets: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "o.npz"
    if extra == ["--output-dir"]:
        extra, out = [], tmp_path / "adir.npz"
        out.mkdir()
    elif extra == ["--output-txt"]:
        extra, out = [], tmp_path / "o.txt"
    argv = ["traces", "build", "--net", str(nets["grid"]), *extra, "-o", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxmec: error: ") and needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == (["adir.npz"] if out.is_dir() else [])


def test_cli_vehicles_with_routes_and_info_flags(
    nets: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    routes = tmp_path / "r.rou.xml"
    routes.write_text("<routes/>")
    assert (
        main(
            [
                "traces",
                "build",
                "--net",
                str(nets["grid"]),
                "--routes",
                str(routes),
                "--vehicles",
                "10",
                "-o",
                str(tmp_path / "o.npz"),
            ]
        )
        == 2
    )
    assert "--vehicles: cannot calibrate" in capsys.readouterr().err
    for extra, needle in ((["--lam", "0"], "--lam: expected"), (["--stuck-time", "0"], "--stuck-time")):
        assert main(["traces", "info", "grid10", *extra]) == 2
        assert needle in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["traces", "build", "--net", str(nets["grid"]), "--anti-gridlock", "maybe", "-o", "x.npz"])
    assert exc.value.code == 2 and "--anti-gridlock" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="anti_gridlock"):
        BuildConfig(anti_gridlock="yes").validate()
    with pytest.raises(ConfigError, match="vehicles"):
        BuildConfig(target_vehicles=200.0).validate()
    assert not (tmp_path / "o.npz").exists()


def test_cli_help_documents_the_new_flags(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["traces", "build", "--help"])
    out = capsys.readouterr().out
    for word in ("--anti-gridlock", "--strict", "--stuck-speed", "--stuck-time", ".bz2", "70%", "(m/s)", "in the area"):
        assert word in out, word
    with pytest.raises(SystemExit):
        main(["traces", "info", "--help"])
    out = capsys.readouterr().out
    assert "--stuck-time" in out and "health" in out
    assert math.isclose(0.7 * 128, default_target(BuildConfig(scenario=None, net="x")) or 0, rel_tol=1e-3)


@pytest.mark.slow
def test_full_hour_on_a_generated_city_size_network(tmp_path: Path) -> None:
    """The shipped banks' shape (1 h, dt 10 s, M 128) on a 1.2 km spider with lights:
    --vehicles 100 lands within 15% over two seeds and the bank passes the health check."""
    net = netgenerate(
        tmp_path / "spider.net.xml",
        "--spider",
        "--spider.arm-number",
        "8",
        "--spider.circle-number",
        "6",
        "--spider.space-radius",
        "100",
        "--spider.omit-center",
        "--default-junction-type",
        "traffic_light",
        "--tls.default-type",
        "actuated",
    )
    out = tmp_path / "spider.npz"
    assert (
        main(
            [
                "traces",
                "build",
                "--net",
                str(net),
                "--seeds",
                "0",
                "1",
                "--vehicles",
                "100",
                "--strict",
                "--no-progress",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    bank = load(out)
    assert bank.num_frames == 360 and bank.num_slots == 128
    assert abs(float(bank.present.sum(axis=2).mean()) / 100 - 1) <= 0.15
    assert problems(bank.meta["health"], 100.0) == []
