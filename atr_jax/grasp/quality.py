"""Ferrari-Canny epsilon quality of one grasp (GraspIt spec section 4).

The L1 grasp wrench space (GWS) is the convex hull of the friction-pyramid edge wrenches of all
contacts. Epsilon is the signed distance from the origin to its boundary::

    eps = min_{|u| = 1} h(u),    h(u) = max_j u . w_j     (the hull's support function)

positive (the radius of the largest origin-centred ball inside the hull) when the origin is
inside, minus the distance from the origin to the hull when it is outside.

Method (all loops have fixed lengths, so the kernel vmaps and jits to one program):

* **Inside** - by polarity, ``eps = 1 / max{|y| : W y <= 1}``: the facets of ``conv(W)`` are the
  vertices of the polar polytope ``P = {y : W y <= 1}``, facet offset ``1/|y|``, normal
  ``y/|y|``. ``|y|^2`` is convex, so its maxima over P lie at vertices. From several starts
  (per group of sampled directions, the one of smallest ``h(u)``) we shoot the ray ``y = s u``
  to the boundary of P, walk inside the hit face (5 projected-gradient steps) to a vertex, then hop
  along edges of P (simplex pivots with Sherman-Morrison basis updates) to the neighbouring
  vertex with the largest ``|y|``; every hop strictly increases ``|y|`` (the facet distance
  strictly decreases, as in GraspIt's facet hopping), and a hop stops at a facet containing its
  own foot point. The finish is exact: the final 6 supporting wrenches define the facet
  hyperplane, solved with ``b = 1`` (the search uses a tiny right-hand-side perturbation
  against degenerate vertices, as qhull's ``QJ``), and the returned value
  ``h(y)/|y|`` is a true upper bound that equals the facet offset when all wrenches lie on one
  side.
* **Outside** - the distance to the hull is a minimum-norm-point problem, solved with Wolfe's
  algorithm (1976) on a fixed 7-slot corral. ``h(-x/|x|) < 0`` (or a recession direction of P)
  certifies that the origin is outside; then ``eps = -|x|``.
* The search is multi-start local search (the inradius of a V-polytope is NP-hard in general
  dimension), so exactness is measured, not certified. Every candidate is an upper bound (a
  support value ``h(u)``), so a miss can only overestimate. Each start hops until no
  neighbouring vertex is better (a verified local optimum) or ``n_hops`` hops. More starts
  lower the miss rate at proportional cost; the defaults' errors against float64 qhull are in
  the README's design notes and ``tests/test_quality.py``.
* Degenerate hulls (rank < 6, fewer than 7 valid wrenches) make P unbounded; the search then
  finds a recession direction and the result is clamped to ``<= 0``. No valid wrench gives 0.

Masked wrenches are zeroed for the polar constraints (``0 . y <= 1`` never binds) and excluded
from every max/min, so padding is inert.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from atr_jax.model.kinematics import matmul as _mm
from atr_jax.util import parallel

__all__ = [
    "grasp_wrenches",
    "epsilon",
    "epsilon_program",
    "EAGER_PROGRAMS",
    "random_wrench_sets",
    "qhull_epsilon",
]

# Relative perturbation of the polar right-hand side b = 1 during the search only (qhull's QJ
# idea): it breaks ties at degenerate vertices, e.g. the 8 coplanar edge wrenches of one
# contact. The final facet is re-solved with b = 1, so it does not bias the result.
_PERTURB = 2e-5
# Wolfe's corral size in 6-D (d + 1 points) and its tolerances (wrenches scaled to max norm 1).
_CORRAL = 7
_WOLFE_GAP = 1e-6
# Ratio tests treat w . d <= _BLOCK_TOL * |d| as non-blocking (float32 rounding of w . d).
_BLOCK_TOL = 1e-6


def _unit_directions(n: int, seed: int = 0) -> np.ndarray:
    """``(n + 12, 6)`` float32: the 12 signed axes then ``n`` random unit vectors (a constant)."""
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((n, 6))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    axes = np.concatenate([np.eye(6), -np.eye(6)])
    return np.concatenate([axes, g]).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# Contact wrenches
# ----------------------------------------------------------------------------------------------


def _tangent_basis(n: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Orthonormal tangents of unit normals, branch-free (Duff et al. 2017).

    Args:
      n: ``(..., 3)`` unit vectors.

    Returns:
      ``(t1, t2)``, each ``(..., 3)``, with ``(t1, t2, n)`` right-handed orthonormal.
    """
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = jnp.where(z >= 0, 1.0, -1.0).astype(n.dtype)
    a = -1.0 / (sign + z)
    b = x * y * a
    t1 = jnp.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    t2 = jnp.stack([b, sign + y * y * a, -y], axis=-1)
    return t1, t2


def grasp_wrenches(
    points: jax.Array,
    normals: jax.Array,
    mask: jax.Array,
    friction: jax.Array | float,
    com: jax.Array,
    max_radius: jax.Array | float,
    n_edges: int = 8,
) -> tuple[jax.Array, jax.Array]:
    """Friction-pyramid edge wrenches of point contacts (GraspIt spec section 4).

    Edge ``j`` of contact ``k`` is ``f = n + mu (cos th_j t1 + sin th_j t2)``,
    ``th_j = 2 pi j / n_edges`` (an inscribed pyramid, unit normal force), and its wrench is
    ``[f, (r x f) / rho]`` with ``r = point - com``, ``rho = max_radius``. Lengths may be in
    any unit used consistently for ``points``, ``com`` and ``max_radius``.

    Args:
      points: ``(K, 3)`` contact points.
      normals: ``(K, 3)`` inward contact normals (normalised here).
      mask: ``(K,)`` bool, valid contacts.
      friction: scalar or ``(K,)`` Coulomb coefficients ``mu``.
      com: ``(3,)`` object centre of mass.
      max_radius: scalar ``rho``, the largest distance from ``com`` to the object surface.
      n_edges: static number of pyramid edges.

    Returns:
      ``(wrenches, wrench_mask)``: ``(K * n_edges, 6)`` rows ordered contact-major
      (row ``k * n_edges + j``), and ``(K * n_edges,)`` bool.
    """
    k = points.shape[0]
    n = normals / jnp.linalg.norm(normals, axis=-1, keepdims=True)
    t1, t2 = _tangent_basis(n)
    th = 2.0 * math.pi * jnp.arange(n_edges, dtype=points.dtype) / n_edges
    mu = jnp.broadcast_to(jnp.asarray(friction, points.dtype), (k,))
    # (K, E, 3) edge forces.
    f = n[:, None, :] + mu[:, None, None] * (
        jnp.cos(th)[None, :, None] * t1[:, None, :] + jnp.sin(th)[None, :, None] * t2[:, None, :]
    )
    r = points - com[None, :]
    tau = jnp.cross(jnp.broadcast_to(r[:, None, :], f.shape), f) / max_radius
    w = jnp.concatenate([f, tau], axis=-1).reshape(k * n_edges, 6)
    return w, jnp.repeat(mask, n_edges)


# ----------------------------------------------------------------------------------------------
# Small dense linear algebra, branch-free (fuses under vmap on CPU and GPU)
# ----------------------------------------------------------------------------------------------


def _gj_solve(a: jax.Array, rhs: jax.Array) -> jax.Array:
    """Gauss-Jordan elimination with partial pivoting, in a loop over the static size.

    Args:
      a: ``(n, n)``.
      rhs: ``(n, m)``.

    Returns:
      ``(n, m)`` solution of ``a x = rhs`` (inf/nan where ``a`` is singular).
    """
    n = a.shape[0]
    aug = jnp.concatenate([a, rhs], axis=1)
    rows = jnp.arange(n)

    # A rolled loop (not unrolled over k): each unrolled step costs its own compiled kernels,
    # and every compiled program maps memory regions (a per-process limit, see
    # atr_jax.grasp.evaluate.epsilons).
    def eliminate(k, aug):
        col = jnp.where(rows >= k, jnp.abs(aug[:, k]), -1.0)
        p = jnp.argmax(col)
        row_k, row_p = aug[k], aug[p]
        # Swap rows k and p with selects (a gather-free permutation).
        aug = jnp.where((rows == k)[:, None], row_p[None, :], aug)
        aug = jnp.where(((rows == p) & (p != k))[:, None], row_k[None, :], aug)
        pivot_row = aug[k] / aug[k, k]
        factor = jnp.where(rows == k, 0.0, aug[:, k]).astype(a.dtype)
        aug = aug - factor[:, None] * pivot_row[None, :]
        return jnp.where((rows == k)[:, None], pivot_row[None, :], aug)

    aug = jax.lax.fori_loop(0, n, eliminate, aug)
    return aug[:, n:]


# ----------------------------------------------------------------------------------------------
# Inside: vertex hopping on the polar polytope {y : W y <= b}
# ----------------------------------------------------------------------------------------------


def _ratio_test(w, b, y, d, exclude):
    """Largest step ``t >= 0`` with ``W (y + t d) <= b``.

    Args:
      w: ``(K, 6)`` polar constraint rows (masked rows are zero).
      b: ``(K,)`` right-hand sides.
      y: ``(6,)`` feasible point.
      d: ``(6,)`` direction.
      exclude: ``(K,)`` bool, rows that may not block (the current basis).

    Returns:
      ``(t, j, bounded)``: step, blocking row, and whether any row blocks.
    """
    s = _mm(w, d)
    slack = jnp.maximum(b - _mm(w, y), 0.0)
    blocks = (s > _BLOCK_TOL * jnp.linalg.norm(d)) & ~exclude
    t_all = jnp.where(blocks, slack / jnp.where(blocks, s, 1.0), jnp.inf)
    t = jnp.min(t_all)
    j = jnp.argmax(t_all == t)
    return t, j, jnp.any(blocks)


def _search_one_start(w, b, u, n_hops):
    """Face walk then edge hops from one start direction.

    Args:
      w: ``(K, 6)`` scaled wrenches, masked rows zero.
      b: ``(K,)`` perturbed right-hand sides (about 1).
      u: ``(6,)`` unit start direction.
      n_hops: static number of edge hops.

    Returns:
      The hop state ``(n_hops_done, moved, y, binv, basis, in_basis, slack, unbounded, rec)``:
      ``basis`` ``(6,)`` int rows of the final vertex, ``unbounded`` bool, and ``rec`` a
      ``(6,)`` direction ``d`` with ``W d <= 0`` (approximately) when unbounded.
    """
    dtype = w.dtype
    kk = w.shape[0]
    rows6 = jnp.arange(6)
    # Fixed auxiliary direction for a face walk whose projected gradient vanishes.
    aux = jnp.asarray(_unit_directions(1, seed=1)[-1], dtype)

    def project(v, qs):
        # Modified Gram-Schmidt against the rows of qs (6, 6); unused rows are zero (no-ops).
        for i in range(6):
            v = v - _mm(qs[i], v) * qs[i]
        return v

    # Face walk, a rolled loop over step k (one compiled body, not six): the ray from the
    # origin along u, then 5 projected-gradient steps, each adding one active constraint
    # (orthonormalised into the rows of qs) until the point is a vertex. |y| grows at every step.
    def walk(k, st):
        y, qs, picked, unbounded, rec = st
        # Project twice ("twice is enough"): d must be orthogonal to the active rows to
        # float32 precision relative to |d| (not |y|), or dependent rows seem to block.
        py = project(project(y, qs), qs)
        pa = project(project(aux, qs), qs)
        small = jnp.linalg.norm(py) <= 1e-3 * jnp.linalg.norm(y)
        d = jnp.where(small, pa, py)
        d = jnp.where(k == 0, u, d / jnp.linalg.norm(d))
        in_basis = jnp.any(jnp.arange(kk)[:, None] == picked[None, :], axis=1)
        t, j, bounded = _ratio_test(w, b, y, d, in_basis)
        y = jnp.where(bounded, y + t * d, y)
        v = project(project(w[j], qs), qs)
        qs = jnp.where((rows6 == k)[:, None], (v / jnp.linalg.norm(v))[None, :], qs)
        picked = jnp.where(rows6 == k, j.astype(jnp.int32), picked)
        rec = jnp.where(bounded | unbounded, rec, d)
        return y, qs, picked, unbounded | ~bounded, rec

    st0 = (
        jnp.zeros(6, dtype),
        jnp.zeros((6, 6), dtype),
        jnp.full(6, -1, jnp.int32),
        jnp.array(False),
        jnp.zeros(6, dtype),
    )
    _, _, picked, unbounded, rec = jax.lax.fori_loop(0, 6, walk, st0)
    basis = picked
    binv = jnp.linalg.inv(w[basis])
    y = _mm(binv, b[basis])

    # Edge hops (simplex pivots on P): edge i of the vertex relaxes basis row i, direction
    # d_i = -binv[:, i]. All 6 edges are ratio-tested and the one whose far end has the largest
    # |y| is taken (|y|^2 is convex along an edge, so the endpoints decide). This local search
    # on the vertex graph escapes more local optima than first-order (steepest-edge) pricing,
    # which stops as soon as the facet contains its own foot point (GraspIt's stop rule).
    slack0 = jnp.maximum(b - _mm(w, y), 0.0)

    in_basis0 = jnp.any(jnp.arange(kk)[:, None] == basis[None, :], axis=1)
    # Hop until no edge improves (a local optimum of the vertex graph: every neighbouring
    # vertex checked) or n_hops hops. Under vmap the loop runs until all starts stop; a stopped
    # start's hop is a no-op, so the result does not depend on the batch.
    st = (jnp.int32(0), jnp.array(True), y, binv, basis, in_basis0, slack0, unbounded, rec)
    return _hops(w, b, st, n_hops)


def _hops(w, b, st, n_hops):
    """Up to ``n_hops`` more edge hops from hop state ``st``, stopping at a local optimum."""
    st = (jnp.int32(0), jnp.array(True)) + tuple(st[2:])
    return jax.lax.while_loop(lambda st: (st[0] < n_hops) & st[1], lambda st: _hop(w, b, st), st)


def _hop(w, b, st):
    """One edge hop of :func:`_search_one_start` (a no-op at a local optimum)."""
    i_hop, _, y, binv, basis, in_basis, slack, unbounded, rec = st
    kk = w.shape[0]
    rows6 = jnp.arange(6)
    dm = -binv
    s = _mm(w, dm)  # (K, 6): w_j . d_i
    dn = jnp.linalg.norm(dm, axis=0)
    blocks = (s > _BLOCK_TOL * dn[None, :]) & ~in_basis[:, None]
    t_all = jnp.where(blocks, slack[:, None] / jnp.where(blocks, s, 1.0), jnp.inf)
    t = jnp.min(t_all, axis=0)  # (6,)
    edge_unb = ~jnp.any(blocks, axis=0)
    g = _mm(y, dm)
    t_fin = jnp.where(edge_unb, 0.0, t)
    gain = 2.0 * t_fin * g + t_fin * t_fin * dn * dn
    i = jnp.argmax(gain)
    j = jnp.argmax(t_all[:, i] == t[i])
    # A relative threshold keeps float32 round-off from pivoting between ties.
    move = (gain[i] > 1e-6 * _mm(y, y)) & ~unbounded
    # Sherman-Morrison for replacing basis row i by w_j: B' = B + e_i (w_j - B_i)^T.
    col = binv[:, i]
    v = w[j] - w[basis[i]]
    vb = _mm(v, binv)
    binv_new = binv - col[:, None] * vb[None, :] / (1.0 + vb[i])
    basis_new = jnp.where(rows6 == i, j, basis)
    krange = jnp.arange(kk)
    in_basis_new = (in_basis & (krange != basis[i])) | (krange == j)
    y_new = _mm(binv_new, b[basis_new])
    slack_new = jnp.maximum(slack - t[i] * s[:, i], 0.0)
    y = jnp.where(move, y_new, y)
    binv = jnp.where(move, binv_new, binv)
    basis = jnp.where(move, basis_new, basis)
    in_basis = jnp.where(move, in_basis_new, in_basis)
    slack = jnp.where(move, slack_new, slack)
    # A singular basis (non-finite inverse) says nothing about boundedness.
    any_unb = jnp.any(edge_unb) & jnp.all(jnp.isfinite(binv))
    rec = jnp.where(unbounded | ~any_unb, rec, dm[:, jnp.argmax(edge_unb)])
    return i_hop + 1, move, y, binv, basis, in_basis, slack, unbounded | any_unb, rec


# ----------------------------------------------------------------------------------------------
# Outside: Wolfe's minimum-norm point
# ----------------------------------------------------------------------------------------------


def _min_norm_point(w: jax.Array, valid: jax.Array, n_iter: int) -> jax.Array:
    """Nearest point of ``conv(w[valid])`` to the origin (Wolfe 1976), fixed iteration count.

    Each iteration is one major cycle (add the most violating wrench) or one minor cycle (step
    towards the corral's affine minimum-norm point and drop a vertex); once converged it is a
    no-op. Only used to certify and measure the outside case.

    Args:
      w: ``(K, 6)`` wrenches scaled to max norm 1.
      valid: ``(K,)`` bool.
      n_iter: static number of iterations.

    Returns:
      ``(6,)`` the point ``x``.
    """
    dtype = w.dtype
    m = _CORRAL
    slots = jnp.arange(m)
    sq = jnp.where(valid, jnp.sum(w * w, axis=1), jnp.inf)
    j0 = jnp.argmin(sq)
    idx = jnp.zeros(m, jnp.int32).at[0].set(j0.astype(jnp.int32))
    on = slots == 0
    lam = jnp.where(on, 1.0, 0.0).astype(dtype)
    rhs = jnp.zeros((m + 1, 1), dtype).at[m, 0].set(1.0)

    def body(_, st):
        idx, on, lam, x, minor = st
        dots = jnp.where(valid, _mm(w, x), jnp.inf)
        dmin = jnp.min(dots)
        j = jnp.argmax(dots == dmin).astype(jnp.int32)
        in_corral = jnp.any(on & (idx == j))
        # Wolfe's stop test, relative to float32 rounding of w . x (~1e-7 |x|, |w| <= 1), so
        # points very near the hull still converge.
        gap_tol = _WOLFE_GAP * jnp.sqrt(_mm(x, x)) + 1e-20
        add = (_mm(x, x) - dmin > gap_tol) & ~minor & ~in_corral & jnp.any(~on)
        free = jnp.argmax(~on)
        idx = jnp.where(add & (slots == free), j, idx)
        on = on | (add & (slots == free))
        active = add | minor
        p = jnp.where(on[:, None], w[idx], 0.0)  # (m, 6)
        gram = _mm(p, p.T) + jnp.diag(jnp.where(on, 0.0, 1.0).astype(dtype))
        onf = on.astype(dtype)
        kkt = jnp.concatenate(
            [
                jnp.concatenate([gram, onf[:, None]], axis=1),
                jnp.concatenate([onf, jnp.zeros(1, dtype)])[None, :],
            ],
            axis=0,
        )
        alpha = jnp.where(on, _gj_solve(kkt, rhs)[:m, 0], 0.0)
        ok = jnp.all(jnp.isfinite(alpha))
        alpha = jnp.where(ok, alpha, lam)
        pos = jnp.all((alpha > 0.0) | ~on)
        # Minor cycle: largest step from lam towards alpha that stays in the simplex.
        neg = on & (alpha <= 0.0)
        ratio = jnp.where(neg, lam / jnp.where(neg, lam - alpha, 1.0), jnp.inf)
        theta = jnp.clip(jnp.min(ratio), 0.0, 1.0)
        drop = neg & (ratio == jnp.min(ratio))
        lam_minor = lam + theta * (alpha - lam)
        drop = on & (drop | (lam_minor <= 1e-12))
        lam_minor = jnp.where(drop, 0.0, lam_minor)
        lam_minor = lam_minor / jnp.sum(lam_minor)
        lam_new = jnp.where(pos, alpha, lam_minor)
        on_new = jnp.where(pos, on, on & ~drop)
        lam = jnp.where(active, lam_new, lam)
        on = jnp.where(active, on_new, on)
        minor = active & ~pos
        x = _mm(jnp.where(on[:, None], w[idx], 0.0).T, lam)
        return idx, on, lam, x, minor

    x0 = w[j0]
    st = jax.lax.fori_loop(0, n_iter, body, (idx, on, lam, x0, jnp.array(False)))
    return st[3]


# ----------------------------------------------------------------------------------------------
# Epsilon
# ----------------------------------------------------------------------------------------------


def _epsilon_one(w, mask, n_group, n_starts, n_hops, n_wolfe):
    """Signed epsilon of one wrench set. ``w: (K, 6)``, ``mask: (K,)`` -> scalar."""
    dtype = w.dtype
    kk = w.shape[0]
    w = jnp.where(mask[:, None], w, 0.0)
    # Scale to max norm 1 so that every tolerance is relative; epsilon scales linearly.
    norms = jnp.linalg.norm(w, axis=1)
    scale = jnp.max(norms)
    scale = jnp.where(scale > 0, scale, 1.0)
    ws = w / scale

    def support(u):  # h(u) over valid wrenches; (..., 6) -> (...)
        return jnp.max(jnp.where(mask[:, None], _mm(ws, u.T), -jnp.inf), axis=0)

    dirs = jnp.asarray(_unit_directions(n_starts * n_group), dtype)
    h_dirs = support(dirs)  # (D,)
    eps_up = jnp.min(h_dirs)

    # Inside search from the n_starts sampled directions with the smallest support value.
    # Diverse starts: the random directions fall in n_starts fixed groups, and each start is
    # the group's direction of smallest h (a global top-k clusters in one basin).
    h_groups = h_dirs[12:].reshape(n_starts, -1)
    start = 12 + jnp.arange(n_starts) * h_groups.shape[1] + jnp.argmin(h_groups, axis=1)
    frac = jnp.arange(1, kk + 1, dtype=jnp.float32) * 0.6180339887
    b = (1.0 + _PERTURB * (frac - jnp.floor(frac))).astype(dtype)
    st = jax.vmap(lambda u: _search_one_start(ws, b, u, n_hops))(dirs[start])

    def facet_values(basis):
        # Exact finish: the facet through the 6 supporting wrenches, b = 1 (unperturbed).
        y = jax.vmap(lambda bs: _gj_solve(ws[bs], jnp.ones((6, 1), dtype))[:, 0])(basis)
        h = support(y) / jnp.linalg.norm(y, axis=1)
        return jnp.where(jnp.isfinite(h), h, jnp.inf)

    h_fac = facet_values(st[4])
    unbounded, rec = st[7], st[8]
    rec_u = rec / jnp.maximum(jnp.linalg.norm(rec, axis=1, keepdims=True), 1e-30)
    h_rec = jnp.where(unbounded, support(rec_u), jnp.inf)
    h_rec = jnp.where(jnp.isnan(h_rec), jnp.inf, h_rec)
    eps_in = jnp.minimum(eps_up, jnp.minimum(jnp.min(h_fac), jnp.min(h_rec)))
    # Rank-deficient or open hulls: the origin is at best on the boundary.
    eps_in = jnp.where(jnp.any(unbounded), jnp.minimum(eps_in, 0.0), eps_in)

    # Outside: Wolfe's point x; h(-x/|x|) < 0 certifies a separating hyperplane.
    x = _min_norm_point(ws, mask, n_wolfe)
    dist = jnp.linalg.norm(x)
    h_sep = support((-x / jnp.maximum(dist, 1e-30))[None, :])[0]
    # Below 1e-5 (relative) the float32 corral cannot tell outside from on-the-boundary. Very
    # close to the hull, float32 cannot resolve h(-x/|x|) < 0 either; a recession direction of
    # P (found by the inside search) certifies "not inside" instead.
    outside = (dist > 1e-5) & ((h_sep < 0.0) | jnp.any(unbounded))
    eps = jnp.where(outside, -dist, eps_in)
    eps = jnp.where(jnp.any(mask), eps, 0.0)
    return eps * scale


def epsilon(
    wrenches: jax.Array,
    mask: jax.Array,
    *,
    n_group: int = 4,
    n_starts: int = 64,
    n_hops: int = 12,
    n_wolfe: int = 40,
) -> jax.Array:
    """Signed Ferrari-Canny (L1) epsilon of ONE grasp's wrench set.

    ``eps = min_{|u|=1} max_j u . w_j`` over the valid wrenches: the distance from the origin
    to the boundary of their convex hull, negative (minus the distance to the hull) when the
    origin is outside. Degenerate hulls (rank < 6, fewer than 7 valid wrenches) give
    ``eps <= 0``; no valid wrench gives 0. Treat ``eps <= 0`` as no force closure (GraspIt
    returns -1 there).

    A pure kernel for one grasp: callers add the batch axis
    (:func:`atr_jax.grasp.evaluate.epsilons`, which also bounds the compilations of eager calls).
    Called eagerly it pads the wrench count to a power of two (masked), so any number of
    shapes compiles a few programs, at most :data:`EAGER_PROGRAMS` alive.

    Args:
      wrenches: ``(K, 6)`` wrenches (e.g. from :func:`grasp_wrenches`).
      mask: ``(K,)`` bool, valid wrenches; masked rows are ignored whatever they hold.
      n_group: static; random directions sampled per start (the start is the one of
        smallest support value), ``n_starts * n_group`` in all plus the 12 signed axes.
      n_starts: static number of vertex-hopping starts.
      n_hops: static; at most this many edge hops per start (each stops earlier at a local
        optimum: no neighbouring vertex better).
      n_wolfe: static number of Wolfe iterations (outside case).

    Returns:
      ``()`` epsilon, in the wrenches' units.

    Examples:
      >>> import jax.numpy as jnp
      >>> w = jnp.concatenate([jnp.eye(6), -jnp.eye(6)])  # cross-polytope
      >>> round(float(epsilon(w, jnp.ones(12, bool))), 5)  # 1 / sqrt(6)
      0.40825
    """
    wrenches = jnp.asarray(wrenches)
    mask = jnp.asarray(mask).astype(bool)
    if wrenches.ndim != 2 or wrenches.shape[-1] != 6:
        raise ValueError(f"wrenches: expected shape (K, 6), got {wrenches.shape}")
    if mask.shape != wrenches.shape[:-1]:
        raise ValueError(f"mask: expected shape {wrenches.shape[:-1]}, got {mask.shape}")
    if not (isinstance(wrenches, jax.core.Tracer) or isinstance(mask, jax.core.Tracer)):
        # called eagerly: the wrench count padded (masked) to a power of two >= 8 and one
        # jitted program per bucket, at most EAGER_PROGRAMS alive, instead of a compilation
        # per shape of every operation (a long-lived process ran out of memory maps)
        k = wrenches.shape[0]
        kb = max(8, 1 << max(k - 1, 0).bit_length())
        w = jnp.concatenate([wrenches, jnp.zeros((kb - k, 6), wrenches.dtype)])
        m = jnp.concatenate([mask, jnp.zeros((kb - k,), bool)])
        parallel.bound_programs(epsilon_program, max_live=EAGER_PROGRAMS)
        return epsilon_program(w, m, n_group, n_starts, n_hops, n_wolfe)
    return _epsilon_one(wrenches, mask, n_group, n_starts, n_hops, n_wolfe)


EAGER_PROGRAMS = 8  # compiled programs of eager epsilon calls kept alive
epsilon_program = jax.jit(_epsilon_one, static_argnums=(2, 3, 4, 5))


# ----------------------------------------------------------------------------------------------
# Benchmark
# ----------------------------------------------------------------------------------------------


def random_wrench_sets(
    key: jax.Array, batch: int, k: int, kind: str = "cylinder", n_edges: int = 8
) -> tuple[jax.Array, jax.Array]:
    """Test wrench sets: cylinder grasps or Gaussian clouds.

    ``"cylinder"``: ``k // n_edges`` contacts on the side of a radius-1, height-3 cylinder
    (inward normals, com at the centre, ``mu`` in [0.3, 1]), some slots masked so that 3 to
    ``k // n_edges`` contacts are valid. ``"gauss"``: ``k`` standard normal wrenches plus a
    common offset of scale 0.3 (mostly force closure).

    Args:
      key: PRNG key.
      batch: number of sets.
      k: wrenches per set.
      kind: ``"cylinder"`` or ``"gauss"``.
      n_edges: pyramid edges (cylinder sets).

    Returns:
      ``(wrenches, mask)``: ``(batch, k, 6)`` float32 and ``(batch, k)`` bool.
    """
    if kind == "gauss":
        key_w, key_off = jax.random.split(key)
        w = jax.random.normal(key_w, (batch, k, 6)) + 0.3 * jax.random.normal(
            key_off, (batch, 1, 6)
        )
        return w, jnp.ones((batch, k), bool)
    if kind != "cylinder":
        raise ValueError(f"kind must be 'cylinder' or 'gauss', got {kind!r}")
    nc = k // n_edges
    if nc < 1:
        raise ValueError(f"k={k} is less than n_edges={n_edges}")
    key_a, key_z, key_mu, key_n = jax.random.split(key, 4)
    ang = jax.random.uniform(key_a, (batch, nc), maxval=2.0 * math.pi)
    z = jax.random.uniform(key_z, (batch, nc), minval=-1.5, maxval=1.5)
    mu = jax.random.uniform(key_mu, (batch, nc), minval=0.3, maxval=1.0)
    n_valid = jax.random.randint(key_n, (batch,), min(3, nc), nc + 1)
    radial = jnp.stack([jnp.cos(ang), jnp.sin(ang), jnp.zeros_like(ang)], axis=-1)
    points = radial + jnp.stack([jnp.zeros_like(z), jnp.zeros_like(z), z], axis=-1)
    valid = jnp.arange(nc)[None, :] < n_valid[:, None]
    com = jnp.zeros(3)
    rho = math.sqrt(1.0 + 1.5**2)
    w, m = jax.vmap(lambda p, n, v, f: grasp_wrenches(p, n, v, f, com, rho, n_edges))(
        points, -radial, valid, mu
    )
    pad = k - nc * n_edges
    w = jnp.concatenate([w, jnp.zeros((batch, pad, 6), w.dtype)], axis=1)
    m = jnp.concatenate([m, jnp.zeros((batch, pad), bool)], axis=1)
    return w, m


def qhull_epsilon(w: np.ndarray) -> float:
    """float64 reference: min over qhull facets of ``-offset`` (origin inside when > 0).

    Args:
      w: ``(K, 6)`` valid wrenches.

    Returns:
      epsilon if the origin is inside, else the (negative) most-violated facet offset;
      ``nan`` if qhull fails (degenerate input).
    """
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(np.asarray(w, np.float64))
    except (QhullError, ValueError):
        return float("nan")
    return float(np.min(-hull.equations[:, -1]))
