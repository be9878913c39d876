"""SUMO networks generated for the any-city trace tests (a helper module, not collected by pytest).

Used by test_traces_any_city.py and test_traces_health.py, each through its own module-scoped fixture.
"""

from __future__ import annotations

from pathlib import Path

from jaxmec.traces.sumo_tools import run_tool

#: The deliberate jam: uniform demand, 8 min recorded.
JAM = {"duration_s": 480.0, "warmup_s": 120.0, "hotspots": "none"}


def netgenerate(out: Path, *args: str) -> Path:
    """Run SUMO's netgenerate with ``args`` (seed 0) into ``out``; returns ``out``."""
    run_tool("netgenerate", [*args, "--seed", "0", "--no-warnings", "true", "--output-file", str(out)])
    return out


def generated_nets(d: Path) -> dict[str, Path]:
    """Generated networks in ``d``: spider (~450 m), rand of two sizes (~450 m, ~800 m), a 3 x 3 grid."""
    return {
        "spider": netgenerate(
            d / "spider.net.xml",
            "--spider",
            "--spider.arm-number",
            "5",
            "--spider.circle-number",
            "3",
            "--spider.space-radius",
            "80",
        ),
        "rand_small": netgenerate(
            d / "rand_small.net.xml",
            "--rand",
            "--rand.iterations",
            "30",
            "--rand.min-distance",
            "60",
            "--rand.max-distance",
            "120",
        ),
        "rand_large": netgenerate(
            d / "rand_large.net.xml",
            "--rand",
            "--rand.iterations",
            "60",
            "--rand.min-distance",
            "60",
            "--rand.max-distance",
            "120",
        ),
        "grid": netgenerate(d / "grid.net.xml", "--grid", "--grid.number", "3", "--grid.length", "100"),
    }
