"""The host a run or a benchmark ran on: CPU model, family / model and vector extensions.

Hosts that report the same model name (``AMD EPYC``) can be of different kinds, and XLA:CPU compiles for the
kind it finds: the speed of every program, and the last bits of float32 reductions, differ between an AVX2
host and an AVX-512 one (README command 1 trains to ``3.3585`` on one 2-core EPYC kind and to ``3.3616`` on
another, from the same code; docs/performance.md). So ``run.json``, the reproduction report and the benchmarks'
result files record :func:`cpu_details`.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

#: The x86 vector extensions :func:`cpu_details` reports, when the CPU has them.
SIMD_FLAGS: tuple[str, ...] = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16")


def cpu_details(cpuinfo: str | os.PathLike[str] = "/proc/cpuinfo") -> dict[str, Any]:
    """``{"cpu": model name, "cpu_family_model": "F/M" or None, "simd": [...], "cores": n}``.

    Read from the first processor's block of ``cpuinfo`` (Linux); elsewhere the model is
    ``platform.processor()`` (or the machine type) and the other fields are empty.
    """
    out: dict[str, Any] = {
        "cpu": platform.processor() or platform.machine() or "unknown",
        "cpu_family_model": None,
        "simd": [],
        "cores": os.cpu_count(),
    }
    fields: dict[str, str] = {}
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            if not line.strip():
                break
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        return out
    out["cpu"] = fields.get("model name", out["cpu"])
    if "cpu family" in fields and "model" in fields:
        out["cpu_family_model"] = f"{fields['cpu family']}/{fields['model']}"
    flags = set(fields.get("flags", "").split())
    out["simd"] = [f for f in SIMD_FLAGS if f in flags]
    return out


def describe(details: dict[str, Any] | None = None) -> str:
    """One line: ``AMD EPYC (family/model 25/17; avx2 fma avx512f), 2 logical CPUs, Linux 6.1``."""
    d = cpu_details() if details is None else details
    kind = [f"family/model {d['cpu_family_model']}"] if d.get("cpu_family_model") else []
    if d.get("simd"):
        kind.append(" ".join(d["simd"]))
    extra = f" ({'; '.join(kind)})" if kind else ""
    return f"{d['cpu']}{extra}, {d.get('cores')} logical CPUs, {platform.system()} {platform.release()}"
