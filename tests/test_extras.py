"""Optional dependencies: a missing extra is a clear "install jaxmec[EXTRA]" error, never a bare ImportError."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from jaxmec import extras
from jaxmec.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_a_missing_optional_package_names_the_extra_that_installs_it(monkeypatch):
    def missing(name: str):
        raise ModuleNotFoundError(f"No module named {name!r}")

    monkeypatch.setattr(extras.importlib, "import_module", missing)
    with pytest.raises(ConfigError, match=r"--logger wandb needs the optional package 'wandb'.*jaxmec\[wandb\]"):
        extras.require("wandb", "--logger wandb")


def test_an_installed_optional_package_is_returned_and_undeclared_ones_are_refused():
    assert extras.require("tensorboardX", "--logger tensorboard").__name__ == "tensorboardX"
    with pytest.raises(ValueError, match="not a declared optional dependency"):
        extras.require("torch", "x")


def _extras_named(optional: dict[str, list[str]], name: str) -> set[str]:
    """The extras that installing ``jaxmec[name]`` pulls in: ``name`` and those it names (``jaxmec[a,b]``), nested."""
    out = {name}
    for dep in optional[name]:
        if dep.startswith("jaxmec["):
            for inner in dep[len("jaxmec[") : dep.index("]")].split(","):
                out |= _extras_named(optional, inner.strip())
    return out


def test_every_declared_extra_exists_in_pyproject_and_dev_installs_them_all():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    optional = project["optional-dependencies"]
    in_dev = _extras_named(optional, "dev")
    for module, extra in extras.EXTRAS.items():
        assert extra in optional, f"{module}: extra {extra!r} missing from pyproject.toml"
        assert extra in in_dev, f"{module}: extra {extra!r} is not installed by jaxmec[dev] ({sorted(in_dev)})"
