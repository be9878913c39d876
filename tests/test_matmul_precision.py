"""The bfloat16 matmul probe (``benchmarks/matmul_precision.py``): its mixed dot is what it says, and the
rebinding it times really changes the network's matmuls (and only while it is bound)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from bench_scripts import load_script

from jaxmec.agents import attention, network

mp = load_script("matmul_precision")


def _bf16(x: jax.Array) -> jax.Array:
    return x.astype(jnp.bfloat16).astype(jnp.float32)


def test_bf16_matmul_rounds_both_operands_forward_and_backward():
    x = jax.random.normal(jax.random.PRNGKey(0), (6, 40))
    w = jax.random.normal(jax.random.PRNGKey(1), (40, 3))
    g = jax.random.normal(jax.random.PRNGKey(2), (6, 3))
    hi = jax.lax.Precision.HIGHEST
    np.testing.assert_allclose(mp.bf16_matmul(x, w), jnp.dot(_bf16(x), _bf16(w), precision=hi), rtol=1e-5, atol=1e-5)
    _, vjp = jax.vjp(mp.bf16_matmul, x, w)
    gx, gw = vjp(g)
    np.testing.assert_allclose(gx, jnp.dot(_bf16(g), _bf16(w).T, precision=hi), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(gw, jnp.dot(_bf16(x).T, _bf16(g), precision=hi), rtol=1e-5, atol=1e-5)
    assert float(jnp.abs(mp.bf16_matmul(x, w) - x @ w).max()) > 0.0  # it does round


def test_the_rebinding_changes_the_network_matmuls_only_while_bound():
    net = network.ActorCritic(9)
    args = (
        jax.random.uniform(jax.random.PRNGKey(3), (2, 5, 11, 11, 4)),
        jnp.zeros((2, 5, 5, 5, 4)),
        jnp.zeros((2, 5, 6)),
        jnp.ones((2, 5, 9), bool),
        jnp.zeros((2, 5, 3)),
    )
    params = net.init(jax.random.PRNGKey(0), *args)
    linen = mp.bf16_linen()

    def trace() -> tuple[str, jax.Array]:
        grad = jax.make_jaxpr(jax.grad(lambda p: net.apply(p, *args)[1].sum()))(params)
        return str(grad), net.apply(params, *args)[0]

    bf_txt, bf_logits = mp.traced_with(network, "nn", linen, lambda: mp.traced_with(attention, "nn", linen, trace))
    f32_txt, f32_logits = trace()
    assert "bf16" in bf_txt and "bf16" not in f32_txt
    np.testing.assert_allclose(bf_logits, f32_logits, rtol=0.05, atol=1e-3)
    assert not np.array_equal(np.asarray(bf_logits), np.asarray(f32_logits))
