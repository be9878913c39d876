"""SUMO traces: build once with libsumo, store as arrays, load for the jitted env.

``load(path_or_name) -> TraceBank`` reads and validates a bank; ``save(bank, path)``
writes one atomically; ``default_trace_path('grid10')`` resolves a shipped bank
(``traces/<name>.npz`` in the repository). Building needs SUMO and lives in
``jaxmec.traces.build`` (used by ``jaxmec traces build``).

The names are imported lazily (PEP 562), so that ``import jaxmec.traces.cli`` (done
by ``jaxmec --help``) does not pay for NumPy/flax.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from jaxmec.traces.io import default_trace_path, load, save, validate
    from jaxmec.traces.schema import ARRAY_SCHEMA, SCHEMA_VERSION, TraceBank

_EXPORTS: dict[str, str] = {
    "ARRAY_SCHEMA": "jaxmec.traces.schema",
    "SCHEMA_VERSION": "jaxmec.traces.schema",
    "TraceBank": "jaxmec.traces.schema",
    "default_trace_path": "jaxmec.traces.io",
    "load": "jaxmec.traces.io",
    "save": "jaxmec.traces.io",
    "validate": "jaxmec.traces.io",
}

__all__ = [
    "ARRAY_SCHEMA",
    "SCHEMA_VERSION",
    "TraceBank",
    "default_trace_path",
    "load",
    "save",
    "validate",
]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxmec.traces' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
