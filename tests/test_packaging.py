"""Packaging (pyproject.toml): the version in one place, the package data, dependencies that match the imports.

The wheel itself is built, installed into a fresh venv and run from an empty folder by CI (.ci/run, step
``wheel``); these tests check the declarations that step relies on, on the source.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import jaxmec
from jaxmec.traces.io import SHIPPED_DIR, available_traces, shipped_traces_dir

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
EXTRAS: dict[str, list[str]] = PROJECT["optional-dependencies"]
#: Import names that differ from their distribution's name.
DISTRIBUTION_OF = {
    "absl": "absl-py",
    "orbax": "orbax-checkpoint",
    "sumo": "eclipse-sumo",
    "pytest_timeout": "pytest-timeout",
    "xdist": "pytest-xdist",
}
#: Runtime dependencies that jaxmec never imports itself: JAX's CPU backend, and the sumolib that
#: SUMO's randomTrips.py imports in `jaxmec traces build`, and SUMO's data files (both pinned with the rest of SUMO).
NOT_IMPORTED_OK = {"jaxlib", "sumolib", "sumo-data"}


def _name(requirement: str) -> str:
    """The distribution name of a requirement (``"jax>=0.10,<0.13"`` -> ``"jax"``), lowercase."""
    match = re.match(r"[A-Za-z0-9._-]+", requirement)
    assert match, requirement
    return match.group(0).lower()


def _extra(name: str) -> set[str]:
    """The distributions of an extra, with the extras it names (``jaxmec[a,b]``) expanded."""
    out: set[str] = set()
    for req in EXTRAS[name]:
        if req.startswith("jaxmec["):
            for inner in req[len("jaxmec[") : req.index("]")].split(","):
                out |= _extra(inner.strip())
        else:
            out.add(_name(req))
    return out


def _third_party_imports(paths: list[Path], local: set[str]) -> dict[str, str]:
    """Top-level third-party module -> the first file importing it (stdlib, jaxmec and ``local`` left out)."""
    found: dict[str, str] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            else:
                continue
            for mod in mods:
                top = mod.split(".")[0]
                if top not in sys.stdlib_module_names and top != "jaxmec" and top not in local:
                    found.setdefault(top, str(path.relative_to(ROOT)))
    return found


def test_version_is_written_once() -> None:
    """pyproject reads jaxmec.__version__ (a literal, so setuptools reads it without importing jax)."""
    assert "version" not in PROJECT and PROJECT["dynamic"] == ["version"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "jaxmec.__version__"}
    tree = ast.parse((ROOT / "jaxmec" / "__init__.py").read_text())
    literal = [
        n.value.value
        for n in tree.body
        if isinstance(n, ast.Assign)
        and [getattr(t, "id", None) for t in n.targets] == ["__version__"]
        and isinstance(n.value, ast.Constant)
    ]
    assert literal == [jaxmec.__version__]
    assert importlib.metadata.version("jaxmec") == jaxmec.__version__, "reinstall: pip install -e '.[dev]'"


def test_package_data_ships_the_banks_and_py_typed() -> None:
    data = PYPROJECT["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data["jaxmec"] and (ROOT / "jaxmec" / "py.typed").is_file()
    assert f"{SHIPPED_DIR}/*.npz" in data["jaxmec.traces"]
    assert shipped_traces_dir() == ROOT / "jaxmec" / "traces" / SHIPPED_DIR
    assert available_traces() == ["berlin", "grid10"]
    assert not (ROOT / "traces").exists(), "the shipped banks live in jaxmec/traces/banks/"


def test_package_data_ships_the_general_policy() -> None:
    from jaxmec.experiment.policyfile import SHIPPED_POLICY_DIR, shipped_policies

    assert f"{SHIPPED_POLICY_DIR}/*.policy" in PYPROJECT["tool"]["setuptools"]["package-data"]["jaxmec.experiment"]
    assert shipped_policies() == ["general"]
    assert (ROOT / "jaxmec" / "experiment" / SHIPPED_POLICY_DIR / "general.policy").is_file()


def test_runtime_dependencies_are_what_jaxmec_imports() -> None:
    runtime = {_name(r) for r in PROJECT["dependencies"]}
    optional = set().union(*(_extra(e) for e in ("jaxmarl", "pettingzoo", "tensorboard", "wandb", "ray", "torchrl")))
    imported = _third_party_imports(sorted((ROOT / "jaxmec").rglob("*.py")), set())
    dists = {DISTRIBUTION_OF.get(m, m).lower(): f for m, f in imported.items()}
    # extras.py names the optional packages it imports on demand (importlib): those are extras.
    undeclared = {d: f for d, f in dists.items() if d not in runtime | optional}
    assert not undeclared, f"imported but not a dependency: {undeclared}"
    unused = runtime - set(dists) - NOT_IMPORTED_OK
    assert not unused, f"runtime dependencies jaxmec never imports (move them to an extra): {sorted(unused)}"


def test_the_test_extra_covers_the_suite() -> None:
    local = {p.stem for p in (ROOT / "tests").glob("*.py")} | {p.stem for p in (ROOT / "benchmarks").glob("*.py")}
    imported = _third_party_imports(sorted((ROOT / "tests").glob("*.py")), local)
    runtime = {_name(r) for r in PROJECT["dependencies"]}
    have = runtime | _extra("test") | _extra("bench")
    missing = {m: f for m, f in imported.items() if DISTRIBUTION_OF.get(m, m).lower() not in have}
    assert not missing, f"tests import packages no extra installs: {missing}"
    assert _extra("dev") == _extra("test") | _extra("docs") | _extra("lint")
    assert {"pytest", "pytest-xdist", "pytest-timeout", "hypothesis"} <= _extra("test")
    integrations = {"jaxmarl", "pettingzoo", "gymnasium", "tensorboardx", "wandb", "ray", "torchrl", "tensordict"}
    assert integrations <= _extra("test")
    assert {"ruff", "import-linter", "build"} <= _extra("lint")
    ruff = next(r for r in EXTRAS["lint"] if _name(r) == "ruff")
    assert "<" in ruff, "ruff is held to one minor release (ruff format --check must be stable)"
