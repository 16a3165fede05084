"""Tests for atr_jax.reports.analysis: PCA vs a float64 numpy reference, planted couplings, compliance
branches, figures, write_analysis."""

import json

import numpy as np
import pytest

from atr_jax.model.hand import DOF_NAMES
from atr_jax.reports import analysis
from atr_jax.reports.analysis import (
    CouplingThresholds,
    compliance_markdown,
    compliance_table,
    coupling_suggestions,
    format_suggestions,
    pca,
    plot_biplot,
    plot_explained_variance,
    plot_pc1_loadings,
    write_analysis,
)

IDX = {name: i for i, name in enumerate(DOF_NAMES)}
LOCKED = IDX["middle/abduction"]  # locked in the paper hand (Table I)


def planted(n=200, seed=0, order="abd"):
    """Grasps where left/right abduction share one latent factor (same sign), middle proximal
    flexion and opposing base rotation another (opposite signs), the rest independent noise.

    PCA runs on correlations, so which group comes first is set by the noise on each group
    (pair correlation ``1 / (1 + e**2)``), not by the factor's scale: ``order`` is "abd"
    (abduction pair on PC1), "anti" or "equal" (near-degenerate PCs that may mix).
    """
    rng = np.random.default_rng(seed)
    e_a, e_b = {"abd": (0.1, 0.6), "anti": (0.6, 0.1), "equal": (0.2, 0.2)}[order]
    x = rng.normal(0.0, 0.3, size=(n, 24))
    a, b = rng.normal(size=n), rng.normal(size=n)
    noise = lambda e: e * rng.normal(size=n)  # noqa: E731
    x[:, IDX["left/abduction"]] = -0.8 + 0.5 * (a + noise(e_a))
    x[:, IDX["right/abduction"]] = 0.8 + 0.25 * (a + noise(e_a))
    x[:, IDX["middle/proximal_flexion"]] = 1.0 + 0.4 * (b + noise(e_b))
    x[:, IDX["opposing/base_rotation"]] = -0.3 * (b + noise(e_b))
    x[:, LOCKED] = 0.0
    active = np.ones(24, bool)
    active[LOCKED] = False
    return x, active


def test_pca_matches_numpy_correlation_eigendecomposition():
    x, active = planted()
    x[:, IDX["left/distal_twist"]] = 0.25  # active but constant -> dropped with a note
    res = pca(x, active)
    cols = [j for j in range(24) if active[j] and j != IDX["left/distal_twist"]]
    assert res.dof_index == tuple(cols)
    assert res.dof_names == tuple(DOF_NAMES[j] for j in cols)
    assert res.dropped == ("left/distal_twist",)
    assert any("left/distal_twist" in note for note in res.notes)

    # Naive float64 reference: eigen-decomposition of the correlation matrix.
    xs = x[:, cols]
    w, v = np.linalg.eigh(np.corrcoef(xs, rowvar=False))
    order = np.argsort(w)[::-1]
    w, v = w[order], v[:, order].T
    ref_loadings = v * np.sqrt(np.maximum(w, 0.0))[:, None]
    z = (xs - xs.mean(0)) / xs.std(0, ddof=1)
    sign = np.sign(np.sum(res.components * v, axis=1))  # per-PC sign ambiguity
    np.testing.assert_allclose(res.explained_variance, w, atol=1e-10)
    np.testing.assert_allclose(res.explained_variance_ratio, w / w.sum(), atol=1e-12)
    np.testing.assert_allclose(res.loadings, sign[:, None] * ref_loadings, atol=1e-8)
    np.testing.assert_allclose(res.scores, z @ (sign[:, None] * v).T, atol=1e-8)
    # Biplot loadings are DOF-PC correlations: rows of squares sum to 1 over all PCs.
    np.testing.assert_allclose(np.sum(res.loadings**2, axis=0), 1.0, atol=1e-10)
    pc1_corr = [np.corrcoef(xs[:, j], res.scores[:, 0])[0, 1] for j in range(len(cols))]
    np.testing.assert_allclose(res.loadings[0], pc1_corr, atol=1e-10)
    # Sign convention: the largest-|.| entry of every component is positive.
    assert np.all(
        res.components[np.arange(res.n_components), np.argmax(abs(res.components), 1)] > 0
    )


def test_pca_n_components_and_validation():
    x, active = planted(n=50)
    res = pca(x, active, n_components=3)
    assert res.loadings.shape == (3, 23) and res.scores.shape == (50, 3)
    assert res.explained_variance_ratio.sum() < 1.0
    with pytest.raises(ValueError, match="n_components"):
        pca(x, active, n_components=0)
    bad = x.copy()
    bad[3, 5] = np.nan
    with pytest.raises(ValueError, match=r"solutions\[3, 5\] \(left/distal_twist\)"):
        pca(bad, active)
    with pytest.raises(ValueError, match="active"):
        pca(x, active[:5])
    with pytest.raises(ValueError, match="no active DOF varies"):
        pca(np.zeros((10, 24)), active)
    # NaN in a locked (inactive) column is ignored.
    x[:, LOCKED] = np.nan
    assert pca(x, active).loadings.shape[1] == 23


@pytest.mark.parametrize("order", ["abd", "anti", "equal"])
def test_planted_couplings_found_with_signs(order):
    x, active = planted(order=order)
    report = coupling_suggestions(x, active)
    got = {frozenset(s.dofs): s for s in report.suggestions}
    abd = frozenset({"left/abduction", "right/abduction"})
    anti = frozenset({"middle/proximal_flexion", "opposing/base_rotation"})
    assert set(got) == {abd, anti}
    s = got[abd]
    assert s.kind == "coupled" and s.signs == (1, 1)
    assert np.sign(s.loadings[0]) == np.sign(s.loadings[1])
    assert s.correlations[0][2] > 0.75 and s.min_abs_correlation > 0.75
    t = got[anti]
    assert t.kind == "anti-coupled" and sorted(t.signs) == [-1, 1]
    assert np.sign(t.loadings[0]) != np.sign(t.loadings[1])
    assert t.correlations[0][2] < -0.75
    if order == "abd":
        # Well separated: the more strongly correlated pair is PC1, the other PC2, no warning.
        assert [set(sug.dofs) for sug in report.suggestions] == [abd, anti]
        assert [sug.pc for sug in report.suggestions] == [0, 1]
        assert report.warnings == ()
    # Close eigenvalues let PCs mix the two groups (then their DOFs may warn), but the
    # independent noise DOFs never do: their PCs lie below the noise edge.
    assert {w.dof for w in report.warnings} <= abd | anti
    for sug in report.suggestions:
        assert sug.pc_variance_ratio == pytest.approx(report.pca.explained_variance_ratio[sug.pc])
        assert sug.group_share_of_pc == pytest.approx(
            sum(v**2 for v in sug.loadings) / report.pca.explained_variance[sug.pc]
        )
        assert all(abs(v) >= 0.5 for v in sug.loadings)
        assert all(DOF_NAMES[j] == d for j, d in zip(sug.dof_index, sug.dofs, strict=True))
    text = format_suggestions(report, title="planted")
    assert "anti-coupled" in text and "left/abduction (+)" in text and "| PC1 |" in text
    json.dumps(report.to_dict())


def test_three_member_group_and_independent_data():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(200, 24))
    active = np.ones(24, bool)
    assert coupling_suggestions(x, active).suggestions == ()  # independent: nothing
    assert "No coupling suggestions" in format_suggestions(coupling_suggestions(x, active))
    f = rng.normal(size=200)
    for j, s in ((0, 1.0), (6, 1.0), (12, -1.0)):
        x[:, j] = s * f + 0.2 * rng.normal(size=200)
    (sug,) = coupling_suggestions(x, active).suggestions
    assert set(sug.dofs) == {"left/abduction", "middle/abduction", "right/abduction"}
    assert sug.kind == "anti-coupled" and len(sug.correlations) == 3
    sign_of = dict(zip(sug.dofs, sug.signs, strict=True))
    assert sign_of["right/abduction"] != sign_of["left/abduction"]


def test_multi_pc_warning():
    # Two factors with (nearly) orthogonal loading columns: d1-d4 follow the first, d5-d6 the
    # second, and d0 loads ~0.7 on both, so it loads heavily on two PCs (the paper's caveat).
    # d7, d8 are noise: their PCs lie below the noise edge and raise no warning. (A fixed seed:
    # PCA rotates the two factors a little differently per sample.)
    rng = np.random.default_rng(3)
    n = 400
    factor_loadings = np.array([[0.8, 0.8]] + [[0.9, -0.178]] * 4 + [[0.0, 0.9]] * 2)
    x = rng.normal(size=(n, 9))
    x[:, :7] = rng.normal(size=(n, 2)) @ factor_loadings.T + 0.3 * rng.normal(size=(n, 7))
    report = coupling_suggestions(x, np.ones(9, bool), names=[f"d{i}" for i in range(9)])
    assert [w.dof for w in report.warnings] == ["d0"]
    assert report.warnings[0].pcs == (0, 1)
    assert all(abs(v) >= 0.5 for v in report.warnings[0].loadings)
    assert "d0: PC1" in format_suggestions(report)
    groups = {frozenset(s.dofs) for s in report.suggestions}
    assert frozenset({"d1", "d2", "d3", "d4"}) in groups
    # Raising the eigenvalue floor above both PCs silences the warning.
    quiet = coupling_suggestions(
        x, np.ones(9, bool), CouplingThresholds(multi_pc_min_eigenvalue=10.0)
    )
    assert quiet.warnings == ()


def test_compliance_table_every_branch():
    d = np.deg2rad
    names = ("locked", "flex", "flex30", "reduced", "reduced60", "full", "full180")
    lo = d(np.array([10.0, 0.0, -15.0, 0.0, -30.0, -45.0, -180.0]))
    rng = d(np.array([0.0, 10.0, 30.0, 45.0, 60.0, 90.0, 180.0]))
    hi = (lo + rng).astype(np.float32)  # float32 ranges are not exact: tolerance applies
    rows = compliance_table(lo.astype(np.float32), hi, names)
    assert [r.name for r in rows] == list(names)
    assert [r.suggestion for r in rows] == [
        "rigid",
        "passive flexure candidate",
        "passive flexure candidate",
        "actuated (reduced)",
        "actuated (reduced)",
        "fully actuated",
        "fully actuated",
    ]
    assert [r.level for r in rows] == [1, 2, 2, 2, 3, 4, 4]
    np.testing.assert_allclose([r.range_deg for r in rows], np.rad2deg(rng), atol=1e-3)
    md = compliance_markdown(rows, title="hand-built")
    assert md.count("\n| ") == len(rows) + 1 and "rigid: 1" in md
    with pytest.raises(ValueError, match="bad range for flex"):
        compliance_table(lo, lo - np.array([0, 1, 0, 0, 0, 0, 0]), names)
    with pytest.raises(ValueError, match="same DOFs"):
        compliance_table(lo, hi, names[:3])


def _assert_png_not_blank(path):
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    assert float(np.var(img[..., :3])) > 0.0


def test_figures_written_and_not_blank(tmp_path):
    x, active = planted(n=80)
    res = pca(x, active)
    paths = [
        plot_biplot(res, tmp_path / "bi.png", title="biplot"),
        plot_pc1_loadings(res, tmp_path / "sub" / "pc1.png"),
        plot_explained_variance({"a": res, "b": pca(x[:40], active)}, tmp_path / "var.png"),
        plot_explained_variance(res, tmp_path / "var1.png"),
        plot_biplot(pca(x, active, n_components=1), tmp_path / "bi1.png"),
    ]
    for p in paths:
        _assert_png_not_blank(p)
    assert not [p for p in tmp_path.rglob(".tmp-*")]  # atomic writes leave no temp files


def _report(x_by_iter):
    """A small ATR-style report: iteration 0 = paper-like ranges, later ones narrower."""
    iterations = []
    for i in range(3):
        lower = np.full(24, -np.pi / 4)
        upper = np.full(24, np.pi / 4)
        lower[LOCKED] = upper[LOCKED] = 0.0
        if i >= 1:
            upper[5::6] = lower[5::6]  # distal twists locked
            upper[2] = lower[2] + np.deg2rad(30.0)
        if i >= 2:
            upper[4] = lower[4] + np.deg2rad(60.0)
        iterations.append(
            {
                "index": i,
                "levels": [4] * 24,
                "lower": lower.tolist(),
                "upper": upper.tolist(),
                "init": ((lower + upper) / 2).tolist(),
            }
        )
    return {"iterations": iterations, "minimum_complexity_iteration": 1}


def test_write_analysis_writes_every_file(tmp_path):
    x0, _ = planted(n=120, seed=3)
    x1, _ = planted(n=90, seed=4)
    x1[:, 5::6] = 0.1  # locked distal twists take one value
    report = _report(None)
    written = write_analysis(report, {"0": x0, 1: x1, 2: x1[:50]}, tmp_path / "out")
    expected = {
        "fig10_biplot_original.png",
        "fig10_biplot_final.png",
        "fig11_pc1_loadings.png",
        "pca_variance.png",
        "coupling.md",
        "compliance.md",
        "analysis.json",
    }
    assert set(written) == expected
    assert {p.name for p in (tmp_path / "out").iterdir()} == expected
    for name in expected:
        if name.endswith(".png"):
            _assert_png_not_blank(written[name])
    data = json.loads((tmp_path / "out" / "analysis.json").read_text())
    assert data["original_iteration"] == 0 and data["final_iteration"] == 1
    final = data["designs"]["final"]
    assert len(final["pca"]["dof_names"]) == 24 - 1 - 4  # middle abduction + 4 distal twists
    assert "left/distal_twist" not in final["pca"]["dof_names"]
    kinds = {frozenset(s["dofs"]): s["kind"] for s in final["coupling"]["suggestions"]}
    assert kinds[frozenset({"left/abduction", "right/abduction"})] == "coupled"
    assert len(data["designs"]["original"]["pca"]["explained_variance_ratio"]) == 23
    compliance = (tmp_path / "out" / "compliance.md").read_text()
    assert compliance.count("## Iteration") == 3
    assert "Iteration 0 (original)" in compliance
    assert "Iteration 1 (final, minimum complexity)" in compliance
    assert "passive flexure candidate" in compliance and "rigid" in compliance
    coupling = (tmp_path / "out" / "coupling.md").read_text()
    assert "original design (iteration 0)" in coupling and "final design (iteration 1)" in coupling
    with pytest.raises(ValueError, match="no solutions for final iteration 1"):
        write_analysis(report, {0: x0}, tmp_path / "bad")


def test_public_api():
    for name in analysis.__all__:
        assert hasattr(analysis, name), name
