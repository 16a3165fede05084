"""The paper's published numbers and the comparison of a run with them.

The paper's published numbers (Hammond et al., Sec. V, Table III, Figs. 8-9) and this run's
counterparts: :data:`PAPER`, :func:`summary` (Original vs minimum-complexity design) and the
paper-vs-this-run table of ``report.md``."""

from __future__ import annotations

import math
from types import MappingProxyType

from atr_jax.model import hand
from atr_jax.reports import table3

_PAPER_TABLE3 = (
    ("Original", "444444 144444 444444 444444"),
    ("1", "424444 124444 424444 424444"),
    ("2", "424441 124441 424441 424441"),
    ("3", "423441 124441 423441 423441"),
    ("4", "423431 123431 423441 423441"),
    ("5", "422431 123421 423441 423441"),
    ("6*", "421431 123421 422431 423431"),
    ("7", "421421 123421 422421 422331"),
    ("Final", "421421 123421 422421 422331"),
)

PAPER = MappingProxyType(
    {
        "iterations_run": 7,  # "The ATR algorithm ran for seven iterations"
        "min_complexity_iteration": 6,  # "The sixth design iteration yielded the minimum..."
        "dofs_removed": 5,  # "five fewer DOFs than the original hand"
        "active_dofs_original": 23,  # Table III: middle abduction is locked from the start
        "active_dofs_min_complexity": 18,
        "aggregate_range_original_rad": 44.87,
        "aggregate_range_min_complexity_rad": 19.39,
        "energy_change_rel": 0.11,  # "Contact energy increased by 11%"
        # "the percentage of solutions with sufficiently low contact energy dropped by 12%":
        # the paper does not say whether relative or in percentage points.
        "quality_change_pct": -12.0,
        "planning_time_change_rel": -0.82,  # "decreased by 82% after ATR"
        "energy_threshold": 15.0,  # Sec. IV-D
        "min_fraction": 0.6,
        "elimination_iterations": (2, 6),  # Figs. 8-9: vertical lines
        # Table III as (row label, 24 levels); the bold (demoted) marks are lost in the text.
        "table3": tuple(
            (label, tuple(int(c) for c in cells.replace(" ", ""))) for label, cells in _PAPER_TABLE3
        ),
    }
)


def table3_markdown() -> str:
    """The paper's Table III; bold marks cells whose level changed from the row above (the
    paper's own bold marks are lost in its text; demotions that kept the level are invisible)."""
    rows = PAPER["table3"]
    bold = [(False,) * hand.N_DOF] + [
        tuple(a != b for a, b in zip(p[1], c[1], strict=True))
        for p, c in zip(rows[:-1], rows[1:], strict=True)
    ]
    return f"{table3.markdown_table(rows, bold)}\n\n**Bold** = level changed from the row above.\n"


def run_threshold(report) -> float:
    """The energy threshold a report's rows were judged by: the resolved value of
    ``report["energy_threshold"]`` (a ``"quantile:Q"`` setting), else the config's number
    (the paper's 15.0 when the config has none)."""
    t = report.get("energy_threshold")
    if isinstance(t, dict) and t.get("value") is not None:
        return float(t["value"])
    v = report.get("config", {}).get("energy_threshold", PAPER["energy_threshold"])
    return float(v) if not isinstance(v, str) else float("nan")


def _rel(new: float, old: float) -> float | None:
    if old == 0 or not (math.isfinite(old) and math.isfinite(new)):
        return None
    return (new - old) / old


def summary(report) -> dict:
    """This run's counterparts of the :data:`PAPER` numbers.

    Every change compares two rows: the Original design (``iterations[0]``) and the
    minimum-complexity design (``iterations[minimum_complexity_iteration]``), like the paper's
    Sec. V ("after ATR"). Relative changes are fractions (``-0.82`` = -82 %) and ``None`` where
    the Original value is 0 or a value is not finite. ``iterations_run`` counts the designs
    after the Original (the paper's "seven iterations" are rows 1..7 of Table III).
    """
    its = report["iterations"]
    m = int(report["minimum_complexity_iteration"])
    o, r = its[0], its[m]
    f = lambda it, key: float(it[key])  # noqa: E731
    q0, q1 = f(o, "quality_fraction"), f(r, "quality_fraction")
    to_thr = all(it.get("planning_seconds_to_threshold") is not None for it in (o, r))
    plan_key = "planning_seconds_to_threshold" if to_thr else "planning_seconds"
    return {
        "iterations_run": len(its) - 1,
        "min_complexity_iteration": m,
        "active_dofs_original": int(o["active_dofs"]),
        "active_dofs_min_complexity": int(r["active_dofs"]),
        "dofs_removed": int(o["active_dofs"]) - int(r["active_dofs"]),
        "aggregate_range_original_rad": f(o, "aggregate_range_rad"),
        "aggregate_range_min_complexity_rad": f(r, "aggregate_range_rad"),
        "aggregate_range_change_rel": _rel(
            f(r, "aggregate_range_rad"), f(o, "aggregate_range_rad")
        ),
        "mean_energy_original": f(o, "mean_energy"),
        "mean_energy_min_complexity": f(r, "mean_energy"),
        "energy_change_rel": _rel(f(r, "mean_energy"), f(o, "mean_energy")),
        "quality_fraction_original": q0,
        "quality_fraction_min_complexity": q1,
        "quality_change_pp": 100.0 * (q1 - q0),
        "quality_change_rel": _rel(q1, q0),
        # the paper's planning time (to a satisfactory preshape) where both rows have it,
        # else the wall time of the fixed budget (older reports); both are reported
        "planning_time_measure": "to threshold" if to_thr else "wall time",
        "planning_seconds_original": f(o, plan_key),
        "planning_seconds_min_complexity": f(r, plan_key),
        "planning_time_change_rel": _rel(f(r, plan_key), f(o, plan_key)),
        "planning_wall_seconds_original": f(o, "planning_seconds"),
        "planning_wall_seconds_min_complexity": f(r, "planning_seconds"),
        "planning_wall_time_change_rel": _rel(f(r, "planning_seconds"), f(o, "planning_seconds")),
        "elimination_iterations": table3.elimination_iterations(report),
        # planning time as survival data (atr_jax.planning.survival): the medians and draws per legal
        # iteration are what the comparison uses; the censored mean stays for reference
        **_survival_summary(o, r),
        "censored_mean_steps_change_rel": _rel_or_none(
            r.get("mean_steps_to_threshold"), o.get("mean_steps_to_threshold")
        ),
        "same_machine": _same_machine(o, r),
    }


def _rel_or_none(new, old) -> float | None:
    return None if new is None or old is None else _rel(float(new), float(old))


def _survival_summary(o: dict, r: dict) -> dict:
    """The survival statistics of the Original row ``o`` and the minimum-complexity row ``r``
    and their relative changes."""
    from atr_jax.planning import survival

    out = {}
    for key, fn in (
        ("median_steps", survival.median_steps_all),
        ("median_steps_reached", survival.median_steps_reached),
        ("draws_per_legal_iteration", survival.draws_per_legal_iteration),
    ):
        a, b = fn(o), fn(r)
        out[f"{key}_original"], out[f"{key}_min_complexity"] = a, b
        out[f"{key}_change_rel"] = _rel_or_none(b, a)
    for k, row in (("original", o), ("min_complexity", r)):
        v = row.get("reached_threshold_fraction")
        out[f"reached_share_{k}"] = None if v is None else float(v)
    return out


def _same_machine(o: dict, r: dict) -> bool | None:
    """Whether two rows were planned on the same machine (None: not recorded for both)."""
    a, b = o.get("machine"), r.get("machine")
    return None if a is None or b is None else a == b


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100.0 * x:+.1f} %"


def _change_cell(s: dict, key: str, fmt: str) -> str:
    a, b = s[f"{key}_original"], s[f"{key}_min_complexity"]
    if a is None or b is None:
        return "not recorded" if a is None and b is None else f"{_num(a, fmt)} -> {_num(b, fmt)}"
    return f"{a:{fmt}} -> {b:{fmt}} ({_pct(s[f'{key}_change_rel'])})"


def _num(x, fmt: str) -> str:
    return "n/a" if x is None else f"{x:{fmt}}"


def _median_cell(s: dict, key: str) -> str:
    a, b = s[f"{key}_original"], s[f"{key}_min_complexity"]
    if key == "median_steps" and (a is None or b is None):
        shares = (s["reached_share_original"], s["reached_share_min_complexity"])
        if any(v is not None and v < 0.5 for v in shares):
            return "n/a (under half of the chains reach the threshold)"
    return _change_cell(s, key, ".0f")


def _share_cell(s: dict) -> str:
    a, b = s["reached_share_original"], s["reached_share_min_complexity"]
    if a is None or b is None:
        return "not recorded"
    return f"{100 * a:.1f} % -> {100 * b:.1f} %"


def _machine_note(s: dict) -> str:
    if s["same_machine"] is None:
        return " (machines not recorded per row: compare seconds only from one machine)"
    return "" if s["same_machine"] else " (NOT comparable: the rows ran on different machines)"


def comparison_markdown(report) -> str:
    """The paper-vs-this-run table (Original vs minimum-complexity design, see :func:`summary`)."""
    s, p = summary(report), PAPER
    rows = [
        ("iterations run (after Original)", p["iterations_run"], s["iterations_run"]),
        (
            "minimum-complexity iteration",
            p["min_complexity_iteration"],
            s["min_complexity_iteration"],
        ),
        (
            "active DOFs, Original -> min. complexity",
            f"{p['active_dofs_original']} -> {p['active_dofs_min_complexity']}",
            f"{s['active_dofs_original']} -> {s['active_dofs_min_complexity']}",
        ),
        ("DOFs removed", p["dofs_removed"], s["dofs_removed"]),
        (
            "aggregate motion range (rad)",
            f"{p['aggregate_range_original_rad']:.2f} -> "
            f"{p['aggregate_range_min_complexity_rad']:.2f}",
            f"{s['aggregate_range_original_rad']:.2f} -> "
            f"{s['aggregate_range_min_complexity_rad']:.2f}",
        ),
        ("mean contact energy change", _pct(p["energy_change_rel"]), _pct(s["energy_change_rel"])),
        (
            "quality-solution share change",
            f"{p['quality_change_pct']:+.0f} % (relative or points: not stated)",
            f"{s['quality_change_pp']:+.1f} pp ({_pct(s['quality_change_rel'])} relative)",
        ),
        (
            "planning: median legal iterations to the threshold, all chains (Kaplan-Meier)",
            _pct(p["planning_time_change_rel"]) + " (planning time)",
            _median_cell(s, "median_steps"),
        ),
        (
            "planning: median legal iterations to the threshold, chains that reach it",
            "-",
            _median_cell(s, "median_steps_reached"),
        ),
        (
            "planning: neighbours drawn per legal iteration",
            "-",
            _change_cell(s, "draws_per_legal_iteration", ".2f"),
        ),
        (
            "chains that reach the threshold",
            "-",
            _share_cell(s),
        ),
        (
            "planning: mean steps to threshold, unreached chains at the budget (censored)",
            "-",
            _pct(s["censored_mean_steps_change_rel"]),
        ),
        (
            "planning wall time change (the fixed budget)" + _machine_note(s),
            "not reported",
            _pct(s["planning_wall_time_change_rel"]),
        ),
        (
            "DOF eliminated at iterations",
            ", ".join(map(str, p["elimination_iterations"])),
            ", ".join(map(str, s["elimination_iterations"])) or "none",
        ),
    ]
    lines = ["| quantity | paper | this run |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines) + "\n"


__all__ = ["PAPER", "comparison_markdown", "summary", "table3_markdown"]
