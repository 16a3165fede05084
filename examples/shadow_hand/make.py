"""Write ``shadow_with_contacts.xml``: the Shadow hand that ships with mujoco-mjx, plus
GraspIt-style contact sites on its finger pads and palm (the second example hand).

MJCF's ``<include>`` can only insert whole elements, so it cannot put a site into a body of
the included file; this script edits the installed model with :class:`mujoco.MjSpec` instead
and writes the result next to itself. The output is generated, not committed (it holds the
Shadow hand's MJCF, which ships with mujoco); its ``meshdir`` is the installed package's
``assets`` folder, found through ``importlib.resources``, so the meshes resolve wherever the
file is read from. Run it once::

    python examples/shadow_hand/make.py            # -> examples/shadow_hand/shadow_with_contacts.xml

then read it with ``atr_jax.model.mjcf_hand.from_mjcf(path, palm="rh_palm", close=CLOSE)``.

Sites: ``contact_<body>`` on each finger link (proximal, middle, distal; thumb proximal,
middle, distal), on the link's collision geom at mid-length, its z axis the pad normal: the
direction perpendicular to the link towards the palm's ``grasp_site`` in the
model's zero posture for the thumb, the palm side (-y) for the four fingers; and three
``contact_palm*`` sites on the palm's front face (z = -y).
"""

from __future__ import annotations

import importlib.resources
import sys
from pathlib import Path

import mujoco
import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "shadow_with_contacts.xml"
LINKS = [
    f"rh_{f}{link}" for f in ("ff", "mf", "rf", "lf") for link in ("proximal", "middle", "distal")
]
LINKS += ["rh_thproximal", "rh_thmiddle", "rh_thdistal"]
PALM_SITES = [(0.011, 0.06), (0.03, 0.035), (-0.01, 0.035)]  # (x, z) on the palm's front face
# Closing velocities for autograsp: flexion joints (J1-J3 of the fingers, thumb J4 and J1).
CLOSE = {"rh_[FMRL]FJ3": 1.0, "rh_[FMRL]FJ[12]": 0.8, "rh_THJ4": 1.0, "rh_THJ1": 0.8}


def source() -> Path:
    """The Shadow hand MJCF inside the installed mujoco package."""
    root = importlib.resources.files("mujoco").joinpath("mjx", "test_data", "shadow_hand")
    return Path(str(root)) / "right_hand.xml"


def _frame(data, body_id):
    return data.xpos[body_id].copy(), data.xmat[body_id].reshape(3, 3).copy()


def build() -> mujoco.MjSpec:
    """The installed Shadow hand with the contact sites added (meshdir made absolute)."""
    src = source()
    spec = mujoco.MjSpec.from_file(str(src))
    spec.meshdir = str(src.parent / "assets")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    target = data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "grasp_site")]
    for name in LINKS:
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        xpos, xmat = _frame(data, b)
        geoms = [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] == b and (model.geom_contype[g] | model.geom_conaffinity[g])
        ]
        g = geoms[0]
        centre = model.geom_pos[g].copy()  # in the body frame
        if name.startswith("rh_th"):
            toward = xmat.T @ (target - (xpos + xmat @ centre))
            normal = toward - toward[2] * np.array([0.0, 0.0, 1.0])  # perpendicular to the link
            normal /= np.linalg.norm(normal)
        else:
            normal = np.array([0.0, -1.0, 0.0])  # the palm side of a finger link
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            m = model.geom_dataid[g]
            v = model.mesh_vert[
                model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]
            ]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            v = centre + v @ rot.reshape(3, 3).T
            mid = np.abs(v[:, 2] - np.median(v[:, 2])) < 0.25 * np.ptp(v[:, 2])
            centre = np.array([0.0, 0.0, float(np.median(v[mid, 2]))])
            reach = float(np.max((v[mid] - centre) @ normal))
        else:
            reach = float(model.geom_size[g][0])  # capsule / sphere radius
        pos = centre + reach * normal
        spec.body(name).add_site(name=f"contact_{name.removeprefix('rh_')}", pos=pos, zaxis=normal)
    palm = spec.body("rh_palm")
    for k, (x, z) in enumerate(PALM_SITES):
        palm.add_site(name=f"contact_palm{k}", pos=[x, -0.012, z], zaxis=[0.0, -1.0, 0.0])
    return spec


def write(path: Path = OUT) -> Path:
    """Write the MJCF with contact sites to ``path``; return it."""
    path = Path(path)
    path.write_text(build().to_xml())
    return path


if __name__ == "__main__":
    print(write(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT))
