"""GraspIt's published rates, printed and plotted beside the measured ones."""

GRASPIT_REFERENCE = {
    "anneal iterations/s (one chain)": 1_000,
    "energy evaluations/s": "5.5-7.6e3",
    "epsilon grasps/s (qhull)": "45-82",
    "125,000-iteration plan": "122 s",
}

GRASPIT = {  # numeric forms of GRASPIT_REFERENCE (ranges as (low, high))
    "energy": (5.5e3, 7.6e3),
    "anneal_one_chain": 1.0e3,
    "qhull": (45.0, 82.0),
    "plan_125k_s": 122.0,
}

__all__ = ["GRASPIT", "GRASPIT_REFERENCE"]
