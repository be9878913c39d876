"""SUMO traces: build once with libsumo, store as arrays, load for the jitted env.

``load(path_or_name) -> TraceBank`` reads and validates a bank; ``save(bank, path)`` writes one
atomically; ``default_trace_path('grid10')`` resolves a shipped bank (package data,
``jaxmec/traces/banks/<name>.npz``); :mod:`jaxmec.traces.scenarios` resolves ``--scenario`` names and splits a bank's
trace seeds. Building needs SUMO and lives in :mod:`jaxmec.traces.build` (``jaxmec traces build``), with
:mod:`~jaxmec.traces.calibrate` (``--vehicles``), :mod:`~jaxmec.traces.gridlock` (``--anti-gridlock``) and
:mod:`~jaxmec.traces.health` (the gridlock / overflow check of a bank, also of old banks).

Data flows one way: **traces** -> simulator -> agents -> experiment -> commands; this package
imports only the base modules (:mod:`jaxmec.errors`, :mod:`jaxmec.validation`).
"""

from jaxmec.traces.io import default_trace_path, load, save, validate
from jaxmec.traces.schema import ARRAY_SCHEMA, SCHEMA_VERSION, TraceBank

__all__ = [
    "ARRAY_SCHEMA",
    "SCHEMA_VERSION",
    "TraceBank",
    "default_trace_path",
    "load",
    "save",
    "validate",
]
