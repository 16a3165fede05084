"""Write the paper hand as MJCF with three base-rotation axes, for the base-rotation question.

The paper measures base rotations "with respect to radial lines drawn from the palm center"
(Sec. III). atr-jax's built-in hand turns each finger's base about the palm normal at its base
on the palm rim (angle 0 = radial), the reading ``normal`` here. Two other readings of where the
axis points, at the same place:

* ``radial``: about the radial line itself (the finger rolls about its own direction at the
  base, a pronation);
* ``tangential``: about the rim's tangent (a second flexion at the base, tilting the finger
  out of the palm plane).

Each file is the Original design of Table I (the built-in hand's MJCF, :mod:`atr_jax.reports.mjcf`)
with only the four ``*/base_rotation`` joint axes changed and its geoms made to collide with
each other (the built-in hand tests self-collision itself; an MJCF hand's pairs come from
MuJoCo's filters), with ``<exclude>`` lines for the pairs that touch at every posture (each
palm-proximal and proximal-distal pair, where the links meet), plus the ``[hand]`` config that
runs it (``base_<axis>.toml``: the paper preset's counts, the Original design only, the
built-in hand's contacts and closing velocities)::

    python examples/base_rotation/make.py
    atr-jax sweep --config examples/base_rotation/base_radial.toml --seeds 0-2 --out runs/radial
    atr-jax variants runs/radial/seed=* --out runs/radial

The files are generated, not committed.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).resolve().parent
AXES = {"normal": "0 0 1", "radial": "1 0 0", "tangential": "0 1 0"}
CONFIG = """# The paper hand with its base rotations about the {axis} axis (examples/base_rotation/make.py).
preset = "paper"
max_iterations = 0
hold.check = false

[hand]
mjcf = "paper_{axis}.xml"
palm = "palm"
contacts = "*/c[0-9]*"
approach = [0, 0, 1]
close = {{ "*/proximal_flexion" = 1.0, "*/distal_flexion" = 0.5 }}
keyframe = "atr_init"
sag = 0.005                 # m: legality spheres about as fine as the built-in hand's layout
"""


def hand_xml(axis: str) -> str:
    """The paper hand's MJCF with every base-rotation joint about ``AXES[axis]``."""
    from atr_jax.model import hand
    from atr_jax.reports import mjcf

    root = ET.fromstring(mjcf.hand_xml(hand.paper_hand()))
    joints = [j for j in root.iter("joint") if j.get("name", "").endswith("/base_rotation")]
    if len(joints) != 4:
        raise RuntimeError(f"expected 4 base-rotation joints, found {len(joints)}")
    for j in joints:
        j.set("axis", AXES[axis])
    for g in root.iter("geom"):  # hand geoms collide with each other too (MuJoCo's filters
        if g.get("contype", "1") != "0":  # decide the self-collision pairs of an MJCF hand)
            g.set("conaffinity", "1")
    contact = root.find("contact")
    if contact is None:
        contact = ET.SubElement(root, "contact")
    for f in hand.FINGERS:  # the pairs that touch at every posture (where the links meet)
        for a, b in (("palm", f"{f}/proximal_twist"), (f"{f}/proximal_twist", f"{f}/distal_twist")):
            ET.SubElement(contact, "exclude", body1=a, body2=b)
    for key in root.iter("key"):  # the keyframe an MJCF hand's initial posture is read from
        key.set("name", "atr_init")
    return ET.tostring(root, encoding="unicode") + "\n"


def write(out_dir: Path = HERE) -> list[Path]:
    """Write ``paper_<axis>.xml`` and ``base_<axis>.toml`` for every axis into ``out_dir``."""
    out_dir = Path(out_dir)
    paths = []
    for axis in AXES:
        xml, toml = out_dir / f"paper_{axis}.xml", out_dir / f"base_{axis}.toml"
        xml.write_text(hand_xml(axis))
        toml.write_text(CONFIG.format(axis=axis))
        paths += [xml, toml]
    return paths


if __name__ == "__main__":
    for p in write(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE):
        print(p)
