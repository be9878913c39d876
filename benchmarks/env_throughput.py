"""Environment throughput: jitted/vmapped JAX env vs a batched NumPy env vs live SUMO coupling.

Measures env-steps per second (one env-step = one slot of one env with all N
UAVs acting, full observations, random actions) for:

* ``jax``: ``B`` vmapped envs, 100 slots in one jitted ``lax.scan``
  (``UAVMecEnv.step_batch``, random actions drawn inside the scan), for B in
  ``--batches``; also the compile time and the process's peak RSS;
* ``jax-vmap-step``: the same with plain ``jax.vmap(env.step)`` (reset
  computed every slot, gymnax style) at B = 4096;
* ``jax-vector-width-512``: the ``jax`` program at B in ``--vector-width-batches``, lowered once and
  compiled twice in this process, with XLA's defaults and with ``xla_cpu_prefer_vector_width=512``
  (``Lowered.compile(compiler_options=...)``, the same as ``XLA_FLAGS=--xla_cpu_prefer_vector_width=512``),
  timed alternately; the row gives both rates, their ratio and whether the two programs' outputs are equal
  (``tests/test_vector_width.py`` checks every output field bit for bit);
* ``numpy-batched``: the fair NumPy baseline (``benchmarks/numpy_env.py``): the same step
  (physics, full observations, ``mos`` reward, automatic reset) batched over B envs in float32
  NumPy, no per-env Python loop; one call = reset + 100 slots with random actions (the last slot
  resets again), as the JAX rollout; B in ``--numpy-batches``;
* ``numpy-reference``: the NumPy *reference* env (``jaxmec.sim.reference.env_np``, exactness code
  for the tests, float64, vectorised observations), batched over B envs, from a Python loop;
* ``live-sumo``: what research code does today: libsumo steps SUMO every slot
  (10 x 1 s steps), positions are read through the API, then the NumPy reference step.

Usage::

    python benchmarks/env_throughput.py                 # full run, writes benchmarks/results/throughput/env.json
    python benchmarks/env_throughput.py --quick         # small batches, a smoke test

``x_vs_best_numpy`` is every row's throughput over the best ``numpy-batched`` row (not the slow
reference). All figures come from this process on this machine; compare ratios within
one run (machines are noisy, +-20% across processes).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, peak_rss_mib, print_table, timed, write_json  # noqa: E402
from numpy_env import BatchedNumpyEnv  # noqa: E402

from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.sim.reference.env_np import NumpyUAVMecEnv  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

SLOTS = 100


def slice_slots(bank, m: int):
    """The bank restricted to its first ``m`` vehicle slots (the lowest slots fill first)."""
    return bank.replace(
        positions=bank.positions[:, :, :m],
        present=bank.present[:, :, :m],
        speeds=bank.speeds[:, :, :m],
        vehicle_ids=bank.vehicle_ids[:, :, :m],
    )


def jax_rollout_fn(env: UAVMecEnv, params, b: int, batched: bool):
    """A jitted function running ``b`` envs for SLOTS slots with random actions."""

    def rollout(key):
        k0, k1 = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, b), params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            acts = jax.random.randint(ka, (b, env.num_agents), 0, env.num_actions)
            keys = jax.random.split(ks, b)
            if batched:
                obs, state, r, _, _, info = env.step_batch(keys, state, acts, params)
            else:
                obs, state, r, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, acts, params)
            # Reduce every output so that nothing is dead code.
            return state, r.sum() + info["mean_mos"].sum() + obs.local.sum() + obs.global_map.sum() + obs.vector.sum()

        _, out = jax.lax.scan(body, state, jax.random.split(k1, SLOTS))
        return out.sum()

    return jax.jit(rollout)


def bench_jax(env, params, batches, repeats) -> list[dict]:
    rows = []
    for b in batches:
        fn = jax_rollout_fn(env, params, b, batched=True)
        t0 = time.perf_counter()
        compiled = fn.lower(jax.random.PRNGKey(0)).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(compiled(jax.random.PRNGKey(1)))  # warm-up
        med, _ = timed(lambda c=compiled: jax.block_until_ready(c(jax.random.PRNGKey(2))), repeats if b < 16384 else 2)
        rows.append(
            {
                "pipeline": "jax",
                "B": b,
                "env_steps_per_s": round(b * SLOTS / med),
                "seconds_per_call": round(med, 4),
                "compile_s": round(compile_s, 2),
                "peak_rss_mib": round(peak_rss_mib()),
            }
        )
        print(f"  jax B={b}: {b * SLOTS / med:,.0f} env-steps/s (compile {compile_s:.1f} s)", flush=True)
    return rows


def bench_jax_vmap_step(env, params, b, repeats) -> dict:
    fn = jax_rollout_fn(env, params, b, batched=False)
    compiled = fn.lower(jax.random.PRNGKey(0)).compile()
    jax.block_until_ready(compiled(jax.random.PRNGKey(1)))
    med, _ = timed(lambda: jax.block_until_ready(compiled(jax.random.PRNGKey(2))), repeats)
    print(f"  jax vmap(step) B={b}: {b * SLOTS / med:,.0f} env-steps/s", flush=True)
    return {
        "pipeline": "jax-vmap-step",
        "B": b,
        "env_steps_per_s": round(b * SLOTS / med),
        "seconds_per_call": round(med, 4),
    }


#: The XLA:CPU option of the ``jax-vector-width-512`` rows (docs/performance.md, "Vector width").
VECTOR_WIDTH_OPTIONS = {"xla_cpu_prefer_vector_width": 512}


def bench_jax_vector_width(env, params, batches, repeats) -> list[dict]:
    """The ``jax`` program compiled with XLA's defaults and with :data:`VECTOR_WIDTH_OPTIONS`, timed alternately."""
    rows = []
    for b in batches:
        lowered = jax_rollout_fn(env, params, b, batched=True).lower(jax.random.PRNGKey(0))
        forms = {"default": lowered.compile(), "vw512": lowered.compile(compiler_options=VECTOR_WIDTH_OPTIONS)}
        outs = {k: float(jax.block_until_ready(c(jax.random.PRNGKey(1)))) for k, c in forms.items()}  # warm-up
        times: dict[str, list[float]] = {k: [] for k in forms}
        for _ in range(max(repeats, 3) if b < 16384 else 2):
            for k, c in forms.items():
                t0 = time.perf_counter()
                jax.block_until_ready(c(jax.random.PRNGKey(2)))
                times[k].append(time.perf_counter() - t0)
        sps = {k: b * SLOTS / float(np.median(v)) for k, v in times.items()}
        rows.append(
            {
                "pipeline": "jax-vector-width-512",
                "B": b,
                "env_steps_per_s": round(sps["vw512"]),
                "default_env_steps_per_s_same_process": round(sps["default"]),
                "ratio_vs_default": round(sps["vw512"] / sps["default"], 3),
                # The rollout returns one float32 sum over every output, not the outputs: equal sums are
                # evidence of the same results, not proof (bit-equal outputs would need them all kept).
                "checksums_equal": outs["vw512"] == outs["default"],
                "seconds_per_call": round(float(np.median(times["vw512"])), 4),
            }
        )
        print(
            f"  jax B={b}, vector width 512: {sps['vw512']:,.0f} env-steps/s vs {sps['default']:,.0f} with XLA's "
            f"defaults (x{sps['vw512'] / sps['default']:.2f}, "
            f"output checksums equal: {outs['vw512'] == outs['default']})",
            flush=True,
        )
    return rows


def bench_numpy_batched(env, params, b, repeats) -> dict:
    """The fair NumPy baseline: reset + SLOTS slots (resets included as they happen), every observation field
    reduced each slot as in the JAX rollout; median of ``repeats``."""
    npe = BatchedNumpyEnv(env.config, params)
    rng = np.random.default_rng(0)

    def rollout() -> float:
        # Every observation field is reduced, as the JAX rollout does (the same consumer on both sides).
        _, state = npe.reset(rng, b)
        acc = 0.0
        for _ in range(SLOTS):
            acts = rng.integers(0, env.num_actions, (b, env.num_agents))
            obs, state, r, _, info = npe.step(state, acts, rng)
            acc += float(
                r.sum() + info["mean_mos"].sum() + obs["local"].sum() + obs["global_map"].sum() + obs["vector"].sum()
            )
        return acc

    rollout()  # warm-up: allocates the reused buffers
    med, _ = timed(rollout, repeats)
    print(f"  numpy-batched B={b}: {b * SLOTS / med:,.0f} env-steps/s", flush=True)
    return {
        "pipeline": "numpy-batched",
        "B": b,
        "env_steps_per_s": round(b * SLOTS / med),
        "seconds_per_call": round(med, 4),
        "slots_timed": SLOTS,
    }


def bench_numpy(env, params, b, slots) -> dict:
    ref = NumpyUAVMecEnv(env.config, params, vectorised_obs=True)
    rng = np.random.default_rng(0)
    cells = np.repeat(ref.margin_cells()[None], b, axis=0)
    seeds = rng.integers(0, env.num_trace_seeds, b)
    frames = rng.integers(0, env.num_frames - SLOTS, b)
    _, state = ref.reset_to(cells, seeds, frames)
    t0 = time.perf_counter()
    for _ in range(slots):
        acts = rng.integers(0, env.num_actions, (b, env.num_agents))
        _, state, _, truncated, _ = ref.step(state, acts)
        if truncated.all():  # episodes are synchronised: start new ones (reset cost included)
            frames = rng.integers(0, env.num_frames - SLOTS, b)
            _, state = ref.reset_to(cells, seeds, frames)
    el = time.perf_counter() - t0
    print(f"  numpy-reference B={b}: {b * slots / el:,.0f} env-steps/s", flush=True)
    return {"pipeline": "numpy-reference", "B": b, "env_steps_per_s": round(b * slots / el), "slots_timed": slots}


def bench_live_sumo(env_config: EnvConfig, slots: int) -> dict:
    """libsumo stepping SUMO each slot + API reads + the NumPy step (B = 1)."""
    import libsumo

    from jaxmec.traces.build import BuildConfig, build
    from jaxmec.traces.simulate import SlotAllocator, sumo_command

    with tempfile.TemporaryDirectory() as tmp:
        cfg = BuildConfig(scenario="grid10", seeds=(0,), duration_s=float(slots * 10 + 10), warmup_s=300.0)
        bank = build(cfg, progress=False, workdir=Path(tmp))
        net_file = next(Path(tmp).glob("*.net.xml"))
        route_file = Path(tmp) / "trips_s0.rou.xml"
        m = bank.num_slots
        origin = np.asarray(bank.meta["area_origin_net_coords_m"])
        env = UAVMecEnv(env_config.__class__(**{**env_config.__dict__, "episode_slots": slots}), bank)
        params = env.default_params()
        ref = NumpyUAVMecEnv(env.config, params, vectorised_obs=True)
        dt = int(bank.dt_s)
        libsumo.start(sumo_command(net_file, route_file, 0, 300 + (slots + 2) * dt))
        try:
            for _ in range(300):  # warm-up, not timed
                libsumo.simulationStep()
            alloc = SlotAllocator(m)
            rng = np.random.default_rng(0)
            cells = ref.margin_cells()[None]
            _, state = ref.reset_to(cells, np.array([0]), np.array([0]))
            t_sumo = t_api = t_np = 0.0
            for t in range(1, slots + 1):
                a = time.perf_counter()
                for _ in range(dt):
                    libsumo.simulationStep()
                b_ = time.perf_counter()
                ids = list(libsumo.vehicle.getIDList())
                slot_of, _ = alloc.update(ids)
                pos = np.zeros((m, 2))
                present = np.zeros(m, bool)
                for vid, s in slot_of.items():
                    pos[s] = np.asarray(libsumo.vehicle.getPosition(vid)) - origin
                    present[s] = True
                ref.positions = ref.positions.copy() if not ref.positions.flags.writeable else ref.positions
                ref.present = ref.present.copy() if not ref.present.flags.writeable else ref.present
                ref.positions[0, t] = np.clip(pos, 0, ref.area)
                ref.present[0, t] = present
                c = time.perf_counter()
                acts = rng.integers(0, env.num_actions, (1, env.num_agents))
                _, state, _, _, _ = ref.step(state, acts)
                d = time.perf_counter()
                t_sumo += b_ - a
                t_api += c - b_
                t_np += d - c
        finally:
            libsumo.close()
    total = t_sumo + t_api + t_np
    print(
        f"  live-sumo B=1: {slots / total:,.0f} env-steps/s (SUMO {t_sumo / slots * 1e3:.2f} ms, "
        f"API {t_api / slots * 1e3:.2f} ms, NumPy step {t_np / slots * 1e3:.2f} ms per slot)",
        flush=True,
    )
    return {
        "pipeline": "live-sumo",
        "B": 1,
        "env_steps_per_s": round(slots / total),
        "sumo_ms_per_slot": round(t_sumo / slots * 1e3, 3),
        "api_ms_per_slot": round(t_api / slots * 1e3, 3),
        "numpy_step_ms_per_slot": round(t_np / slots * 1e3, 3),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trace", default="grid10", help="shipped trace name or .npz path")
    ap.add_argument("--slots", type=int, default=100, help="vehicle slots M (the trace is cut to its first M)")
    ap.add_argument("--uavs", type=int, default=5, help="number of UAVs N")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096, 16384], help="vmapped envs B")
    ap.add_argument(
        "--numpy-batches", type=int, nargs="+", default=[64, 1024, 4096], help="envs B of the numpy-batched rows"
    )
    ap.add_argument(
        "--vector-width-batches",
        type=int,
        nargs="*",
        default=[1024, 4096],
        help="B of the jax-vector-width-512 rows (none: skip them)",
    )
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per JAX / numpy-batched figure (median)")
    ap.add_argument(
        "--quick", action="store_true", help="B in {1, 64, 256} (numpy-batched {64, 256}), fewer slots: a smoke test"
    )
    ap.add_argument("--no-sumo", action="store_true", help="skip the live libsumo coupling")
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "throughput" / "env.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.batches = [1, 64, 256]
        args.numpy_batches = [64, 256]
        args.vector_width_batches = [256]
    bank = load(default_trace_path(args.trace))
    if args.slots < bank.num_slots:
        bank = slice_slots(bank, args.slots)
    config = EnvConfig(num_uavs=args.uavs, episode_slots=SLOTS)
    env = UAVMecEnv(config, bank)
    params = env.default_params()
    print(f"env: N={args.uavs}, M={bank.num_slots}, trace={args.trace}, slots/call={SLOTS}", flush=True)
    rows = bench_jax(env, params, args.batches, args.repeats)
    vb = 4096 if not args.quick else 256
    rows.append(bench_jax_vmap_step(env, params, vb, args.repeats))
    rows += bench_jax_vector_width(env, params, args.vector_width_batches, args.repeats)
    rows += [bench_numpy_batched(env, params, b, args.repeats) for b in args.numpy_batches]
    rows.append(bench_numpy(env, params, 1, 20 if args.quick else 200))
    rows.append(bench_numpy(env, params, 64, 5 if args.quick else 20))
    rows.append(bench_numpy(env, params, 1024, 2 if args.quick else 5))
    if not args.no_sumo:
        rows.append(bench_live_sumo(config, 20 if args.quick else 100))
    best_np = max(r["env_steps_per_s"] for r in rows if r["pipeline"] == "numpy-batched")
    for r in rows:
        r["x_vs_best_numpy"] = round(r["env_steps_per_s"] / best_np, 2)
    print()
    print_table(rows, ["pipeline", "B", "env_steps_per_s", "x_vs_best_numpy", "compile_s", "peak_rss_mib"])
    payload = {
        "benchmark": "env_throughput",
        "machine": machine_info(),
        "setup": {
            "num_uavs": args.uavs,
            "num_slots_m": int(bank.num_slots),
            "trace": args.trace,
            "slots_per_call": SLOTS,
            "observation": "full (local 11x11x4, global 5x5x4, vector 6)",
            "actions": "uniform random, drawn inside the scan (numpy: per slot)",
            "x_vs_best_numpy": "env_steps_per_s over the best numpy-batched row "
            "(benchmarks/numpy_env.py), not the numpy-reference rows",
            "numpy_reference": "jaxmec.sim.reference.env_np, the float64 exactness code of the tests",
        },
        "rows": rows,
    }
    out = write_json(args.output, payload)
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
