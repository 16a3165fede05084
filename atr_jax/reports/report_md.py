"""``report.md`` of an ATR run.

``report.md`` of an ATR run: the run header (with the hand, for an MJCF hand) and
provenance, the paper-vs-this-run table, Table III (this run's and, for the paper hand, the
paper's), the per-iteration metrics, the physics check, the wall time per stage, links to the
figures and hand models, and the config."""

from __future__ import annotations

import json
from pathlib import Path

from atr_jax.reports import paper, table3
from atr_jax.util import provenance
from atr_jax.util.fileio import atomic_write, json_default


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


STAGES = ("plan", "grasp", "rank")  # the per-object ``timings`` keys of an iteration row


def stage_seconds(iteration: dict) -> dict:
    """Wall seconds of one iteration's stages, summed over its objects: ``plan`` (annealing),
    ``grasp`` (autograsp + epsilon), ``rank`` (pruning and ranking), and ``total`` (the whole
    iteration, compilation included where it happened). A value the row does not hold (e.g. a
    report from an older version) is None."""
    objs = iteration.get("objects") or {}
    out = {}
    for k in STAGES:
        vals = [o.get("timings", {}).get(k) for o in objs.values() if isinstance(o, dict)]
        out[k] = float(sum(vals)) if vals and all(v is not None for v in vals) else None
    out["total"] = None if iteration.get("seconds") is None else float(iteration["seconds"])
    return out


def stage_seconds_markdown(report) -> str:
    """The wall time per stage and iteration as a markdown table (one row per design)."""
    # a device column only where a row recorded it (a resumed run may have changed machines),
    # a draws column where a row recorded the planner's neighbours per iteration
    dev = any(it.get("device") for it in report["iterations"])
    drw = any(it.get("draws_per_iteration") for it in report["iterations"])
    lines = [
        "| iteration | planning | autograsp + epsilon | ranking | whole iteration |"
        + (" draws / iteration (mean, max) |" if drw else "")
        + (" device |" if dev else ""),
        "|---|---:|---:|---:|---:|" + ("---:|" if drw else "") + ("---|" if dev else ""),
    ]
    cols = (*STAGES, "total")
    sums = dict.fromkeys(cols, 0.0)
    for r, it in zip(table3.rows(report), report["iterations"], strict=True):
        st = stage_seconds(it)
        for k in cols:
            sums[k] = None if sums[k] is None or st[k] is None else sums[k] + st[k]
        where = f" {it.get('device') or 'not recorded'} |" if dev else ""
        d = it.get("draws_per_iteration")
        draws = ""
        if drw:
            draws = f" {float(d['mean']):.2f}, {float(d['max']):.2f} |" if d else " not recorded |"
        lines.append(
            f"| {r.label} | " + " | ".join(_fmt(st[k], ".2f") for k in cols) + " |" + draws + where
        )
    lines.append(
        "| all | "
        + " | ".join(_fmt(sums[k], ".2f") for k in cols)
        + " |"
        + (" |" if drw else "")
        + (" |" if dev else "")
    )
    return "\n".join(lines) + "\n"


def hold_markdown(report) -> str:
    """The hold-check section of report.md ("" when no row has a ``"hold"`` entry): hold
    fractions of the kept grasps per design (overall and per object) and the agreement of
    ``epsilon > 0`` with holding over every simulated grasp."""
    rows = [(r, it) for r, it in zip(table3.rows(report), report["iterations"], strict=True)]
    rows = [(r, it) for r, it in rows if it.get("hold") is not None]
    if not rows:
        return ""
    entries = report.get("config", {}).get("objects", [])  # names and mesh-object tables
    names = [o if isinstance(o, str) else o["name"] for o in entries] or sorted(
        {n for _, it in rows for n in it["hold"]["objects"]}
    )
    lines = [
        "| iteration | kept | hold % | " + " | ".join(names) + " | check (s) |",
        "|---|---|---|" + "---|" * len(names) + "---|",
    ]
    table = {"fc_holds": 0, "fc_fails": 0, "no_fc_holds": 0, "no_fc_fails": 0}
    for r, it in rows:
        h = it["hold"]
        cells = []
        for n in names:
            o = h["objects"].get(n)
            cells.append("-" if o is None else f"{o['n_hold']}/{o['n_kept']}")
        frac = h["hold_fraction"]
        lines.append(
            f"| {r.label} | {h['n_kept']} | {_fmt(None if frac is None else 100 * frac, '.1f')} "
            f"| {' | '.join(cells)} | {_fmt(h.get('seconds'), '.1f')} |"
        )
        for k in table:
            table[k] += int(h["epsilon_vs_hold"][k])
    n = sum(table.values())
    agree = table["fc_holds"] + table["no_fc_fails"]
    from atr_jax.atr.config import flat_dict

    cfg = flat_dict(report.get("config", {}))  # a run's "hold" table (older: hold_* keys)
    backends = sorted({str(it["hold"].get("backend", "mjx")) for _, it in rows})
    return f"""## Physics check: does the grasp hold?

Each kept grasp simulated with the design's hand (position actuators squeezing) and the
object as a free body, gravity along +-x, +-y, +-z of the palm frame; it holds when the object
moves < {100 * float(cfg.get("hold.max_displacement", 0.02)):g} cm and turns
< {float(cfg.get("hold.max_rotation_deg", 30.0)):g} deg in all six (atr_jax/grasp/hold.py;
simulator: {", ".join("MuJoCo C" if b == "c" else "MJX" for b in backends)}).

{chr(10).join(lines)}

Epsilon > 0 vs holding, every simulated grasp of every design (kept grasps plus as many
planned grasps without force closure): agreement {_fmt(100 * agree / n if n else None, ".1f")} %
of {n}.

| | holds | does not hold |
|---|---|---|
| epsilon > 0 | {table["fc_holds"]} | {table["fc_fails"]} |
| epsilon <= 0 | {table["no_fc_holds"]} | {table["no_fc_fails"]} |

"""


def metrics_markdown(report) -> str:
    """The per-iteration metrics as a markdown table (one row per design). Planning time is
    given as survival data (:mod:`atr_jax.planning.survival`): the share of chains that reach the
    energy threshold, the Kaplan-Meier median and restricted mean of the legal iterations to
    it over all chains, the median among those that reach it, and the neighbours drawn per
    legal iteration; the mean with unreached chains counted at the budget is labelled as
    censored."""
    from atr_jax.planning import survival

    metrics = [
        "| iteration | active DOFs | aggregate range (rad) | mean energy | quality % "
        "| reached % | median steps, all (KM) | median steps, reached | restricted mean steps "
        "| draws per legal iteration | mean steps (censored) | planning wall time (s) "
        "| legal / all iterations | planned | force closure |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r, it in zip(table3.rows(report), report["iterations"], strict=True):
        b = it.get("budget")
        legal = (
            f"{float(b['mean_legal_iterations']):.0f} / {float(b['mean_iterations']):.0f}"
            if b
            else "-"
        )
        reached = it.get("reached_threshold_fraction")
        surv = it.get("survival") or {}
        km = survival.median_steps_all(it)
        km_cell = _fmt(km, ".0f") if km is not None or not surv else "> budget (under half reach)"
        metrics.append(
            f"| {r.label} | {it['active_dofs']} | {float(it['aggregate_range_rad']):.2f} "
            f"| {float(it['mean_energy']):.3f} | {100 * float(it['quality_fraction']):.1f} "
            f"| {_fmt(None if reached is None else 100 * float(reached), '.1f')} "
            f"| {km_cell} | {_fmt(survival.median_steps_reached(it), '.0f')} "
            f"| {_fmt(surv.get('restricted_mean_steps'), '.0f')} "
            f"| {_fmt(survival.draws_per_legal_iteration(it), '.2f')} "
            f"| {_fmt(it.get('mean_steps_to_threshold'), '.0f')} "
            f"| {float(it['planning_seconds']):.1f} | {legal} | {it['n_planned']} "
            f"| {it['n_force_closure']} |"
        )
    machines = {it.get("machine") for it in report["iterations"]}
    if len(machines) > 1:
        metrics.append(
            "\nThe rows were planned on different machines ("
            + "; ".join(sorted(str(m) if m else "not recorded" for m in machines))
            + "): compare their seconds only between rows of one machine."
        )
    return "\n".join(metrics)


def threshold_markdown(report) -> str:
    """The header line of a run whose energy threshold was a quantile ("" for a number)."""
    t = report.get("energy_threshold")
    if not isinstance(t, dict) or not isinstance(t.get("setting"), str):
        return ""
    value = "not resolved yet" if t.get("value") is None else f"{float(t['value']):.4g}"
    return (
        f"- energy threshold: {t['setting']} of the original design's planned energies = {value}\n"
    )


POSTURE_NAMES = {
    "dof": "one variable per joint angle, GraspIt's POSE_DOF",
    "graspit_eigen": "identity eigengrasps, GraspIt's POSE_EIGEN",
}


def posture_markdown(report) -> str:
    """The run header's posture line: the planner's posture space (a config without one is
    "dof") and, per design, the chains that never found a legal state (where recorded)."""
    posture = (report.get("config") or {}).get("posture", "dof")
    line = f"- posture space: {posture} ({POSTURE_NAMES.get(posture, 'unknown')})"
    counts = [it.get("n_no_legal_state") for it in report.get("iterations", [])]
    if counts and all(c is not None for c in counts):
        line += "; chains that never found a legal state, per design: " + ", ".join(
            str(int(c)) for c in counts
        )
    return line + "\n"


SEARCH_NAMES = {
    "anneal": "GraspIt's simulated annealing",
    "anneal+refine": "annealing, then Adam steps on the contact energy",
    "refine": "multi-start Adam descents from random legal states",
}


def search_markdown(report) -> str:
    """The run header's search line ("" for annealing, the default, so such a report.md is as
    before): the planner's search and its gradient steps."""
    cfg = report.get("config") or {}
    search = cfg.get("search", "anneal")
    if search == "anneal":
        return ""
    return (
        f"- search: {search} ({SEARCH_NAMES.get(search, 'unknown')}; "
        f"{cfg.get('refine_steps')} steps per descent, learning rate "
        f"{cfg.get('refine_learning_rate')})\n"
    )


def no_grasp_markdown(report) -> str:
    """The objects with no kept grasp in the minimum-complexity design, in words ("" when
    every object has one): a design's utility and Fig. 7 then say nothing about them."""
    its = report.get("iterations") or []
    final = report.get("minimum_complexity_iteration")
    if final is None or not its:
        return ""
    objs = its[final].get("objects") or {}
    missing = [n for n, o in objs.items() if not o.get("n_kept")]
    if not missing:
        return ""
    lines = []
    for name in missing:
        ever = [
            i for i, it in enumerate(its) if (it.get("objects") or {}).get(name, {}).get("n_kept")
        ]
        o = objs[name]
        where = (
            f"it had kept grasps in design(s) {', '.join(map(str, ever))} only"
            if ever
            else "no design of the run got one"
        )
        lines.append(
            f"- **{name}: no kept grasp** in the minimum-complexity design (iteration {final}: "
            f"{o.get('n_force_closure', 0)} force-closure grasps); {where}. The hand's "
            "utility and Fig. 7 say nothing about this object."
        )
    return "\n## Objects with no kept grasp\n\n" + "\n".join(lines) + "\n"


def hand_markdown(report) -> str:
    """The run header's hand line ("" for the paper hand, so its report.md is as before):
    the hand's name, DOF count and MJCF file."""
    if table3.layout(report).is_paper:
        return ""
    h = report.get("hand") or {}
    n = len(table3.dof_names(report))
    where = f", `{h['mjcf']}`" if h.get("mjcf") else ""
    return f"- hand: {h.get('name') or 'MJCF hand'} ({n} DOFs{where})\n"


def self_collision_markdown(report) -> str:
    """The hand's self-collision matrix (an MJCF hand; "" for the paper hand): the pairs left
    out of the legality test and why, and the count of tested ones; the full matrix is
    ``self_collision.csv``."""
    m = _matrix(report)
    if not m:
        return ""
    pairs = m["pairs"]
    tested = [p for p in pairs if p["tested"]]
    lines = [
        "## Self-collision matrix",
        "",
        f"{len(tested)} of {len(pairs)} body pairs tested for self-collision; "
        f"{m['n_legal']} of {m['n_samples']} random postures (seed {m['seed']}) are free of "
        "tested contacts. Full matrix: [self_collision.csv](self_collision.csv).",
        "",
        "| body pair | in contact (random postures) | tested | why not |",
        "|---|---|---|---|",
    ]
    rows = [p for p in pairs if p["reason"] not in ("", "one rigid body", "parent and child")]
    if not rows:  # the ordinary cases only: tested, or filtered by MuJoCo's kinematic rules
        return (
            "\n".join(lines[:4])
            + "\nNo pair is left out beyond one rigid body and parent and child.\n\n"
        )
    for p in rows:
        frac = "-" if p["fraction"] is None else f"{p['fraction']:.0%}"
        lines.append(
            f"| {p['bodies'][0]} / {p['bodies'][1]} | {frac} | "
            f"{'yes' if p['tested'] else 'no'} | {p['reason']} |"
        )
    return "\n".join(lines) + "\n\n"


def self_collision_csv(report) -> str:
    """The self-collision matrix as CSV text ("" without one): ``body1, body2, contact,
    fraction, at_init, tested, reason``."""
    pairs = (_matrix(report) or {}).get("pairs")
    if not pairs:
        return ""
    return "".join(
        ["body1,body2,contact,fraction,at_init,tested,reason\n"]
        + [
            ",".join(
                [
                    *p["bodies"],
                    p["contact"],
                    "" if p["fraction"] is None else f"{p['fraction']:.6g}",
                ]
                + [str(int(p["at_init"])), str(int(p["tested"])), p["reason"]]
            )
            + "\n"
            for p in pairs
        ]
    )


def _matrix(report) -> dict | None:
    """The report's self-collision matrix (an MJCF hand's), or ``None``."""
    return (report.get("hand") or {}).get("self_collision")


def _paper_table3(report) -> str:
    """The paper's Table III section (the paper hand only: another hand's DOFs differ)."""
    if not table3.layout(report).is_paper:
        return ""
    return f"## Table III - paper\n\n{paper.table3_markdown()}\n"


def write(report, out_dir) -> Path:
    """Write ``report.md``: run header, paper-vs-this-run table, Table III (this run and the
    paper's), per-iteration metrics, figure links and the config."""
    rows = table3.rows(report)
    config = json.dumps(report["config"], indent=2, default=json_default)
    setup = (
        ""
        if report.get("setup_seconds") is None
        else f"\n- set-up: {float(report['setup_seconds']):.1f} s (scenes, distance grids, "
        "compiling the programs; before the first iteration of each call)"
    )
    prov = report.get("provenance")
    prov_md = provenance.markdown(prov) if prov else "- provenance: not recorded\n"
    text = f"""# ATR run report

- device: {report["device"]}
- jax: {report["jax_version"]}
{hand_markdown(report)}{posture_markdown(report)}{search_markdown(report)}- total time: {float(report["seconds_total"]):.1f} s (the iterations){setup}
- stopped because: {report["stopped_because"]}
{threshold_markdown(report)}{prov_md}{no_grasp_markdown(report)}
## Paper (Hammond et al., Sec. V) vs this run

Changes compare the Original design with the minimum-complexity design.

{paper.comparison_markdown(report)}
## Table III - this run

{table3.markdown(report)}
{_paper_table3(report)}## Per-iteration metrics

Planning time as the paper measures it: the legal iterations until a chain's best energy
first fell below the threshold (the budget where it never did), at the object's measured
seconds per iteration, summed over the objects. The wall time is that of the whole budget.
GraspIt's budget counts legal iterations only; "legal / all iterations" and "draws per chain"
are means over the chains.

{metrics_markdown(report)}

{hold_markdown(report)}## Wall time per stage (s)

Summed over the objects; the whole iteration also holds what is not a stage (the demotion
step, the checkpoint). The planning and autograsp programs compile in the set-up above (the
memory check); the small ones (ranking, demotion) in the first iteration of each call.

{stage_seconds_markdown(report)}
## Figures

- [Fig. 8: planning time and aggregate motion range](fig8_planning.png)
- [Fig. 9: contact energy and quality-solution share](fig9_energy_quality.png)
- [Table III heat-map](table3_heatmap.png)

![Fig. 8](fig8_planning.png)
![Fig. 9](fig9_energy_quality.png)
![Table III](table3_heatmap.png)

{self_collision_markdown(report)}## Hand models

{", ".join(f"[hand_iter{r.index:02d}.xml](hand_iter{r.index:02d}.xml)" for r in rows)}

## Config

```json
{config}
```
"""
    return atomic_write(Path(out_dir) / "report.md", text)


__all__ = [
    "STAGES",
    "hand_markdown",
    "self_collision_csv",
    "self_collision_markdown",
    "hold_markdown",
    "metrics_markdown",
    "no_grasp_markdown",
    "posture_markdown",
    "search_markdown",
    "stage_seconds",
    "stage_seconds_markdown",
    "write",
]
