"""Statistics of the evaluation and the reproduction: Student-t confidence intervals, Welch's difference.

Every comparison in jaxmec is between per-replicate values (one replicate per training seed):
``mean +- t_{0.975, n-1} s / sqrt(n)``, and for the difference of two methods Welch's interval
``diff +- t_{0.975, df} sqrt(s_a^2 / n_a + s_b^2 / n_b)`` (Welch-Satterthwaite ``df``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Two-sided 95% Student-t quantiles t_{0.975, df}, df = 1..30.
_T975 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


def t975(df: float) -> float:
    """Two-sided 95% Student-t quantile ``t_{0.975, df}`` (nan for ``df < 1``)."""
    if df < 1:
        return float("nan")
    df = int(df)
    return _T975[df - 1] if df <= 30 else 1.96


def mean_ci(values: Any) -> dict[str, float]:
    """``{"mean", "ci95", "std", "n"}`` of a 1-D sample (``ci95`` = the half-width)."""
    v = np.asarray(values, np.float64)
    n = int(v.size)
    mean = float(v.mean()) if n else float("nan")
    std = float(v.std(ddof=1)) if n > 1 else 0.0
    ci = t975(n - 1) * std / math.sqrt(n) if n > 1 else float("nan")
    return {"mean": mean, "ci95": ci, "std": std, "n": n}


def welch(a: Any, b: Any) -> dict[str, float]:
    """Mean difference ``a - b`` with Welch's 95% half-width; ``significant`` = the interval excludes 0."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return {"diff": float("nan"), "ci95": float("nan"), "significant": False}
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = math.sqrt(va + vb)
    diff = float(a.mean() - b.mean())
    if se == 0.0:
        return {"diff": diff, "ci95": 0.0, "significant": diff != 0.0}
    df = (va + vb) ** 2 / ((va**2) / (a.size - 1) + (vb**2) / (b.size - 1))
    half = t975(max(1, int(math.floor(df)))) * se
    return {"diff": diff, "ci95": float(half), "significant": abs(diff) > half}
