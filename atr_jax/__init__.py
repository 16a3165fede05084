"""atr-jax: actuation topology reduction of robot hands as vectorised JAX + MuJoCo-MJX kernels."""

__version__ = "0.1.0"

# the public names load their modules on first use (PEP 562), so that ``import atr_jax`` (and
# the command line, before its device flags and signal handling are set) imports neither
# numpy nor JAX
_LAZY = {"Grasps": "atr_jax.grasps", "load_grasps": "atr_jax.grasps"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'atr_jax' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_LAZY])


__all__ = ["Grasps", "load_grasps", "__version__"]
