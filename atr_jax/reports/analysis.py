"""Post-hoc analysis of ATR results: PCA, joint coupling and compliance (Hammond et al., VI-A).

Everything here reads result arrays (kept grasps' joint values, design ranges) and never runs
the planner. All statistics are computed in float64 numpy.

* :func:`pca` - PCA of the kept grasps on the standardised unlocked DOFs (Sec. VI-A, Fig. 10).
  Loadings follow the biplot convention (Jolliffe, ref. [23] of the paper):
  ``loadings = components * sqrt(explained_variance)``. The columns are standardised with the
  sample std (``ddof=1``), so PCA runs on the correlation matrix ``R`` and a loading is exactly
  the correlation between a DOF and a PC score; ``sum_k loadings[k, j]**2 == 1`` over all PCs.
* :func:`coupling_suggestions` - DOF groups that move together (Fig. 11: left and right
  abduction): large loadings on one PC *and* high pairwise correlation, with the evidence. DOFs
  loading heavily on several PCs are flagged (the paper's caveat: such a DOF would need one
  coupling per PC motor).
* :func:`compliance_table` - Sec. VI-A's rule of thumb: ranges <= 30 deg could be compliant
  flexures, ranges >= 90 deg warrant full actuation.
* :func:`plot_biplot`, :func:`plot_pc1_loadings`, :func:`plot_explained_variance` - Figs. 10-11
  (matplotlib is imported lazily; figures are drawn on an Agg canvas, pyplot is never touched).
* :func:`write_analysis` - all of the above for the original and the minimum-complexity design.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence

import numpy as np

from atr_jax.atr.demotion import RANGE_TOL, levels_from_range
from atr_jax.model.hand import DOF_NAMES
from atr_jax.reports import table3
from atr_jax.util.fileio import atomic_png, atomic_write

__all__ = [
    "PCAResult",
    "pca",
    "CouplingSuggestion",
    "MultiPCWarning",
    "CouplingReport",
    "CouplingThresholds",
    "coupling_suggestions",
    "format_suggestions",
    "ComplianceRow",
    "compliance_table",
    "compliance_markdown",
    "plot_biplot",
    "plot_pc1_loadings",
    "plot_explained_variance",
    "write_analysis",
]

# An active DOF whose kept values have a std at or below this (radians) carries no information;
# standardising it would only blow float noise up to unit variance, so it is dropped.
ZERO_STD_TOL = 1e-6


def _default_names(d: int) -> tuple[str, ...]:
    return DOF_NAMES if d == len(DOF_NAMES) else tuple(f"dof{i}" for i in range(d))


def _as_solutions(solutions, active, names):
    """Validate eagerly; return float64 ``(n, d)`` solutions, ``(d,)`` bool active, names."""
    x = np.asarray(solutions, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"solutions: expected shape (n, d), got {x.shape}")
    act = np.asarray(active, dtype=bool)
    if act.shape != (x.shape[1],):
        raise ValueError(f"active: expected shape ({x.shape[1]},), got {act.shape}")
    names = _default_names(x.shape[1]) if names is None else tuple(names)
    if len(names) != x.shape[1]:
        raise ValueError(f"names: expected {x.shape[1]} names, got {len(names)}")
    bad = ~np.isfinite(x[:, act])
    if bad.any():
        row, col = np.argwhere(bad)[0]
        j = int(np.flatnonzero(act)[col])
        raise ValueError(f"solutions[{row}, {j}] ({names[j]}): not finite ({x[row, j]})")
    if x.shape[0] < 3:
        raise ValueError(f"solutions: PCA needs at least 3 grasps, got {x.shape[0]}")
    return x, act, names


# --------------------------------------------------------------------------------------- PCA
@dataclasses.dataclass(frozen=True)
class PCAResult:
    """PCA of kept grasps on standardised active DOFs (k components, m kept DOFs, n grasps).

    Attributes:
      explained_variance_ratio: ``(k,)`` share of the total variance (= m) per PC.
      explained_variance: ``(k,)`` eigenvalues of the DOFs' correlation matrix.
      components: ``(k, m)`` unit eigenvectors. Sign convention: each PC's largest-magnitude
        entry is positive (PCA signs are arbitrary; this makes results reproducible).
      loadings: ``(k, m)`` ``components * sqrt(explained_variance)[:, None]`` (biplot
        convention) = correlation of each DOF with each PC score.
      scores: ``(n, k)`` standardised grasps projected on the components.
      dof_names, dof_index: the m kept DOFs (names, indices into the full DOF vector).
      mean, scale: ``(m,)`` per-DOF mean and sample std (radians) used to standardise.
      dropped: names of active DOFs dropped for zero variance (see ``notes``).
      notes: human-readable remarks (dropped columns, rank deficiency).
    """

    explained_variance_ratio: np.ndarray
    explained_variance: np.ndarray
    components: np.ndarray
    loadings: np.ndarray
    scores: np.ndarray
    dof_names: tuple[str, ...]
    dof_index: tuple[int, ...]
    mean: np.ndarray
    scale: np.ndarray
    dropped: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def n_components(self) -> int:
        return int(self.explained_variance_ratio.shape[0])

    def to_dict(self) -> dict:
        """JSON-ready summary (scores are left out: they are per grasp)."""
        return {
            "dof_names": list(self.dof_names),
            "dof_index": list(self.dof_index),
            "explained_variance_ratio": self.explained_variance_ratio.tolist(),
            "explained_variance": self.explained_variance.tolist(),
            "loadings": self.loadings.tolist(),
            "dropped": list(self.dropped),
            "notes": list(self.notes),
            "n_samples": int(self.scores.shape[0]),
        }


def pca(solutions, active, n_components: int | None = None, *, names=None, zero_std_tol=None):
    """PCA of the kept grasps on the standardised unlocked DOFs (scikit-learn, float64).

    Args:
      solutions: ``(n, d)`` joint values (radians) of the kept grasps, ``d = 24`` for the hand.
      active: ``(d,)`` bool, True for unlocked DOFs; only these columns are analysed.
      n_components: number of PCs to keep (default: all, ``min(n, m)``).
      names: DOF names (default :data:`~atr_jax.model.hand.DOF_NAMES` when ``d == 24``).
      zero_std_tol: active columns with sample std <= this (radians) are dropped with a note
        (default :data:`ZERO_STD_TOL`).

    Returns:
      A :class:`PCAResult`.

    Raises:
      ValueError: bad shapes, non-finite values, fewer than 3 grasps, no DOF with variance, or
        ``n_components`` out of range.
    """
    from sklearn.decomposition import PCA

    x, act, names = _as_solutions(solutions, active, names)
    tol = ZERO_STD_TOL if zero_std_tol is None else float(zero_std_tol)
    idx = np.flatnonzero(act)
    std = x[:, idx].std(axis=0, ddof=1)
    keep = std > tol
    dropped = tuple(names[j] for j in idx[~keep])
    notes = []
    if dropped:
        notes.append(
            f"dropped {len(dropped)} active DOF(s) with zero variance (std <= {tol:g} rad): "
            + ", ".join(dropped)
        )
    idx, std = idx[keep], std[keep]
    if idx.size == 0:
        raise ValueError("pca: no active DOF varies across the solutions; nothing to analyse")
    n, m = x.shape[0], idx.size
    k_max = min(n, m)
    k = k_max if n_components is None else int(n_components)
    if not 1 <= k <= k_max:
        raise ValueError(f"pca: n_components must be in 1..{k_max}, got {n_components}")
    mean = x[:, idx].mean(axis=0)
    # ddof=1 std so that z.T @ z / (n - 1) is exactly the correlation matrix (sklearn's
    # explained_variance_ also divides by n - 1): loadings are then DOF-PC correlations.
    z = (x[:, idx] - mean) / std
    model = PCA(n_components=k, svd_solver="full").fit(z)
    comps = np.array(model.components_, dtype=np.float64)
    # Deterministic signs: the largest-|.| entry of every component is positive.
    flip = np.sign(comps[np.arange(k), np.argmax(np.abs(comps), axis=1)])
    comps = comps * np.where(flip == 0, 1.0, flip)[:, None]
    var = np.maximum(np.asarray(model.explained_variance_, np.float64), 0.0)
    if n <= m:
        notes.append(f"{n} grasps for {m} DOFs: at most {n - 1} PCs carry variance")
    return PCAResult(
        explained_variance_ratio=np.asarray(model.explained_variance_ratio_, np.float64),
        explained_variance=var,
        components=comps,
        loadings=comps * np.sqrt(var)[:, None],
        scores=z @ comps.T,
        dof_names=tuple(names[j] for j in idx),
        dof_index=tuple(int(j) for j in idx),
        mean=mean,
        scale=std,
        dropped=dropped,
        notes=tuple(notes),
    )


# ---------------------------------------------------------------------------------- coupling
@dataclasses.dataclass(frozen=True)
class CouplingSuggestion:
    """A group of DOFs that could share one actuator (Sec. VI-A, Fig. 11), with its evidence.

    Attributes:
      dofs, dof_index: member names and indices into the full DOF vector.
      kind: ``"coupled"`` (all move in the same direction) or ``"anti-coupled"`` (some move in
        opposite directions; see ``signs``).
      signs: ``+1 / -1`` per member, relative to the member with the largest loading.
      pc: 0-based index of the PC the group loads on (``pc=0`` is PC1).
      pc_variance_ratio: that PC's share of the total variance.
      loadings: the members' loadings on that PC.
      correlations: ``(dof_a, dof_b, r)`` Pearson correlation of every member pair.
      min_abs_correlation: the weakest pair's ``|r|``.
      group_share_of_pc: share of the PC's variance carried by the group,
        ``sum(loadings**2) / explained_variance[pc]``.
    """

    dofs: tuple[str, ...]
    dof_index: tuple[int, ...]
    kind: str
    signs: tuple[int, ...]
    pc: int
    pc_variance_ratio: float
    loadings: tuple[float, ...]
    correlations: tuple[tuple[str, str, float], ...]
    min_abs_correlation: float
    group_share_of_pc: float

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["correlations"] = [list(c) for c in self.correlations]
        return d


@dataclasses.dataclass(frozen=True)
class MultiPCWarning:
    """A DOF with ``|loading| >= threshold`` on several PCs: coupling it would tie it to one
    actuator per PC (the paper's caveat, Sec. VI-A)."""

    dof: str
    dof_index: int
    pcs: tuple[int, ...]
    loadings: tuple[float, ...]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class CouplingReport:
    """Result of :func:`coupling_suggestions`: the suggestions, the multi-PC warnings, the PCA
    they came from, the PCs considered and the thresholds used (:class:`CouplingThresholds`
    as a dict, its defaults resolved)."""

    suggestions: tuple[CouplingSuggestion, ...]
    warnings: tuple[MultiPCWarning, ...]
    pca: PCAResult
    n_pcs_considered: int
    thresholds: dict

    def to_dict(self) -> dict:
        return {
            "suggestions": [s.to_dict() for s in self.suggestions],
            "warnings": [w.to_dict() for w in self.warnings],
            "n_pcs_considered": self.n_pcs_considered,
            "thresholds": dict(self.thresholds),
        }


def _complete_linkage(members, load, corr, corr_threshold):
    """Groups of ``members`` in which *every* pair is strongly and consistently correlated.

    A pair qualifies when ``|r| >= corr_threshold`` and ``sign(r)`` agrees with the signs of
    the two loadings (same-sign loadings need r > 0). Pairs are merged strongest first, and
    two groups merge only if all cross pairs qualify (complete linkage), so a group is never a
    chain of weakly related DOFs.
    """

    def ok(a, b):
        r = corr[a, b]
        return abs(r) >= corr_threshold and np.sign(r) == np.sign(load[a]) * np.sign(load[b])

    pairs = [(abs(corr[a, b]), a, b) for i, a in enumerate(members) for b in members[i + 1 :]]
    group_of = {a: frozenset([a]) for a in members}
    for _, a, b in sorted((p for p in pairs if ok(p[1], p[2])), reverse=True):
        ga, gb = group_of[a], group_of[b]
        if ga is gb or not all(ok(u, v) for u in ga for v in gb):
            continue
        merged = ga | gb
        for u in merged:
            group_of[u] = merged
    return sorted({g for g in group_of.values() if len(g) >= 2}, key=sorted)


@dataclasses.dataclass(frozen=True)
class CouplingThresholds:
    """The thresholds of :func:`coupling_suggestions`.

    Attributes:
      loading_threshold: minimum ``|loading|`` (a DOF-PC correlation) on the shared PC.
      corr_threshold: minimum pairwise ``|r|`` between group members.
      variance_to_explain: consider the leading PCs up to this cumulative variance share.
      max_pcs: optional cap on the number of PCs considered.
      multi_pc_threshold: ``|loading|`` that counts as heavy for the multi-PC warning
        (default: ``loading_threshold``).
      multi_pc_min_eigenvalue: only PCs with a larger eigenvalue count for the warning.
        Default: the Marchenko-Pastur edge ``(1 + sqrt(m / (n - 1)))**2``, the largest
        eigenvalue expected from m *independent* DOFs; PCs below it are arbitrary rotations of
        noise, and a DOF spread over several of them is no finding.
    """

    loading_threshold: float = 0.5
    corr_threshold: float = 0.6
    variance_to_explain: float = 0.9
    max_pcs: int | None = None
    multi_pc_threshold: float | None = None
    multi_pc_min_eigenvalue: float | None = None


def coupling_suggestions(
    solutions,
    active,
    thresholds: CouplingThresholds | None = None,
    *,
    names=None,
    pca_result: PCAResult | None = None,
) -> CouplingReport:
    """DOF groups that move together in the kept grasps, with evidence (Sec. VI-A, Fig. 11).

    For each leading PC, the DOFs with ``|loading| >= loading_threshold`` are candidates; among
    them, groups are formed in which every pair has ``|r| >= corr_threshold`` with the sign the
    loadings predict (:func:`_complete_linkage`). A group found on several PCs is reported once,
    on the PC where its members' squared loadings sum highest; subsets of a larger reported
    group are dropped. A DOF with ``|loading| >= multi_pc_threshold`` on two or more of
    the considered PCs gets a :class:`MultiPCWarning`.

    Args:
      solutions: ``(n, d)`` kept grasps (radians).
      active: ``(d,)`` bool unlocked DOFs.
      thresholds: a :class:`CouplingThresholds` (default: its defaults).
      names: DOF names (default :data:`~atr_jax.model.hand.DOF_NAMES`).
      pca_result: reuse a :func:`pca` of the same solutions instead of recomputing it.

    Returns:
      A :class:`CouplingReport`; ``report.suggestions`` is ordered by PC, then by mean
      ``|loading|``.
    """
    t = CouplingThresholds() if thresholds is None else thresholds
    x, act, names = _as_solutions(solutions, active, names)
    res = pca(x, act, names=names) if pca_result is None else pca_result
    cum = np.cumsum(res.explained_variance_ratio)
    n_pcs = int(min(np.searchsorted(cum, t.variance_to_explain - 1e-12) + 1, res.n_components))
    if t.max_pcs is not None:
        n_pcs = max(1, min(n_pcs, int(t.max_pcs)))
    corr = np.atleast_2d(np.corrcoef(x[:, list(res.dof_index)], rowvar=False))
    pos = {name: i for i, name in enumerate(res.dof_names)}

    # Candidate groups on every considered PC; a group seen on several PCs is reported on the
    # one where it carries the most variance (near-degenerate PCs mix groups, so the first PC
    # a group appears on may show it only weakly), and subsets of larger groups are dropped.
    best = {}
    for k in range(n_pcs):
        load = res.loadings[k]
        members = [int(j) for j in np.flatnonzero(np.abs(load) >= t.loading_threshold)]
        for group in _complete_linkage(members, load, corr, t.corr_threshold):
            weight = float(np.sum(load[sorted(group)] ** 2))
            if group not in best or weight > best[group][0]:
                best[group] = (weight, k)
    suggestions = []
    for group, (_, k) in best.items():
        if any(group < other for other in best):
            continue
        load = res.loadings[k]
        g = sorted(group, key=lambda j: (-abs(load[j]), j))
        ref = np.sign(load[g[0]])
        signs = tuple(int(np.sign(load[j]) * ref) for j in g)
        pairs = tuple(
            (res.dof_names[a], res.dof_names[b], float(corr[a, b]))
            for i, a in enumerate(g)
            for b in g[i + 1 :]
        )
        suggestions.append(
            CouplingSuggestion(
                dofs=tuple(res.dof_names[j] for j in g),
                dof_index=tuple(res.dof_index[j] for j in g),
                kind="coupled" if all(s == 1 for s in signs) else "anti-coupled",
                signs=signs,
                pc=k,
                pc_variance_ratio=float(res.explained_variance_ratio[k]),
                loadings=tuple(float(load[j]) for j in g),
                correlations=pairs,
                min_abs_correlation=float(min(abs(p[2]) for p in pairs)),
                group_share_of_pc=float(
                    np.sum(load[g] ** 2) / max(res.explained_variance[k], 1e-300)
                ),
            )
        )
    suggestions.sort(key=lambda s: (s.pc, -float(np.mean(np.abs(s.loadings)))))

    heavy_thr = t.loading_threshold if t.multi_pc_threshold is None else t.multi_pc_threshold
    n, m = x.shape[0], len(res.dof_names)
    min_eig = t.multi_pc_min_eigenvalue
    if min_eig is None:
        min_eig = (1.0 + np.sqrt(m / (n - 1))) ** 2
    signal = res.explained_variance[:n_pcs] > min_eig
    heavy = (np.abs(res.loadings[:n_pcs]) >= heavy_thr) & signal[:, None]
    warnings = tuple(
        MultiPCWarning(
            dof=name,
            dof_index=res.dof_index[pos[name]],
            pcs=tuple(int(k) for k in np.flatnonzero(heavy[:, j])),
            loadings=tuple(float(res.loadings[k, j]) for k in np.flatnonzero(heavy[:, j])),
        )
        for j, name in enumerate(res.dof_names)
        if heavy[:, j].sum() >= 2
    )
    used = dataclasses.replace(
        t, multi_pc_threshold=heavy_thr, multi_pc_min_eigenvalue=float(min_eig)
    )
    return CouplingReport(tuple(suggestions), warnings, res, n_pcs, dataclasses.asdict(used))


def format_suggestions(report: CouplingReport, title: str | None = None) -> str:
    """Markdown (also readable as plain text): a table of suggestions, then the warnings."""
    t = report.thresholds
    lines = [f"## {title}", ""] if title else []
    lines += [
        f"Thresholds: |loading| >= {t['loading_threshold']:g} on one PC and pairwise "
        f"|r| >= {t['corr_threshold']:g}; {report.n_pcs_considered} leading PC(s) considered "
        f"(up to {100 * t['variance_to_explain']:g} % cumulative variance). Loadings are "
        "DOF-PC correlations (components * sqrt(eigenvalue)).",
        "",
    ]
    if report.suggestions:
        lines += [
            "| # | kind | DOFs (sign) | PC | PC var. % | loadings | min abs r "
            "| group share of PC |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for i, s in enumerate(report.suggestions, 1):
            members = zip(s.dofs, s.signs, strict=True)
            dofs = ", ".join(f"{d} ({'+' if g > 0 else '-'})" for d, g in members)
            loads = ", ".join(f"{v:+.2f}" for v in s.loadings)
            lines.append(
                f"| {i} | {s.kind} | {dofs} | PC{s.pc + 1} | {100 * s.pc_variance_ratio:.1f} | "
                f"{loads} | {s.min_abs_correlation:.2f} | {100 * s.group_share_of_pc:.0f} % |"
            )
    else:
        lines.append("No coupling suggestions at these thresholds.")
    lines.append("")
    if report.warnings:
        lines += [
            f"DOFs loading heavily (|loading| >= {t['multi_pc_threshold']:g}) on several PCs "
            f"with eigenvalue > {t['multi_pc_min_eigenvalue']:.2f} (coupling them would tie "
            "each to one actuator per PC):",
            "",
        ]
        for w in report.warnings:
            loads = ", ".join(f"PC{k + 1} {v:+.2f}" for k, v in zip(w.pcs, w.loadings, strict=True))
            lines.append(f"- {w.dof}: {loads}")
        lines.append("")
    for note in report.pca.notes:
        lines.append(f"Note: {note}")
    if report.pca.notes:
        lines.append("")
    return "\n".join(lines)


# -------------------------------------------------------------------------------- compliance
FLEXURE = "passive flexure candidate"
FULLY_ACTUATED = "fully actuated"
RIGID = "rigid"
REDUCED = "actuated (reduced)"


@dataclasses.dataclass(frozen=True)
class ComplianceRow:
    """One DOF of :func:`compliance_table`: name, motion range (deg), Table III level, advice."""

    name: str
    range_deg: float
    level: int
    suggestion: str


def compliance_table(
    lower,
    upper,
    names: Sequence[str] = DOF_NAMES,
    *,
    flexure_max_deg: float = 30.0,
    actuated_min_deg: float = 90.0,
    tol: float = RANGE_TOL,
) -> list[ComplianceRow]:
    """Per-DOF compliance advice from motion ranges (Sec. VI-A).

    ``range <= tol`` (locked) -> ``"rigid"``; ``0 < range <= 30 deg`` -> ``"passive flexure
    candidate"``; ``range >= 90 deg`` -> ``"fully actuated"``; otherwise ``"actuated
    (reduced)"``. Comparisons allow ``tol`` radians (float32 ranges of 30 deg are not exact).
    The level is :func:`~atr_jax.atr.demotion.levels_from_range` (Table III).

    Args:
      lower, upper: ``(d,)`` joint limits (radians).
      names: ``d`` DOF names.
    """
    lo = np.asarray(lower, np.float64)
    hi = np.asarray(upper, np.float64)
    if lo.shape != hi.shape or lo.ndim != 1 or len(names) != lo.shape[0]:
        raise ValueError(
            f"compliance_table: lower {lo.shape}, upper {hi.shape} and {len(names)} names "
            "must all describe the same DOFs"
        )
    rng = hi - lo
    if np.any(rng < -tol) or not np.all(np.isfinite(rng)):
        i = int(np.argmax((rng < -tol) | ~np.isfinite(rng)))
        raise ValueError(f"compliance_table: bad range for {names[i]}: [{lo[i]}, {hi[i]}]")
    lvl = np.asarray(levels_from_range(rng, tol=tol))
    rows = []
    for name, r, level in zip(names, rng, lvl, strict=True):
        if r <= tol:
            advice = RIGID
        elif r <= np.deg2rad(flexure_max_deg) + tol:
            advice = FLEXURE
        elif r >= np.deg2rad(actuated_min_deg) - tol:
            advice = FULLY_ACTUATED
        else:
            advice = REDUCED
        rows.append(ComplianceRow(str(name), float(np.rad2deg(max(r, 0.0))), int(level), advice))
    return rows


def compliance_markdown(rows: Sequence[ComplianceRow], title: str | None = None) -> str:
    """Markdown table of :func:`compliance_table` rows, with a count per suggestion."""
    lines = [f"## {title}", ""] if title else []
    lines += ["| DOF | range (deg) | level | suggestion |", "|---|---|---|---|"]
    lines += [f"| {r.name} | {r.range_deg:.1f} | {r.level} | {r.suggestion} |" for r in rows]
    counts = {}
    for r in rows:
        counts[r.suggestion] = counts.get(r.suggestion, 0) + 1
    lines += ["", "; ".join(f"{k}: {v}" for k, v in counts.items()), ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------- figures
def _save_figure(fig, path) -> str:
    return os.fspath(atomic_png(path, fig, bbox_inches="tight"))


def _write_text(path, text: str) -> str:
    return os.fspath(atomic_write(path, text))


def _figure(figsize):
    # A bare Figure renders through Agg on savefig; pyplot's global state is never touched.
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def plot_biplot(
    pca_result: PCAResult, path, title: str | None = None, *, label_min_length: float = 0.15
) -> str:
    """Fig. 10: grasps as dots in PC1-PC2 space, DOF loadings as labelled arrows.

    Loadings are correlations, so arrows lie inside the unit circle (drawn dashed). Scores are
    divided by one common factor, their largest ``|score|`` on PC1-PC2, to share the axes;
    the relative spread of the dots is kept. Arrows shorter than ``label_min_length`` are not
    labelled (they would pile up at the origin). With a single PC, PC2 is drawn as 0.
    """
    res = pca_result
    scores = np.zeros((res.scores.shape[0], 2))
    load = np.zeros((2, len(res.dof_names)))
    k = min(2, res.n_components)
    scores[:, :k], load[:k] = res.scores[:, :k], res.loadings[:k]
    scores = scores / max(float(np.max(np.abs(scores))), 1e-12)
    fig = _figure((7.0, 7.0))
    ax = fig.add_subplot()
    ax.scatter(scores[:, 0], scores[:, 1], s=10, color="tab:blue", alpha=0.5, label="grasps")
    t = np.linspace(0.0, 2.0 * np.pi, 200)
    ax.plot(np.cos(t), np.sin(t), "--", color="0.7", lw=0.8)
    for j, name in enumerate(res.dof_names):
        dx, dy = load[0, j], load[1, j]
        ax.annotate(
            "", xy=(dx, dy), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="tab:red")
        )
        if np.hypot(dx, dy) >= label_min_length:
            ax.text(1.08 * dx, 1.08 * dy, name, fontsize=7, ha="center", va="center")
    evr = np.zeros(2)
    evr[:k] = res.explained_variance_ratio[:k]
    ax.set_xlabel(f"PC1 ({100 * evr[0]:.1f} %)")
    ax.set_ylabel(f"PC2 ({100 * evr[1]:.1f} %)")
    ax.set_xlim(-1.25, 1.25)
    ax.set_ylim(-1.25, 1.25)
    ax.set_aspect("equal")
    ax.axhline(0, color="0.85", lw=0.5)
    ax.axvline(0, color="0.85", lw=0.5)
    ax.set_title(title or "PCA biplot")
    return _save_figure(fig, path)


def plot_pc1_loadings(
    pca_result: PCAResult, path, title: str | None = None, *, threshold: float = 0.5
) -> str:
    """Fig. 11: bar chart of the PC1 loadings per DOF, dashed lines at ``+-threshold``."""
    res = pca_result
    load = res.loadings[0]
    fig = _figure((max(6.0, 0.35 * len(load) + 2.0), 4.5))
    ax = fig.add_subplot()
    colors = ["tab:red" if v >= 0 else "tab:blue" for v in load]
    ax.bar(np.arange(len(load)), load, color=colors)
    ax.set_xticks(np.arange(len(load)), res.dof_names, rotation=75, ha="right", fontsize=7)
    for y in (threshold, -threshold):
        ax.axhline(y, ls="--", color="0.5", lw=0.8)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_ylim(-1.05, 1.05)
    ax.set_ylabel("PC1 loading (correlation)")
    ax.set_title(title or f"PC1 loadings ({100 * res.explained_variance_ratio[0]:.1f} % var.)")
    return _save_figure(fig, path)


def plot_explained_variance(pca_results, path, title: str | None = None) -> str:
    """Explained variance per PC (bars) and cumulative (lines) of one or several designs.

    Args:
      pca_results: a :class:`PCAResult` or a mapping ``label -> PCAResult``.
    """
    if isinstance(pca_results, PCAResult):
        pca_results = {"design": pca_results}
    fig = _figure((7.0, 4.5))
    ax = fig.add_subplot()
    width = 0.8 / max(len(pca_results), 1)
    for i, (label, res) in enumerate(pca_results.items()):
        evr = res.explained_variance_ratio
        pcs = np.arange(1, len(evr) + 1)
        ax.bar(pcs + (i - (len(pca_results) - 1) / 2) * width, 100 * evr, width, label=label)
        ax.plot(pcs, 100 * np.cumsum(evr), marker="o", ms=3, label=f"{label} (cumulative)")
    ax.set_xlabel("principal component")
    ax.set_ylabel("explained variance (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.set_title(title or "Explained variance")
    return _save_figure(fig, path)


# ---------------------------------------------------------------------------- write_analysis
def _active_of(iteration: Mapping, tol: float = RANGE_TOL) -> np.ndarray:
    rng = np.asarray(iteration["upper"], np.float64) - np.asarray(iteration["lower"], np.float64)
    return rng > tol


def write_analysis(
    report: Mapping,
    solutions_by_iteration: Mapping,
    out_dir,
    thresholds: CouplingThresholds | None = None,
) -> dict[str, str]:
    """Write the PCA / coupling / compliance analysis of an ATR run into ``out_dir``.

    The *original* design is the first entry of ``report["iterations"]``; the *final* design is
    ``report["minimum_complexity_iteration"]`` (Sec. V; falls back to the last iteration).
    Active DOFs of a design are those with ``upper - lower > RANGE_TOL``.

    Files (each written atomically): ``fig10_biplot_original.png``, ``fig10_biplot_final.png``,
    ``fig11_pc1_loadings.png`` (final), ``pca_variance.png``, ``coupling.md`` (original and
    final), ``compliance.md`` (one table per iteration) and ``analysis.json``.

    Args:
      report: ATR report dict, ``{"iterations": [{"index", "levels", "lower", "upper",
        "init", ...}], "minimum_complexity_iteration", "dof_names", ...}`` (ranges in
        radians; the DOF names, :func:`atr_jax.reports.table3.dof_names`, name the DOFs in every
        table and figure: the paper hand's without ``dof_names``).
      solutions_by_iteration: iteration index (int or str) -> ``(n, d)`` kept grasps (``d``
        DOFs: 24 for the paper hand).
      out_dir: output folder (created).
      thresholds: the :class:`CouplingThresholds` of :func:`coupling_suggestions`.

    Returns:
      ``{file name: path}`` of everything written.
    """
    iterations = list(report.get("iterations", ()))
    if not iterations:
        raise ValueError("write_analysis: report['iterations'] is empty")
    by_index = {int(it["index"]): it for it in iterations}
    sols = {int(k): v for k, v in solutions_by_iteration.items()}
    original = int(iterations[0]["index"])
    final = report.get("minimum_complexity_iteration")
    final = int(iterations[-1]["index"]) if final is None else int(final)
    designs = {"original": original, "final": final}
    for label, i in designs.items():
        if i not in by_index:
            raise ValueError(f"write_analysis: {label} iteration {i} not in report['iterations']")
        if i not in sols:
            raise ValueError(f"write_analysis: no solutions for {label} iteration {i}")

    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    written = {}

    def out(name):
        return os.path.join(out_dir, name)

    names = table3.dof_names(report)
    for label, i in designs.items():
        width = np.shape(sols[i])[-1] if np.ndim(sols[i]) == 2 else None
        if width != len(names):
            raise ValueError(
                f"write_analysis: solutions of the {label} design (iteration {i}) have shape "
                f"{np.shape(sols[i])}, expected (n, {len(names)}) for the report's DOFs"
            )
    analysis = {"original_iteration": original, "final_iteration": final, "designs": {}}
    results, coupling_md = {}, ["# Joint coupling suggestions (Sec. VI-A, Fig. 11)", ""]
    for label, i in designs.items():
        active = _active_of(by_index[i])
        res = pca(sols[i], active, names=names)
        coup = coupling_suggestions(sols[i], active, thresholds, pca_result=res, names=names)
        results[label] = res
        coupling_md.append(format_suggestions(coup, title=f"{label} design (iteration {i})"))
        it = by_index[i]
        rows = compliance_table(it["lower"], it["upper"], names)
        analysis["designs"][label] = {
            "iteration": i,
            "pca": res.to_dict(),
            "coupling": coup.to_dict(),
            "compliance": [dataclasses.asdict(r) for r in rows],
        }
        name = f"fig10_biplot_{label}.png"
        written[name] = plot_biplot(res, out(name), title=f"Biplot, {label} design (iter. {i})")

    name = "fig11_pc1_loadings.png"
    written[name] = plot_pc1_loadings(
        results["final"], out(name), title=f"PC1 loadings, final design (iteration {final})"
    )
    name = "pca_variance.png"
    written[name] = plot_explained_variance(
        {f"{k} (iter. {designs[k]})": v for k, v in results.items()}, out(name)
    )
    written["coupling.md"] = _write_text(out("coupling.md"), "\n".join(coupling_md))

    compliance_md = [
        "# Compliance suggestions by motion range (Sec. VI-A)",
        "",
        "range <= 30 deg (and > 0): passive flexure candidate; >= 90 deg: fully actuated; "
        "locked: rigid (the paper suggests a compliant joint could replace a locked distal "
        "twist); otherwise: actuated (reduced).",
        "",
    ]
    for it in iterations:
        i = int(it["index"])
        tag = " (original)" if i == original else ""
        tag += " (final, minimum complexity)" if i == final else ""
        rows = compliance_table(it["lower"], it["upper"], names)
        compliance_md.append(compliance_markdown(rows, title=f"Iteration {i}{tag}"))
    written["compliance.md"] = _write_text(out("compliance.md"), "\n".join(compliance_md))
    written["analysis.json"] = _write_text(
        out("analysis.json"), json.dumps(analysis, indent=2, allow_nan=False) + "\n"
    )
    return written
