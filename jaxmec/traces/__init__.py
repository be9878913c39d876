"""SUMO traces: build once with libsumo, store as arrays, load for the jitted env."""

from jaxmec.traces.schema import ARRAY_SCHEMA, SCHEMA_VERSION, TraceBank

__all__ = ["ARRAY_SCHEMA", "SCHEMA_VERSION", "TraceBank"]
