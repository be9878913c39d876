"""Optional dependencies (the ``pyproject.toml`` extras), imported on demand with a clear error.

jaxmec's core needs none of them; a feature that does (a tracker, the Ray backend, the JaxMARL
adapter) calls :func:`require` where it starts, so a missing package is reported as
"install jaxmec[EXTRA]" before anything is written, never as a bare ``ModuleNotFoundError``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from jaxmec.errors import ConfigError

#: ``module -> extra`` of every optional dependency.
EXTRAS: dict[str, str] = {
    "tensorboardX": "tensorboard",
    "wandb": "wandb",
    "ray": "ray",
    "jaxmarl": "jaxmarl",
}


def require(module: str, feature: str) -> ModuleType:
    """Import ``module`` (an optional dependency) for ``feature``; ConfigError with the install command if absent."""
    extra = EXTRAS.get(module.split(".")[0])
    if extra is None:
        raise ValueError(f"require: {module!r} is not a declared optional dependency ({sorted(EXTRAS)})")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(
            f"{feature} needs the optional package {module.split('.')[0]!r}, which is not installed "
            f"({exc}); install it with: pip install 'jaxmec[{extra}]'"
        ) from exc
