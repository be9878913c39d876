"""``evaluate_policies`` compiles each row's program once, ahead of time, in threads
(``programs.compile_concurrently``): a replicate whose parameters live on another device than the first
replicate's (a run's seeds sharded over host devices) must still play, and give what it gives on the host.

The host devices must be set before JAX starts, so the check runs in a subprocess with 2 of them.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent("""
    import sys
    import jax, jax.numpy as jnp
    sys.path.insert(0, sys.argv[1])
    from small_env import small_env, small_trace
    from jaxmec.experiment.evaluate import evaluate_policies

    assert len(jax.devices()) == 2
    env, params = small_env(small_trace(), num_uavs=2)

    def policy(p, obs, env_state, env_params, key):  # every UAV takes move p["a"]
        return jnp.broadcast_to(p["a"], (2,)).astype(jnp.int32)

    reps = [{"a": jnp.int32(a)} for a in (0, 3)]
    spread = [jax.device_put(r, d) for r, d in zip(reps, jax.devices())]  # replicate 1 on the second device
    host = [jax.device_get(r) for r in reps]
    got = evaluate_policies(env, params, {"p": (policy, spread)}, 4, 0)["p"]["replicates"]
    ref = evaluate_policies(env, params, {"p": (policy, host)}, 4, 0)["p"]["replicates"]
    assert got == ref, (got, ref)
    assert got[0]["mean_mos"] != got[1]["mean_mos"]  # the replicates really played their own parameters
    print("ok")
""")


def test_replicates_on_different_devices_evaluate_as_on_the_host(tmp_path: Path) -> None:
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS="--xla_backend_optimization_level=0 --xla_force_host_platform_device_count=2",
    )
    script = tmp_path / "placement.py"
    script.write_text(SCRIPT)
    proc = subprocess.run(
        [sys.executable, str(script), str(Path(__file__).parent)], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok")
