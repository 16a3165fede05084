"""Plain-text and markdown tables of benchmark rows."""

from __future__ import annotations

import math

from atr_jax.bench.graspit import GRASPIT


def format_table(rows) -> str:
    """A plain-text table of benchmark rows."""
    cols = [
        "name",
        "kernel",
        "batch",
        "evals_per_s",
        "iterations_per_s",
        "grasps_per_s",
        "compile_s",
        "legal_mismatches",
        "max_rel_energy_diff",
        "median_best_energy",
        "device",
        "error",
    ]
    cols = [c for c in cols if any(c in r for r in rows)]

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    table = [cols] + [[fmt(r.get(c, "")) for c in cols] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(cols))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)) for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _fmt(v, kind="g") -> str:
    if v is None or v == "":
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int) and kind != "e":
        return f"{v:,}"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        if kind == "s":
            return f"{v:.3g}" if v < 100 else f"{v:.0f}"
        if kind == "x":
            return f"{v:.3g}x"
        if kind == "%":
            return f"{100 * v:.0f} %"
        return f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 or v == 0 else f"{v:.2e}"
    return str(v)


def _md_table(rows: list[dict], cols) -> str:
    """``cols``: (key or callable, header, format kind). An ``error`` column appears if needed."""
    cols = list(cols)
    if any("error" in r for r in rows):
        cols.append(("error", "error", "str"))
    head = "| " + " | ".join(h for _, h, _ in cols) + " |"
    sep = "|" + "|".join("---" if k == "str" else "---:" for _, _, k in cols) + "|"
    lines = [head, sep]
    for r in rows:
        cells = []
        for key, _, kind in cols:
            v = key(r) if callable(key) else r.get(key)
            cells.append(_fmt(v, kind).replace("|", "/"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _ratio(rate, ref):
    if rate is None or not isinstance(rate, int | float):
        return None
    mid = sum(ref) / 2 if isinstance(ref, tuple) else ref
    return rate / mid


def _vs(rate_key: str, ref_key: str):
    return (lambda r: _ratio(r.get(rate_key), GRASPIT[ref_key]), "vs GraspIt", "x")


def _const(text: str, header: str):
    return (lambda r: text, header, "str")


def _device_intro(results, rows) -> str:
    notes = sorted({r["note"] for r in rows if r.get("note")})
    sub = " Subprocess with forced host devices." if any(r.get("subprocess") for r in rows) else ""
    return "efficiency = rate(d) / (d rate(1))." + sub + "".join(f" **Note:** {n}." for n in notes)


# (section, title, intro(results, rows) or None, columns) of :func:`format_suite_markdown`.
_SUITE_TABLES = (
    (
        "energy",
        "## Contact energy + legality (evaluations/s)",
        None,
        [
            ("kernel", "kernel", "str"),
            ("batch", "batch", "g"),
            ("evals_per_s", "evals/s", "g"),
            ("seconds", "s per call", "g"),
            ("compile_s", "compile s", "s"),
            _const("5.5-7.6e3", "GraspIt evals/s"),
            _vs("evals_per_s", "energy"),
        ],
    ),
    (
        "anneal",
        '## Annealing (GraspIt schedule, `init="random_legal"`)',
        None,
        [
            ("kernel", "kernel", "str"),
            ("batch", "chains", "g"),
            ("steps", "steps", "g"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("legal_rate", "legal rate", "g"),
            ("seconds", "s", "s"),
            ("compile_s", "compile s", "s"),
            (
                lambda r: 125_000 * r["seconds"] / r["steps"] if "seconds" in r else None,
                "125k-iteration plan, all chains (s)",
                "s",
            ),
            _const("1,000 (one chain); 122 s", "GraspIt"),
            _vs("iterations_per_s", "anneal_one_chain"),
        ],
    ),
    (
        "autograsp",
        "## Autograsp + epsilon (grasps/s, planned preshapes)",
        None,
        [
            ("batch", "batch", "g"),
            ("grasps_per_s", "grasps/s", "g"),
            ("seconds", "s per call", "g"),
            ("compile_s", "compile s", "s"),
            _const("45-82 (epsilon alone)", "GraspIt grasps/s"),
        ],
    ),
    (
        "quality",
        "## Epsilon quality (grasps/s) against scipy qhull, same wrench sets",
        None,
        [
            ("name", "method", "str"),
            ("batch", "batch", "g"),
            ("k", "wrenches", "g"),
            ("grasps_per_s", "grasps/s", "g"),
            ("compile_s", "compile s", "s"),
            ("max_rel_err_inside", "max rel. error vs qhull", "e"),
            _const("45-82", "GraspIt (qhull) grasps/s"),
            _vs("grasps_per_s", "qhull"),
        ],
    ),
    (
        "atr_iteration",
        "## One ATR iteration (original design: plan, autograsp, epsilon, rank)",
        lambda results, rows: (
            "Warm timings (the second of two `atr.run` calls); `compile s` = first call - warm "
            "call (compilation and the scenes' first set-up)."
        ),
        [
            ("objects", "objects", "g"),
            ("chains", "chains/object", "g"),
            ("steps", "iterations/chain", "g"),
            ("seconds", "iteration s", "s"),
            ("plan_s", "plan s", "s"),
            ("grasp_s", "grasp s", "s"),
            ("rank_s", "rank s", "s"),
            ("compile_s", "compile s", "s"),
            ("first_wall_s", "first call wall s", "s"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("quality_fraction", "quality fraction", "g"),
            ("graspit_planning_s_est", "GraspIt planning s (1,000 it/s)", "s"),
        ],
    ),
    (
        "chain_scaling",
        lambda results: (
            '## Annealing against the chain count (`init="default"`, chunked above '
            f"{results['size'].get('chain_chunk')} chains)"
        ),
        lambda results, rows: (
            "`s per turn` = seconds / (chunks x iterations): an iteration is >= 1 loop turn "
            "(async tries), so this bounds one turn's time from above."
        ),
        [
            ("chains", "chains", "g"),
            ("steps", "steps", "g"),
            ("n_chunks", "chunks", "g"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("seconds_per_turn", "s per turn", "g"),
            ("seconds", "s", "s"),
            ("compile_s", "compile s", "s"),
            ("legal_rate", "legal rate", "g"),
            _const("1,000 (one chain)", "GraspIt"),
            _vs("iterations_per_s", "anneal_one_chain"),
        ],
    ),
    (
        "device_scaling",
        "## Annealing against the device count (same problem, `parallel.chain_mesh`)",
        _device_intro,
        [
            ("devices", "devices", "g"),
            ("chains", "chains", "g"),
            ("steps", "steps", "g"),
            ("iterations_per_s", "chain-iterations/s", "g"),
            ("speedup", "speedup", "x"),
            ("efficiency", "efficiency", "%"),
            ("seconds_per_turn", "s per turn", "g"),
            ("compile_s", "compile s", "s"),
        ],
    ),
)


def format_suite_markdown(results: dict) -> str:
    """The suite's tables (one per section, GraspIt's numbers beside the measured ones)."""
    m, sec = results["machine"], results["sections"]
    ver = m.get("versions", {})
    load = m.get("load_average") or []
    load_end = m.get("load_average_end") or []
    commit = m.get("git_commit") or "unknown"
    if m.get("git_dirty"):
        commit += " (+ uncommitted changes)"
    out = [
        f"# atr-jax benchmark suite: size `{results['suite']}`",
        "",
        f"* date: {m.get('date')}, commit {commit}",
        f"* device: {m.get('platform')}:{m.get('device_kind')} x{m.get('device_count')}"
        + (f" ({m['device_memory_gib']:.0f} GiB)" if m.get("device_memory_gib") else ""),
        f"* host: {m.get('cpu_model')}, {m.get('cpu_count')} cores"
        + (f", {m['host_memory_gib']:.0f} GiB" if m.get("host_memory_gib") else "")
        + (f"; load average {load[0]:.2f} at start" if load else "")
        + (f", {load_end[0]:.2f} at end" if load_end else ""),
        f"* jax {ver.get('jax')}, jaxlib {ver.get('jaxlib')}, mujoco {ver.get('mujoco')}, "
        f"mujoco-mjx {ver.get('mujoco-mjx')}, python {ver.get('python')}",
        f"* object: {results.get('object')}; wall time {results.get('wall_s', 0):.0f} s; "
        "compile time is measured apart from execution everywhere",
        "",
    ]
    for key, title, intro, cols in _SUITE_TABLES:
        if key in sec:
            rows = sec[key]
            text = intro(results, rows) if intro else None
            out += [title(results) if callable(title) else title, ""]
            out += [text, ""] if text else []
            out += [_md_table(rows, cols), ""]
    st = results.get("stage_seconds", {})
    if st:
        out += [
            "## Stage wall times (s, including compilation)",
            "",
            "| " + " | ".join(st) + " | total |",
            "|" + "---:|" * (len(st) + 1),
            "| " + " | ".join(f"{v:.1f}" for v in st.values()) + f" | {results['wall_s']:.1f} |",
            "",
        ]
    return "\n".join(out)
