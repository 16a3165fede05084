"""atr-jax: actuation topology reduction of robot hands as vectorised JAX + MuJoCo-MJX kernels."""

from atr_jax.grasps import Grasps, load_grasps

__version__ = "0.1.0"

__all__ = ["Grasps", "load_grasps", "__version__"]
