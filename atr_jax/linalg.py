"""Small-operand linear algebra (3-vectors, 3x3 matrices) as multiply-and-sum.

``jnp.matmul`` / ``einsum`` / ``dot`` lower to XLA ``dot`` ops, and each one is a kernel of its
own: the annealing loop's turn had ~100 of them (forward kinematics, point transforms, grid
coordinates, capsule distances) beside ~260 fusions. A multiply followed by a sum over 3 terms
fuses with its neighbours instead, and it is exact float32 on every back end (a GPU ``dot``
may run in TF32 unless asked for full precision). Same results up to float32 rounding.
"""

from __future__ import annotations

import jax


def _sum_k(terms):
    # an unrolled sum (elementwise adds, no reduce op): fuses into one loop fusion on XLA:CPU
    # and GPU, where a reduction over 3 elements would be a fusion of its own.
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a @ b`` for ``a (..., m, k)`` and ``b (k,)`` (matrix-vector) or ``b (..., k, n)`` of
    ``a``'s rank (matrix-matrix, batch dimensions broadcast)."""
    k = a.shape[-1]
    if b.ndim == 1:
        return _sum_k([a[..., i] * b[i] for i in range(k)])
    if a.ndim != b.ndim:
        raise ValueError(f"linalg.matmul: ranks differ ({a.shape} @ {b.shape})")
    return _sum_k([a[..., :, i : i + 1] * b[..., i : i + 1, :] for i in range(k)])


def matvec(a: jax.Array, v: jax.Array) -> jax.Array:
    """Row-wise ``a[i] @ v[i]`` for ``a (..., m, k)`` and ``v (..., k)`` (same batch shape)."""
    return _sum_k([a[..., i] * v[..., i : i + 1] for i in range(a.shape[-1])])


def dot(u: jax.Array, v: jax.Array) -> jax.Array:
    """``sum(u * v)`` over the last axis."""
    return _sum_k([u[..., i] * v[..., i] for i in range(u.shape[-1])])
