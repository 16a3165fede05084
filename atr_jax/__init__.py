"""atr-jax: actuation topology reduction of robot hands as vectorised JAX + MuJoCo-MJX kernels.

The public names: a run (:func:`run`, its settings :class:`RunConfig`), a sweep of replicates
(:func:`sweep`, :class:`SweepSpec`, :class:`SweepOptions`), a run folder read back
(:func:`load_run`, :func:`load_grasps`), and the pieces a run is made of: the paper's hand
(:func:`paper_hand`) or a user's (:func:`from_mjcf`), the objects (:func:`load_object`), the
grasp planner (:func:`plan`) and the demotion step (:func:`demote`).
"""

__version__ = "0.1.0"

# the public names load their modules on first use (PEP 562), so that ``import atr_jax`` (and
# the command line, before its device flags and signal handling are set) imports neither
# numpy nor JAX. name -> (module, attribute)
_LAZY = {
    "run": ("atr_jax.runs.driver", "run"),
    "RunConfig": ("atr_jax.atr.config", "RunConfig"),
    "sweep": ("atr_jax.runs.sweep", "run"),
    "SweepSpec": ("atr_jax.runs.sweep", "SweepSpec"),
    "SweepOptions": ("atr_jax.runs.sweep", "SweepOptions"),
    "load_run": ("atr_jax.runs.run_folder", "load_run"),
    "Run": ("atr_jax.runs.run_folder", "Run"),
    "Grasps": ("atr_jax.reports.grasps", "Grasps"),
    "load_grasps": ("atr_jax.reports.grasps", "load_grasps"),
    "HandDesign": ("atr_jax.model.hand", "HandDesign"),
    "paper_hand": ("atr_jax.model.hand", "paper_hand"),
    "HandSpec": ("atr_jax.model.mjcf_hand", "HandSpec"),
    "from_mjcf": ("atr_jax.model.mjcf_hand", "from_mjcf"),
    "load_object": ("atr_jax.model.objects", "load_entry"),
    "PlanSettings": ("atr_jax.planning.planner", "PlanSettings"),
    "plan": ("atr_jax.planning.planner", "plan"),
    "demote": ("atr_jax.atr.demotion", "demote"),
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'atr_jax' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_LAZY])


__all__ = [
    "run",
    "RunConfig",
    "sweep",
    "SweepSpec",
    "SweepOptions",
    "load_run",
    "Run",
    "Grasps",
    "load_grasps",
    "HandDesign",
    "paper_hand",
    "HandSpec",
    "from_mjcf",
    "load_object",
    "PlanSettings",
    "plan",
    "demote",
    "__version__",
]
