"""The paper's 24-DOF four-finger hand (Hammond et al., Sec. III-A, Table I, Figs. 2-3).

Two objects describe a hand:

* :class:`HandDesign` - a pytree of joint-range arrays (radians) for the 24 DOFs. This is what
  the ATR loop changes; every field is a ``jax.Array`` so designs can be vmapped and swept.
* :class:`HandGeometry` - a frozen dataclass of link dimensions (metres). The paper's Fig. 2
  gives no numbers in its text, so atr-jax uses a human-scale hand (see the field docs).

DOF order (fixed; index ``4 * 0 + ...`` in the docs means ``6 * finger + joint``)::

    fingers: left, middle, right, opposing
    joints:  abduction, base_rotation, proximal_flexion, proximal_twist,
             distal_flexion, distal_twist

so ``names[0] == "left/abduction"``, ``names[6] == "middle/abduction"``,
``names[23] == "opposing/distal_twist"``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

FINGERS: tuple[str, ...] = ("left", "middle", "right", "opposing")
JOINTS: tuple[str, ...] = (
    "abduction",
    "base_rotation",
    "proximal_flexion",
    "proximal_twist",
    "distal_flexion",
    "distal_twist",
)
DOF_NAMES: tuple[str, ...] = tuple(f"{f}/{j}" for f in FINGERS for j in JOINTS)
N_DOF = len(DOF_NAMES)  # 24

# Indices of the joint types, useful for masks: e.g. FLEXION = proximal and distal flexion.
ABDUCTION = tuple(6 * f + 0 for f in range(4))
BASE_ROTATION = tuple(6 * f + 1 for f in range(4))
PROXIMAL_FLEXION = tuple(6 * f + 2 for f in range(4))
PROXIMAL_TWIST = tuple(6 * f + 3 for f in range(4))
DISTAL_FLEXION = tuple(6 * f + 4 for f in range(4))
DISTAL_TWIST = tuple(6 * f + 5 for f in range(4))
FLEXION = tuple(sorted(PROXIMAL_FLEXION + DISTAL_FLEXION))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HandDesign:
    """Joint ranges of one hand design, all ``(24,)`` arrays in radians, DOF order as above.

    Attributes:
      lower, upper: joint limits; ``lower == upper`` means the DOF is locked (level 1).
      init: the initial (reference) posture; ``lower <= init <= upper``.
      bound_lower, bound_upper: the limits of the starting design (Table I for the paper hand).
        Demotion re-centres ranges but never leaves these bounds.
      names: DOF names (static metadata, not a leaf).
    """

    lower: jax.Array
    upper: jax.Array
    init: jax.Array
    bound_lower: jax.Array
    bound_upper: jax.Array
    names: tuple[str, ...] = dataclasses.field(default=DOF_NAMES, metadata=dict(static=True))

    @property
    def locked(self) -> jax.Array:
        """``(24,)`` bool: DOFs with zero motion range."""
        return self.upper <= self.lower

    @property
    def motion_range(self) -> jax.Array:
        """``(24,)`` motion range in radians."""
        return self.upper - self.lower

    def replace(self, **changes) -> HandDesign:
        return dataclasses.replace(self, **changes)

    def validate(self) -> HandDesign:
        """Check shapes and values eagerly (outside jit); raise ``ValueError`` naming the field."""
        for field in ("lower", "upper", "init", "bound_lower", "bound_upper"):
            value = np.asarray(getattr(self, field), dtype=np.float64)
            if value.shape != (N_DOF,):
                raise ValueError(f"HandDesign.{field}: expected shape (24,), got {value.shape}")
            bad = ~np.isfinite(value)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"HandDesign.{field}[{i}] ({self.names[i]}): not finite ({value[i]})")
        lo, hi, q0 = (np.asarray(getattr(self, f), np.float64) for f in ("lower", "upper", "init"))
        tol = 1e-6
        for i in range(N_DOF):
            if lo[i] > hi[i] + tol:
                raise ValueError(
                    f"HandDesign.lower[{i}] ({self.names[i]}): {lo[i]} > upper {hi[i]} (inverted limits)"
                )
            if not lo[i] - tol <= q0[i] <= hi[i] + tol:
                raise ValueError(
                    f"HandDesign.init[{i}] ({self.names[i]}): {q0[i]} outside [{lo[i]}, {hi[i]}]"
                )
        if len(self.names) != N_DOF:
            raise ValueError(f"HandDesign.names: expected 24 names, got {len(self.names)}")
        return self


def _deg(x) -> np.ndarray:
    return np.deg2rad(np.asarray(x, dtype=np.float64))


# Table I (degrees): (init, min, max) per finger for abduction; the other joints are shared.
TABLE_I_ABDUCTION_DEG = {
    "left": (-45.0, -180.0, 0.0),
    "middle": (0.0, 0.0, 0.0),
    "right": (45.0, 0.0, 180.0),
    "opposing": (180.0, 135.0, 225.0),
}
TABLE_I_JOINTS_DEG = {
    "base_rotation": (0.0, -45.0, 45.0),
    "proximal_flexion": (30.0, 0.0, 130.0),
    "proximal_twist": (0.0, -45.0, 45.0),
    "distal_flexion": (30.0, 0.0, 140.0),
    "distal_twist": (0.0, -45.0, 45.0),
}


def paper_hand(dtype=jnp.float32) -> HandDesign:
    """The fully actuated 24-DOF hand of Table I (middle-finger abduction locked at 0)."""
    init, lo, hi = [], [], []
    for f in FINGERS:
        for j in JOINTS:
            row = TABLE_I_ABDUCTION_DEG[f] if j == "abduction" else TABLE_I_JOINTS_DEG[j]
            init.append(row[0])
            lo.append(row[1])
            hi.append(row[2])
    lo, hi, init = _deg(lo), _deg(hi), _deg(init)
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return HandDesign(arr(lo), arr(hi), arr(init), arr(lo), arr(hi))


def design_from_arrays(lower, upper, init, bound_lower=None, bound_upper=None) -> HandDesign:
    """Build and validate a design from array-likes (radians)."""
    base = paper_hand()
    d = HandDesign(
        jnp.asarray(lower, jnp.float32),
        jnp.asarray(upper, jnp.float32),
        jnp.asarray(init, jnp.float32),
        jnp.asarray(base.bound_lower if bound_lower is None else bound_lower, jnp.float32),
        jnp.asarray(base.bound_upper if bound_upper is None else bound_upper, jnp.float32),
    )
    return d.validate()


__all__ = [
    "DOF_NAMES",
    "FINGERS",
    "JOINTS",
    "N_DOF",
    "HandDesign",
    "paper_hand",
    "design_from_arrays",
    "math",
]
