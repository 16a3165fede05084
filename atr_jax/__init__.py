"""atr-jax: actuation topology reduction of robot hands as vectorised JAX + MuJoCo-MJX kernels."""

__version__ = "0.1.0"
