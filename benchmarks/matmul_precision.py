"""Probe (issue 14): do bfloat16 matmuls speed up training on this CPU? The network's dense layers in float32
(today) against bfloat16 operands with float32 accumulation.

Issue 14 asks to check what XLA:CPU does with bfloat16 matmuls. This probe is *not* what the trainer does: it
rebinds the ``flax.linen`` namespace that :mod:`jaxmec.agents.network` and :mod:`jaxmec.agents.attention` read
while the training chunk is traced, so that every ``nn.Dense`` gets :func:`mixed_dot_general`, which rounds both
operands of the matmul to bfloat16 and accumulates in float32, in the forward pass and in both gradient matmuls
(the cotangent rounded too, a ``custom_vjp``: mixed-precision training); parameters, gradients and Adam stay
float32. Two parts, each interleaved over ``--rounds`` rounds in one process (the host drifts 20-40% between
processes):

* ``kernel``: the local encoder's three matmuls at one learning minibatch's shape (``[1000, 484] x [484, 32]``:
  64 envs x 25 slots / 8 minibatches x N = 5 agents): the forward ``x w``, the input gradient ``g w^T`` and the
  weight gradient ``x^T g``, each with its operands converted inside the timed loop (as in training, where they
  change every step), float32 against bfloat16;
* ``training chunk``: ``jaxmec train``'s jitted, seed-vmapped chunk (grid10, 4 seeds, the defaults) via
  ``train_throughput.time_chunk``, float32 against the rebinding.

It also records whether the CPU reports ``avx512_bf16`` / ``amx_bf16`` (without them XLA:CPU computes bfloat16
dots in float32 and there is nothing to gain).

Usage::

    python benchmarks/matmul_precision.py [--uavs 5,10] [--rounds 3]   # writes results/matmul_precision.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import types
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_throughput as tt  # noqa: E402, I001  (sets the host devices before JAX starts)
from _common import machine_info, traced_with, write_json  # noqa: E402

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from jaxmec.agents import attention, network  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.experiment.machine import cpu_details  # noqa: E402

Array = jax.Array
DTYPES: tuple[str, ...] = ("float32", "bfloat16")
KERNELS: tuple[str, ...] = ("forward x w", "input gradient g w^T", "weight gradient x^T g")


@jax.custom_vjp
def bf16_matmul(x: Array, w: Array) -> Array:
    """``x [K, I] @ w [I, O]`` with both operands rounded to bfloat16, accumulated in float32."""
    return jax.lax.dot(x.astype(jnp.bfloat16), w.astype(jnp.bfloat16), preferred_element_type=jnp.float32)


def _fwd(x: Array, w: Array) -> tuple[Array, tuple[Array, Array]]:
    xb, wb = x.astype(jnp.bfloat16), w.astype(jnp.bfloat16)
    return jax.lax.dot(xb, wb, preferred_element_type=jnp.float32), (xb, wb)


def _bwd(res: tuple[Array, Array], g: Array) -> tuple[Array, Array]:
    xb, wb = res
    gb = g.astype(jnp.bfloat16)
    return (
        jax.lax.dot(gb, wb.T, preferred_element_type=jnp.float32),
        jax.lax.dot(xb.T, gb, preferred_element_type=jnp.float32),
    )


bf16_matmul.defvjp(_fwd, _bwd)


def mixed_dot_general(
    lhs: Array, rhs: Array, dimension_numbers: Any, precision: Any = None, preferred_element_type: Any = None
) -> Array:
    """A ``flax.linen.Dense`` ``dot_general``: ``lhs [..., I] @ rhs [I, O]`` by :func:`bf16_matmul`."""
    (lc, rc), (lb, rb) = dimension_numbers
    if tuple(lc) != (lhs.ndim - 1,) or tuple(rc) != (0,) or lb or rb or rhs.ndim != 2:
        raise ValueError(f"expected a Dense contraction [..., I] x [I, O], got {dimension_numbers}")
    return bf16_matmul(lhs.reshape(-1, lhs.shape[-1]), rhs).reshape(lhs.shape[:-1] + (rhs.shape[1],))


def bf16_linen() -> types.SimpleNamespace:
    """``flax.linen``'s public names with ``Dense`` building layers whose matmul is :func:`mixed_dot_general`."""
    names = {k: getattr(nn, k) for k in dir(nn) if not k.startswith("_")}
    names["Dense"] = lambda *a, **kw: nn.Dense(*a, dot_general=mixed_dot_general, **kw)
    return types.SimpleNamespace(**names)


def kernel_seconds(kind: str, dtype: Any, rows: int = 1000, k: int = 484, n: int = 32, reps: int = 50) -> float:
    """Seconds per matmul ``kind`` (one of :data:`KERNELS`) with operands converted to ``dtype`` in the loop."""
    x = jax.random.normal(jax.random.PRNGKey(0), (rows, k))
    w = jax.random.normal(jax.random.PRNGKey(1), (k, n))
    g = jax.random.normal(jax.random.PRNGKey(2), (rows, n))

    def loop(x: Array, w: Array, g: Array) -> Array:
        def body(_: int, acc: Array) -> Array:
            xx, ww, gg = (x + acc * 0).astype(dtype), w.astype(dtype), (g + acc * 0).astype(dtype)
            if kind == KERNELS[0]:
                r = jax.lax.dot(xx, ww, preferred_element_type=jnp.float32)
            elif kind == KERNELS[1]:
                r = jax.lax.dot(gg, ww.T, preferred_element_type=jnp.float32)
            else:
                r = jax.lax.dot(xx.T, gg, preferred_element_type=jnp.float32)
            return acc + r.sum() * 1e-30

        return jax.lax.fori_loop(0, reps, body, jnp.zeros(()))

    f = jax.jit(loop)
    jax.block_until_ready(f(x, w, g))
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x, w, g))
        times.append(time.perf_counter() - t0)
    return float(statistics.median(times)) / reps


def chunk_sps(n: int, dtype: str) -> float:
    """The training chunk's env-steps/s with the dense layers' matmuls in ``dtype``."""
    cfg = train_config({"scenario": "grid10", "env": {"num_uavs": n}})
    if dtype == "float32":
        return tt.time_chunk(cfg, repeats=3)["sps"]
    linen = bf16_linen()
    return traced_with(
        network, "nn", linen, lambda: traced_with(attention, "nn", linen, lambda: tt.time_chunk(cfg, repeats=3))
    )["sps"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", default="5,10", help="comma-separated N of the training rows (default 5,10)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default="benchmarks/results/matmul_precision.json")
    args = ap.parse_args()
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    dt = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}
    secs: dict[tuple[str, str], list[float]] = {(k, d): [] for k in KERNELS for d in DTYPES}
    for _ in range(args.rounds):
        for key in secs:
            secs[key].append(kernel_seconds(key[0], dt[key[1]]))
    for (kind, d), s in secs.items():
        base = statistics.median(secs[(kind, "float32")])
        rows.append(
            {
                "part": "kernel",
                "case": f"{kind}, {d}",
                "us_median": statistics.median(s) * 1e6,
                "gflops": 2 * 1000 * 484 * 32 / statistics.median(s) / 1e9,
                "x_float32": base / statistics.median(s),
            }
        )
    for n in (int(x) for x in args.uavs.split(",")):
        sps: dict[str, list[float]] = {d: [] for d in DTYPES}
        for r in range(args.rounds):
            for d in DTYPES:
                sps[d].append(chunk_sps(n, d))
                print(f"training chunk N = {n:>2}  round {r}  {d:<9} {sps[d][-1]:>10,.0f} env-steps/s", flush=True)
        med = {d: float(statistics.median(s)) for d, s in sps.items()}
        rows += [
            {
                "part": "training chunk",
                "num_uavs": n,
                "case": d,
                "sps_rounds": sps[d],
                "sps_median": med[d],
                "x_float32": med[d] / med["float32"],
            }
            for d in DTYPES
        ]
    for row in rows:
        rate = f"{row['sps_median']:>10,.0f} env-steps/s" if "sps_median" in row else f"{row['us_median']:>8.1f} us"
        print(f"{row['part']:<15} {row.get('num_uavs', ''):>3} {row['case']:<34} {rate}  x{row['x_float32']:.2f}")
    flags = set(cpu_details()["simd"])
    write_json(
        args.out,
        {
            "benchmark": "matmul_precision",
            "command": " ".join(sys.argv),
            "machine": machine_info(),
            "cpu_avx512_bf16": "avx512_bf16" in flags,
            "cpu_amx_bf16": "amx_bf16" in flags,
            "rounds": args.rounds,
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
            "rows": rows,
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
