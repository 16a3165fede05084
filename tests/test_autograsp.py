"""Autograsp (GRASPIT.md Sec. 3) on hand-built preshapes: invariants, the proximal-contact rule,
and agreement with an independent MuJoCo C reference (capsule geoms vs the convex pieces)."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from atr_jax.grasp import autograsp
from atr_jax.model import hand, hand_model, objects, scene
from atr_jax.planning import energy

PARAMS = autograsp.AutograspParams()
CONTACT_TOL = float(PARAMS.contact_tol)  # 0.2 mm: a link "touches" (GraspIt's contact distance)
GAP_TOL = float(PARAMS.gap_tol)  # 0.1 mm: the approach's final gap
FLOAT_TOL = 1e-6  # m: float32 round-off on clearances of ~0.1 m coordinates
ANGLE_TOL = 1e-5  # rad: "at its joint limit" (energy.LIMIT_TOL)
PROX = np.asarray(hand.PROXIMAL_FLEXION)
DIST = np.asarray(hand.DISTAL_FLEXION)
FLEX = np.asarray(hand.FLEXION)
NON_FLEX = np.setdiff1d(np.arange(hand.N_DOF), FLEX)
MIDDLE = hand.FINGERS.index("middle")

# MuJoCo reference tolerances (metres), see test_contacts_agree_with_mujoco.
GRID_ERR = 1e-3  # distance grid vs exact field: <= 1 mm everywhere (distance.py, test_distance)
PIECE_ERR = 0.3e-3  # convex pieces inscribed in the true surface: sagitta <= 0.3 mm (objects.py)


def frame(normal, xdir) -> np.ndarray:
    """Palm rotation (columns = palm axes in the object frame): z = ``normal`` (the approach
    direction), x = ``xdir`` (where the middle finger points) made orthogonal to it."""
    z = np.asarray(normal, np.float64)
    z = z / np.linalg.norm(z)
    x = np.asarray(xdir, np.float64)
    x = x - z * (x @ z)
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


DESIGN = hand.paper_hand()
INIT = np.asarray(DESIGN.init, np.float64)
FLAT = INIT.copy()
FLAT[FLEX] = 0.0  # fingers straight, in the palm plane
# A design with a locked flexion (right proximal at its init 30 deg) and a locked twist (middle
# proximal twist at 0.1 rad, not its init, so the preshape must carry it).
LOCKED_LO, LOCKED_HI = np.asarray(DESIGN.lower, np.float64), np.asarray(DESIGN.upper, np.float64)
LOCKED = np.array([hand.PROXIMAL_FLEXION[2], hand.PROXIMAL_TWIST[1]])
LOCKED_VAL = np.array([INIT[LOCKED[0]], 0.1])
LOCKED_LO[LOCKED], LOCKED_HI[LOCKED] = LOCKED_VAL, LOCKED_VAL
INIT_LOCKED = INIT.copy()
INIT_LOCKED[LOCKED] = LOCKED_VAL
FREE = (np.asarray(DESIGN.lower, np.float64), np.asarray(DESIGN.upper, np.float64))
# The cup seen from -x: the palm x axis tilted 22.5 deg up, so that neither the left finger
# (-45 deg) nor the opposing one (180 deg) points steeply down into the table.
CUP_X = [0.0, np.cos(np.pi / 8), np.sin(np.pi / 8)]


@dataclasses.dataclass(frozen=True)
class Case:
    obj: str
    pos: tuple
    rot: np.ndarray
    q: np.ndarray
    limits: tuple = FREE
    approaches: bool = True


# Bottle: radius 54 mm, straight body z = 16..205 mm, shoulder above; a table at z = 0.
CASES = {
    # Palm 30 mm from the body, fingers wrapping around it at the init posture: distal-first.
    "bottle_side": Case("two_liter_bottle", (0.084, 0, 0.11), frame([-1, 0, 0], [0, 1, 0]), INIT),
    "bottle_side_locked": Case(
        "two_liter_bottle",
        (0.084, 0, 0.11),
        frame([-1, 0, 0], [0, 1, 0]),
        INIT_LOCKED,
        (LOCKED_LO, LOCKED_HI),
    ),
    # Straight fingers along the axis, the middle one reaching over the shoulder: its proximal
    # link lies on the straight body (touches at once), its distal curls on to the shoulder.
    "bottle_shoulder": Case(
        "two_liter_bottle", (0.074, 0, 0.155), frame([-1, 0, 0], [0, 0, 1]), FLAT
    ),
    "bottle_side_flat": Case(
        "two_liter_bottle", (0.064, 0, 0.11), frame([-1, 0, 0], [0, 1, 0]), FLAT
    ),
    # Palm 5 mm inside the body: the approach backs off first.
    "bottle_inside": Case("two_liter_bottle", (0.049, 0, 0.11), frame([-1, 0, 0], [0, 1, 0]), INIT),
    # Palm facing away: the approach meets nothing, the fingers close in the air.
    "bottle_away": Case(
        "two_liter_bottle", (0.084, 0, 0.11), frame([1, 0, 0], [0, 1, 0]), INIT, approaches=False
    ),
    # Cup (radius 41 mm, 95 mm high, handle at +x, cavity plugged by an obstacle).
    "cup_side": Case("coffee_cup", (-0.071, 0, 0.06), frame([1, 0, 0], CUP_X), INIT),
    "cup_top_locked": Case(
        "coffee_cup",
        (0, 0, 0.13),
        frame([0, 0, -1], [0, 1, 0]),
        INIT_LOCKED,
        (LOCKED_LO, LOCKED_HI),
    ),
}


@pytest.fixture(scope="module")
def compiled():
    return {
        name: scene.compile_scene(None, objects.load(name))
        for name in ("two_liter_bottle", "coffee_cup")
    }


def _host(x) -> np.ndarray:
    x = np.asarray(x)
    return x.astype(np.float64) if np.issubdtype(x.dtype, np.floating) else x


def _kernel_scene(cs):
    # autograsp never reads the exact field; dropping it lets both objects share one compile.
    return dataclasses.replace(cs.scene, exact_field=None)


_autograsp = jax.jit(jax.vmap(autograsp.autograsp, in_axes=(None, 0, 0, 0, 0, 0, None)))


@pytest.fixture(scope="module")
def results(compiled):
    """``{case name: Grasp (numpy)}``: one vmapped call per object (cases and limits batched)."""
    out = {}
    for obj, cs in compiled.items():
        names = [n for n, c in CASES.items() if c.obj == obj]
        f32 = lambda xs: jnp.asarray(np.stack(xs), jnp.float32)  # noqa: E731
        cases = [CASES[n] for n in names]
        g = _autograsp(
            _kernel_scene(cs),
            f32([c.pos for c in cases]),
            f32([c.rot for c in cases]),
            f32([c.q for c in cases]),
            f32([c.limits[0] for c in cases]),
            f32([c.limits[1] for c in cases]),
            PARAMS,
        )
        for i, n in enumerate(names):
            out[n] = jax.tree.map(lambda x, i=i: _host(x[i]), g)
    return out


def _gap(sc, pos, rot, q):
    """Approach gap: min sphere clearance to object + obstacles with the preshape joints."""
    pts = energy.hand_points(sc, pos, rot, q)
    sd = jax.vmap(energy.collide_distance, in_axes=(None, 0))(sc, pts.sphere_pos)
    return jnp.min(sd - sc.sphere_radius)


_gap_jit = jax.jit(_gap)


def _legal(sc, pos, rot, q, lo, hi):
    return energy.legality(sc, energy.hand_points(sc, pos, rot, q), q, lo, hi).legal


_legal_jit = jax.jit(_legal)


def _f32(x):
    return jnp.asarray(x, jnp.float32)


@pytest.mark.parametrize("name", list(CASES))
def test_autograsp_invariants(name, compiled, results):
    case, g = CASES[name], results[name]
    sc = _kernel_scene(compiled[case.obj])
    lo, hi = case.limits
    q0 = np.asarray(case.q, np.float32).astype(np.float64)
    # Joints: only flexion moves, only towards its upper limit, inside the limits; locked and
    # non-flexion DOFs keep their preshape values exactly.
    np.testing.assert_array_equal(g.q[NON_FLEX], q0[NON_FLEX])
    np.testing.assert_array_equal(g.q[lo == hi], q0[lo == hi])
    assert np.all(g.q[FLEX] >= q0[FLEX])
    assert np.all((g.q >= lo - ANGLE_TOL) & (g.q <= hi + ANGLE_TOL))
    np.testing.assert_array_equal(g.wrist_rot, case.rot.astype(np.float32))
    # Approach: along the palm normal only, gap in [0, gap_tol] when it met something.
    move = g.wrist_pos - np.asarray(case.pos, np.float32)
    normal = case.rot[:, 2]
    np.testing.assert_allclose(move - (move @ normal) * normal, 0.0, atol=FLOAT_TOL)
    assert bool(g.approached) == case.approaches
    if case.approaches:
        gap = float(_gap_jit(sc, _f32(g.wrist_pos), _f32(g.wrist_rot), _f32(q0)))
        assert -FLOAT_TOL <= gap <= GAP_TOL + FLOAT_TOL, gap
    else:
        np.testing.assert_array_equal(move, 0.0)
    # Close: no link penetrates; every link ends touching (object, obstacle, another finger or
    # the palm) or at its limit, or stopped because its distal link touched (GraspIt: all joints
    # from the touching link back to the base stop).
    clear = g.link_clearance
    assert np.all(clear >= -FLOAT_TOL), clear
    assert np.all(g.finger_done)
    touch_p, touch_d = clear[0:8:2] <= CONTACT_TOL, clear[1:8:2] <= CONTACT_TOL
    limit_p, limit_d = g.q[PROX] >= hi[PROX] - ANGLE_TOL, g.q[DIST] >= hi[DIST] - ANGLE_TOL
    assert np.all(touch_d | limit_d), (clear, g.q[FLEX])
    assert np.all(touch_p | limit_p | touch_d), (clear, g.q[FLEX])
    # The closed grasp is legal by the planner's own check.
    assert bool(_legal_jit(sc, _f32(g.wrist_pos), _f32(g.wrist_rot), _f32(g.q), _f32(lo), _f32(hi)))
    # Contact slots: valid only where the link/palm touches, unit inward normals.
    # (the contact grid and the float16 collision grid differ by <= ~0.06 mm: 0.1 mm slack)
    assert np.all(clear[:8][g.contact_valid[:8]] <= CONTACT_TOL + 1e-4)
    n = g.contact_normal[g.contact_valid]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-3)


def test_case_outcomes(results):
    """What each preshape is built to exercise actually happens."""
    # Nothing met: no contacts at all (fingers may still touch each other).
    assert not results["bottle_away"].contact_valid.any()
    # Backed off from 5 mm inside the bottle to the surface (x = 54 mm).
    assert results["bottle_inside"].wrist_pos[0] > 0.0539
    # Palm on the bottle in the side grasps: palm contacts exist.
    for name in ("bottle_side", "bottle_side_locked", "cup_side"):
        g = results[name]
        assert g.contact_valid[8:].any() and g.contact_valid[:8].sum() >= 3, name
    # Cup from above: the palm rests on the cavity plug (an obstacle): no palm contacts, but
    # the fingers touch the cup wall.
    g = results["cup_top_locked"]
    assert not g.contact_valid[8:].any() and g.contact_valid[:8].sum() >= 3
    # The locked proximal flexion did not move; its distal went on past the free design's.
    right = hand.FINGERS.index("right")
    free, locked = results["bottle_side"], results["bottle_side_locked"]
    assert locked.q[DIST[right]] > free.q[DIST[right]] + 0.1


def test_the_paper_hands_distal_joints_close_at_half_the_proximal_speed():
    """The closing velocity ratio is the hand's (GRASPIT.md section 3), not an autograsp
    setting: a setting that nothing reads would change nothing."""
    v = np.asarray(hand_model.load(None).close_velocity)
    assert np.all(v[DIST] == 0.5) and np.all(v[PROX] == 1.0)
    assert "distal_ratio" not in {f.name for f in dataclasses.fields(autograsp.AutograspParams)}


def test_distal_first_stops_both(results):
    """Side grasp of the bottle: each distal link touches first and the proximal joint stops
    with it (same closing time: the distal travelled exactly distal_ratio x the proximal)."""
    g, q0 = results["bottle_side"], INIT
    clear = g.link_clearance
    dp, dd = g.q[PROX] - q0[PROX], g.q[DIST] - q0[DIST]
    assert np.all(clear[1:8:2] <= CONTACT_TOL)  # distal links touch
    assert np.all(clear[0:8:2] > CONTACT_TOL)  # proximal links do not
    assert np.all(g.q[PROX] < FREE[1][PROX] - 0.1)  # far from the limit: stopped by the rule
    # the paper's ratio as a literal (GRASPIT.md: distal joints close at 50 % of the proximal)
    np.testing.assert_allclose(dd, 0.5 * dp, rtol=1e-4, atol=1e-6)
    assert np.all(dp > 0.05)


def test_proximal_first_distal_continues(results):
    """Shoulder case: the middle proximal link touches the straight body almost at once and
    stops; the distal joint keeps moving until it touches the shoulder."""
    g, q0 = results["bottle_shoulder"], FLAT
    clear = g.link_clearance
    dp, dd = g.q[PROX] - q0[PROX], g.q[DIST] - q0[DIST]
    m = MIDDLE
    assert clear[2 * m] <= CONTACT_TOL and clear[2 * m + 1] <= CONTACT_TOL
    assert g.contact_valid[2 * m] and g.contact_valid[2 * m + 1]  # both on the object
    assert dp[m] < 0.1 and dd[m] > 0.5 * dp[m] + 0.3
    assert g.q[DIST[m]] < FREE[1][DIST[m]] - 0.1  # stopped by contact, not by its limit


# --------------------------------------------------------------------------- MuJoCo reference


def _mj_setup(cs, pos, rot, q):
    m = cs.model
    d = mujoco.MjData(m)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, np.float64).ravel())
    d.qpos[:] = np.concatenate([pos, quat, q])
    mujoco.mj_kinematics(m, d)
    return m, d


def _world_geoms(m):
    names = [m.geom(i).name for i in range(m.ngeom)]
    pieces = [i for i, n in enumerate(names) if n.startswith("object_piece")]
    obstacles = [i for i, n in enumerate(names) if n.startswith("obstacle")]
    return pieces, obstacles


def _link_distance(m, d, link_geom, geoms, distmax=0.05):
    """Signed distance (m) of a finger capsule to the nearest of ``geoms`` (MuJoCo C GJK/EPA)."""
    fromto = np.zeros(6)
    return min(mujoco.mj_geomDistance(m, d, link_geom, k, distmax, fromto) for k in geoms)


def _link_geoms(m):
    return [m.geom(f"{f}/{link}").id for f in hand.FINGERS for link in hand.LINKS]


def _link_sag() -> float:
    """Largest depth by which a finger capsule can reach past its sphere union (from the
    layout's sphere spacing)."""
    lay = hand_model.paper_layout()
    sag = 0.0
    for body in set(lay.capsule_body):
        idx = [i for i, b in enumerate(lay.sphere_body) if b == body]
        step = np.diff(np.sort(lay.sphere_pos[idx, 0])).max()
        r = lay.sphere_radius[idx[0]]
        sag = max(sag, r - np.sqrt(r**2 - (0.5 * step) ** 2))
    return float(sag)


@pytest.mark.parametrize("name", list(CASES))
def test_contacts_agree_with_mujoco(name, compiled, results):
    """Final grasp in the MuJoCo model: each link autograsp reports touching the object is within
    ``CONTACT_TOL + GRID_ERR + PIECE_ERR`` (1.5 mm) of a convex piece, and no link enters a piece
    or obstacle deeper than ``GRID_ERR + link sag`` (~1.8 mm).

    Why: a reported contact means the sphere union is within 0.2 mm of the object grid; the grid
    is within 1 mm of the exact surface; the pieces are inscribed polygons within 0.3 mm of it;
    and the capsule contains the spheres (so it is never farther than they are). A capsule can
    reach past its sphere union by the sag (~0.8 mm) between spheres, and the collision grid
    errs by up to 1 mm; inscribed pieces only reduce the apparent depth."""
    case, g = CASES[name], results[name]
    cs = compiled[case.obj]
    m, d = _mj_setup(cs, g.wrist_pos, g.wrist_rot, g.q)
    pieces, obstacles = _world_geoms(m)
    links = _link_geoms(m)
    to_obj = np.array([_link_distance(m, d, k, pieces) for k in links])
    to_world = np.array([_link_distance(m, d, k, pieces + obstacles) for k in links])
    touching = g.contact_valid[:8]
    assert np.all(to_obj[touching] <= CONTACT_TOL + GRID_ERR + PIECE_ERR), to_obj
    assert np.all(to_world >= -(GRID_ERR + _link_sag())), to_world
    # Links clear of everything (by the planner's geometry) are clear in MuJoCo too, up to the
    # same allowances (their clearance may also be set by another finger, hence only >=).
    assert np.all(to_world >= np.minimum(g.link_clearance[:8], 0.01) - GRID_ERR - _link_sag())


def _reference_close(cs, pos, rot, q0, finger, upper, step=0.005, ratio=0.5):
    """GraspIt's closing loop for ONE finger in plain numpy + MuJoCo C: proximal flexion by
    ``step`` rad, distal by ``ratio * step``, per iteration; a link "collides" when its capsule's
    distance to an object piece or obstacle is < 0; a colliding proximal link stops the proximal
    joint (the distal goes on); a colliding distal link stops both. Returns the final joint
    travel ``(proximal, distal)`` (rad) and the contact-normal speed of the link that stopped
    last (m per rad of its joint: |d distance / d angle| over its last free step)."""
    m, d = _mj_setup(cs, pos, rot, q0)
    pieces, obstacles = _world_geoms(m)
    world = pieces + obstacles
    geoms = [m.geom(f"{hand.FINGERS[finger]}/{link}").id for link in hand.LINKS]
    ip, id_ = PROX[finger], DIST[finger]
    lim_p, lim_d = upper[ip] - q0[ip], upper[id_] - q0[id_]
    qpos = d.qpos.copy()

    def dists(tp, td):
        d.qpos[:] = qpos
        d.qpos[7 + ip] = q0[ip] + tp
        d.qpos[7 + id_] = q0[id_] + td
        mujoco.mj_kinematics(m, d)
        return [_link_distance(m, d, k, world) for k in geoms]

    tp = td = 0.0
    p_move = d_move = True
    last = dists(tp, td)
    rate = np.inf
    for _ in range(5000):
        if not (p_move or d_move):
            break
        np_ = min(tp + step, lim_p) if p_move else tp
        nd = min(td + ratio * step, lim_d) if d_move else td
        dp_, dd_ = dists(np_, nd)
        if dd_ < 0:  # distal link collides: both joints stop
            rate = (last[1] - dd_) / max(nd - td, np_ - tp)
            break
        if p_move and dp_ < 0:  # proximal link collides: the proximal joint stops
            rate = (last[0] - dp_) / (np_ - tp)
            p_move = False
            continue
        tp, td, last = np_, nd, (dp_, dd_)
        p_move &= tp < lim_p
        d_move &= td < lim_d
    return np.array([tp, td]), rate


@pytest.mark.parametrize(
    "name, finger", [("bottle_side", MIDDLE), ("bottle_shoulder", MIDDLE), ("cup_side", MIDDLE)]
)
def test_closing_matches_mujoco_reference(name, finger, compiled, results):
    """One finger closed by the reference loop (from autograsp's approached wrist pose) stops
    where autograsp's finger stops. Tolerance per joint: the reference's step plus the geometric
    allowance (1.5 mm: grid 1 mm + piece 0.3 mm + contact 0.2 mm, plus the ~0.8 mm capsule sag)
    divided by how fast the stopping link approaches the surface per radian (measured on the
    reference's last step), capped below at 0.01 rad."""
    case, g = CASES[name], results[name]
    cs = compiled[case.obj]
    q0 = np.asarray(case.q, np.float32).astype(np.float64)
    ref, rate = _reference_close(cs, g.wrist_pos, g.wrist_rot, q0, finger, case.limits[1])
    got = np.array([g.q[PROX[finger]] - q0[PROX[finger]], g.q[DIST[finger]] - q0[DIST[finger]]])
    allowance = CONTACT_TOL + GRID_ERR + PIECE_ERR + _link_sag()
    tol = 0.005 + max(allowance / max(rate, 1e-6), 0.01)
    print(
        f"{name}: autograsp {np.rad2deg(got)} deg, reference {np.rad2deg(ref)} deg, "
        f"rate {rate * 1e3:.1f} mm/rad, tol {np.rad2deg(tol):.2f} deg"
    )
    assert tol < 0.1  # the stop is well conditioned (a grazing contact would make this vacuous)
    np.testing.assert_allclose(got, ref, atol=tol)
