"""Committed model files: the paper hand's MJCF and the objects' meshes.

Committed model files: the paper hand as MJCF and the eight objects (paper Sec. III-A/B, Table I,
Figs. 2-5) as meshes, so they can be used without atr-jax (MuJoCo viewer, GraspIt, Blender).

``write_assets(out_dir)`` writes::

    hand_paper.xml                    build_hand_spec(paper_hand()).to_xml() (wrist free joint)
    objects/<name>.stl                object surface, metres, binary STL
    objects/<name>_obstacle<k>.stl    its obstacles (support plane, cavity plug, door)
    MANIFEST.json                     each mesh's geometry, the MJCF's canonical sha256, versions

A mesh is recorded by its *geometry*, not its bytes or its triangles: volume, area, centroid,
inertia tensor (unit density) and bounds at the STL's float32 precision, compared with a
tolerance (:data:`GEOMETRY_RTOL`, :data:`GEOMETRY_ATOL`). Other trimesh, manifold3d or numpy
versions triangulate the same solid differently (other face orders and counts on flat caps), so
a digest of the triangle soup called a fresh install's assets stale; the geometry catches any
change of shape (a 0.1 mm shift moves the centroid 100x past the tolerance). The MJCF is
recorded by the sha256 of its C14N 2.0 canonical XML.

``python -m atr_jax.model.assets [--out DIR] [--check]`` regenerates, or checks (exit 1, listing the
stale files). :func:`check_assets` is the same check as a function.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import trimesh

import atr_jax
from atr_jax.model import hand, objects
from atr_jax.util.fileio import atomic_write as _atomic_write

HAND_XML = "hand_paper.xml"
MANIFEST = "MANIFEST.json"
OBJECT_DIR = "objects"
ROUND_M = 9  # decimals (1e-9 m) of the canonical mesh vertices
JOINT_RANGE_TOL = 1e-5  # rad: to_xml writes 6 significant digits
# Geometry of a mesh asset: relative to each quantity's scale (float32 STL vertices carry ~1e-7
# relative error) and absolute in metres for centroid and bounds (1 um).
GEOMETRY_RTOL = 1e-5
GEOMETRY_ATOL = 1e-6
CANONICAL_NOTE = (
    "mesh: volume, area, centroid, unit-density inertia and bounds of the float32 STL geometry, "
    "compared with rtol 1e-5 / atol 1e-6 m; xml: sha256 of C14N 2.0 canonical XML (whitespace "
    "stripped)"
)


# ---------------------------------------------------------------------------------------------
# Canonical digests
# ---------------------------------------------------------------------------------------------


def mesh_digest(mesh: trimesh.Trimesh) -> str:
    """sha256 of a mesh's canonical form: ``(F, 3, 3)`` triangles, float32 (what binary STL
    stores) then rounded to 1e-9 m, ``-0.0`` folded into ``0.0``."""
    tri = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.faces, np.int64)]
    tri = np.round(tri.astype(np.float32).astype(np.float64), ROUND_M) + 0.0
    h = hashlib.sha256(np.asarray(tri.shape, np.int64).tobytes())
    h.update(np.ascontiguousarray(tri).tobytes())
    return h.hexdigest()


def mesh_geometry(mesh: trimesh.Trimesh) -> dict:
    """Triangulation-independent geometry of a mesh at float32 (binary STL) precision."""
    m = trimesh.Trimesh(
        np.asarray(mesh.vertices, np.float32).astype(np.float64), mesh.faces, process=False
    )
    return {
        "volume": float(m.volume),
        "area": float(m.area),
        "centroid": np.asarray(m.center_mass, np.float64).tolist(),
        "inertia": np.asarray(m.moment_inertia, np.float64).tolist(),
        "bounds": np.asarray(m.bounds, np.float64).tolist(),
    }


def same_geometry(a: dict, b: dict) -> bool:
    """Two :func:`mesh_geometry` records describe the same solid (within the tolerances)."""
    try:
        if not np.isclose(a["volume"], b["volume"], rtol=GEOMETRY_RTOL, atol=0.0):
            return False
        if not np.isclose(a["area"], b["area"], rtol=GEOMETRY_RTOL, atol=0.0):
            return False
        for key in ("centroid", "bounds"):
            if not np.allclose(a[key], b[key], rtol=0.0, atol=GEOMETRY_ATOL):
                return False
        ia, ib = np.asarray(a["inertia"]), np.asarray(b["inertia"])
        return bool(np.allclose(ia, ib, rtol=0.0, atol=GEOMETRY_RTOL * np.abs(ib).max()))
    except (KeyError, TypeError, ValueError):
        return False


def same_entry(a: dict, b: dict) -> bool:
    """Two manifest entries record the same file content (mesh geometry or XML digest)."""
    if not (isinstance(a, dict) and isinstance(b, dict)) or a.get("kind") != b.get("kind"):
        return False
    if a.get("kind") == "mesh":
        return same_geometry(a.get("geometry"), b.get("geometry"))
    return a.get("sha256") == b.get("sha256")


def xml_digest(text: str) -> str:
    """sha256 of the XML's C14N 2.0 form (attribute order and whitespace do not matter)."""
    canonical = ET.canonicalize(xml_data=text, strip_text=True)
    return hashlib.sha256(canonical.encode()).hexdigest()


def file_digest(path) -> str:
    """Canonical digest of an asset file on disk (``.stl`` or ``.xml``)."""
    path = Path(path)
    if path.suffix == ".stl":
        # process=False: the triangle soup exactly as stored, no vertex merging.
        return mesh_digest(trimesh.load(path, file_type="stl", process=False, force="mesh"))
    if path.suffix == ".xml":
        return xml_digest(path.read_text())
    raise ValueError(f"path: no canonical form for {path.suffix!r} files ({path})")


# ---------------------------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------------------------


def hand_xml() -> str:
    """The paper hand's MJCF, checked to load in MuJoCo with the compiled model's joint ranges."""
    design = hand.paper_hand()
    reference = hand.build_hand_spec(design).compile()
    text = hand.build_hand_spec(design).to_xml()
    loaded = mujoco.MjModel.from_xml_string(text)
    if (loaded.nq, loaded.nsite, loaded.njnt) != (reference.nq, reference.nsite, reference.njnt):
        raise RuntimeError(
            f"{HAND_XML}: reloaded model has nq/nsite/njnt "
            f"{loaded.nq}/{loaded.nsite}/{loaded.njnt}, "
            f"expected {reference.nq}/{reference.nsite}/{reference.njnt}"
        )
    err = float(np.abs(loaded.jnt_range - reference.jnt_range).max())
    if err > JOINT_RANGE_TOL:
        raise RuntimeError(
            f"{HAND_XML}: joint ranges differ by {err:.3g} rad after to_xml (6 digits)"
        )
    return text


def object_meshes() -> dict[str, trimesh.Trimesh]:
    """``objects/<name>.stl`` and ``objects/<name>_obstacle<k>.stl`` -> mesh (metres)."""
    out = {}
    for name in objects.NAMES:
        obj = objects.load(name)
        out[f"{OBJECT_DIR}/{name}.stl"] = obj.mesh
        for k, obstacle in enumerate(obj.obstacles):
            out[f"{OBJECT_DIR}/{name}_obstacle{k}.stl"] = obstacle
    return out


def _fresh() -> tuple[str, dict[str, trimesh.Trimesh], dict]:
    """``(hand XML, meshes, manifest)`` as the current code generates them."""
    xml = hand_xml()
    meshes = object_meshes()
    files = {HAND_XML: {"sha256": xml_digest(xml), "kind": "mjcf"}}
    for rel, mesh in meshes.items():
        # faces: informational (other library versions triangulate the same solid differently)
        files[rel] = {"kind": "mesh", "geometry": mesh_geometry(mesh), "faces": len(mesh.faces)}
    manifest = {
        "atr_jax_version": atr_jax.__version__,
        "mujoco_version": mujoco.__version__,
        "canonical": CANONICAL_NOTE,
        "files": dict(sorted(files.items())),
    }
    return xml, meshes, manifest


def write_assets(out_dir="assets") -> dict:
    """(Re)write every asset and ``MANIFEST.json`` under ``out_dir``; remove ``objects/*.stl``
    files that are no longer generated. Returns the manifest."""
    out = Path(out_dir)
    xml, meshes, manifest = _fresh()
    _atomic_write(out / HAND_XML, xml.encode())
    for rel, mesh in meshes.items():
        _atomic_write(out / rel, mesh.export(file_type="stl"))  # binary STL
    for old in sorted((out / OBJECT_DIR).glob("*.stl")):
        if f"{OBJECT_DIR}/{old.name}" not in meshes:
            old.unlink()
    _atomic_write(out / MANIFEST, (json.dumps(manifest, indent=1) + "\n").encode())
    return manifest


def check_assets(out_dir="assets") -> list[str]:
    """Asset files (paths relative to ``out_dir``) that are missing, differ from what the current
    code generates, or are left over; ``MANIFEST.json`` when it is missing or its digests are
    not the current ones. ``[]`` means up to date. (The recorded versions are informational.)"""
    out = Path(out_dir)
    _, meshes, manifest = _fresh()
    stale = []
    for rel, entry in manifest["files"].items():
        path = out / rel
        if not path.is_file():
            stale.append(rel)
            continue
        try:
            if entry["kind"] == "mesh":
                mesh = trimesh.load(path, file_type="stl", process=False, force="mesh")
                ok = same_geometry(mesh_geometry(mesh), entry["geometry"])
            else:
                ok = file_digest(path) == entry["sha256"]
        except Exception:  # noqa: BLE001 - an unreadable file is a stale file
            ok = False
        if not ok:
            stale.append(rel)
    if (out / OBJECT_DIR).is_dir():
        for extra in sorted((out / OBJECT_DIR).glob("*.stl")):
            if f"{OBJECT_DIR}/{extra.name}" not in meshes:
                stale.append(f"{OBJECT_DIR}/{extra.name}")
    try:
        recorded = json.loads((out / MANIFEST).read_text())["files"]
        current = manifest["files"]
        if set(recorded) != set(current) or not all(
            same_entry(recorded[k], current[k]) for k in current
        ):
            stale.append(MANIFEST)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        stale.append(MANIFEST)
    return sorted(stale)


def main(argv=None) -> int:
    """``python -m atr_jax.model.assets [--out DIR] [--check]``."""
    p = argparse.ArgumentParser(
        prog="python -m atr_jax.model.assets",
        description="regenerate (or --check) the committed assets",
    )
    p.add_argument("--out", "--dir", dest="out", default="assets", help="assets directory")
    p.add_argument("--check", action="store_true", help="exit 1, listing stale files, if stale")
    args = p.parse_args(argv)
    if args.check:
        stale = check_assets(args.out)
        for rel in stale:
            print(f"stale: {rel}", file=sys.stderr)
        if stale:
            print(
                f"{len(stale)} stale; run: python -m atr_jax.model.assets --out {args.out}",
                file=sys.stderr,
            )
            return 1
        print(f"{args.out}/ is up to date")
        return 0
    manifest = write_assets(args.out)
    print(f"wrote {len(manifest['files'])} files and {MANIFEST} to {args.out}/")
    return 0


__all__ = [
    "HAND_XML",
    "MANIFEST",
    "check_assets",
    "file_digest",
    "hand_xml",
    "main",
    "mesh_digest",
    "mesh_geometry",
    "same_entry",
    "same_geometry",
    "object_meshes",
    "write_assets",
    "xml_digest",
]

if __name__ == "__main__":
    raise SystemExit(main())
