"""``jaxmec.experiment.machine``: the CPU kind that run.json, the reproduction report and the benchmarks record."""

from __future__ import annotations

from pathlib import Path

from jaxmec.experiment import machine

ZEN4 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx fma avx2 avx512f avx512dq avx512_bf16

processor\t: 1
cpu family\t: 23
model\t\t: 49
model name\t: something else
flags\t\t: fpu avx2
"""

AVX2_ONLY = """processor\t: 0
cpu family\t: 23
model\t\t: 49
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx fma avx2
"""


def test_two_kinds_with_one_model_name_are_told_apart(tmp_path: Path) -> None:
    (tmp_path / "zen4").write_text(ZEN4)
    (tmp_path / "avx2").write_text(AVX2_ONLY)
    a, b = machine.cpu_details(tmp_path / "zen4"), machine.cpu_details(tmp_path / "avx2")  # first block only
    assert a["cpu"] == b["cpu"] == "AMD EPYC"
    assert (a["cpu_family_model"], a["simd"]) == ("25/17", ["avx2", "fma", "avx512f", "avx512_bf16"])
    assert (b["cpu_family_model"], b["simd"]) == ("23/49", ["avx2", "fma"])
    assert a != b
    assert "family/model 25/17; avx2 fma avx512f avx512_bf16" in machine.describe(a)


def test_no_cpuinfo_still_describes_the_host(tmp_path: Path) -> None:
    d = machine.cpu_details(tmp_path / "missing")
    assert d["cpu"] and d["cpu_family_model"] is None and d["simd"] == []
    assert "logical CPUs" in machine.describe(d) and "family/model" not in machine.describe(d)
