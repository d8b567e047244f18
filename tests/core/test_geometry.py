"""Distances, witness points and repulsion of tb_core.collision.capsules against closed-form references."""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET

import fcl
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from support.models import random_q
from support.obstacle_edits import body_axes, set_pose, set_radius

from tb_core.collision.capsules import Capsule, ControlPoint, DistanceField, Obstacle, capsules_from_urdf
from tb_core.collision.repulsion import mean_direction, nearest_direction, repulsion_magnitude, repulsion_vector
from tb_core.robot.model import RobotModel
from tb_core.robot.papers import load_lwr, load_usm, planar_to_pin

UNIVERSE = 0  # frame 0 sits at the world origin: bodies on it are placed directly in world coordinates


@pytest.fixture(scope="module")
def lwr() -> RobotModel:
    robot = load_lwr()
    robot.update(np.zeros(robot.nq))
    return robot


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.Quaternion(*(rng.normal(size=4))).normalized().matrix()


def world_capsule(name: str, centre: np.ndarray, rotation: np.ndarray, radius: float, length: float) -> Capsule:
    return Capsule(name, UNIVERSE, pin.SE3(rotation, centre), radius, length)


def distances(robot: RobotModel, bodies, obstacles):
    return DistanceField(bodies, obstacles).compute(robot)


def segment_point_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Reference: the smaller of the end point distances and, if the foot falls inside, the line distance."""
    axis = (b - a) / np.linalg.norm(b - a)
    candidates = [np.linalg.norm(c - a), np.linalg.norm(c - b)]
    s = np.dot(c - a, axis)
    if 0.0 <= s <= np.linalg.norm(b - a):
        candidates.append(np.linalg.norm(np.cross(c - a, axis)))
    return float(min(candidates))


def fcl_distance(g1, T1: pin.SE3, g2, T2: pin.SE3) -> float:
    """Distance of two fresh fcl objects, an implementation independent of the field's bookkeeping."""
    o1 = fcl.CollisionObject(g1, fcl.Transform(T1.rotation, T1.translation))
    o2 = fcl.CollisionObject(g2, fcl.Transform(T2.rotation, T2.translation))
    return fcl.distance(o1, o2, fcl.DistanceRequest(), fcl.DistanceResult())


# ------------------------------------------------------------------ python-fcl
def test_python_fcl_conventions():
    """python-fcl 0.7 behaves as geometry.py relies on.

    World-frame points in argument order between primitives, the mesh point first (in the mesh frame against a
    sphere), and a reused DistanceResult that only ever lowers its minimum.
    """
    far = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform(np.array([3.0, 0.5, 0.0])))
    box = fcl.CollisionObject(fcl.Box(2.0, 2.0, 2.0), fcl.Transform(np.array([1.0, 0.0, 0.0])))
    result = fcl.DistanceResult()
    assert fcl.distance(far, box, fcl.DistanceRequest(enable_nearest_points=True), result) == pytest.approx(1.0)
    np.testing.assert_allclose(result.nearest_points, [[3.0, 0.5, 0.0], [2.0, 0.5, 0.0]], atol=1e-12)
    near = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform(np.array([2.5, 0.5, 0.0])))
    fcl.distance(far, near, fcl.DistanceRequest(enable_nearest_points=True), result)
    assert result.min_distance == pytest.approx(0.5)
    fcl.distance(far, box, fcl.DistanceRequest(enable_nearest_points=True), result)
    assert result.min_distance == pytest.approx(0.5)  # the box's 1.0 did not replace it

    mesh = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.faces), len(mesh.vertices))
    bvh.addSubModel(mesh.vertices, mesh.faces)
    bvh.endModel()
    mesh_object = fcl.CollisionObject(bvh, fcl.Transform(np.array([1.0, 0.0, 0.0])))
    for first, second in ((far, mesh_object), (mesh_object, far)):
        result = fcl.DistanceResult()
        fcl.distance(first, second, fcl.DistanceRequest(enable_nearest_points=True), result)
        np.testing.assert_allclose(result.nearest_points[0], [1.0, 0.5, 0.0], atol=1e-12)  # mesh frame
    capsule = fcl.CollisionObject(fcl.Capsule(0.1, 0.4), fcl.Transform(np.array([3.0, 0.5, 0.0])))
    result = fcl.DistanceResult()
    fcl.distance(capsule, mesh_object, fcl.DistanceRequest(enable_nearest_points=True), result)
    np.testing.assert_allclose(result.nearest_points, [[2.0, 0.5, 0.0], [2.9, 0.5, 0.0]], atol=1e-4)  # GJK


# ------------------------------------------------------------------ exact pairs
def test_point_point_is_exact(lwr):
    """Point-point distance is |p - o| to 1e-12 and the normal is the unit vector from o to p."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-2, 2, (5, 3))
    obstacles = rng.uniform(-2, 2, (4, 3))
    res = distances(
        lwr,
        [ControlPoint(f"c{i}", UNIVERSE, p) for i, p in enumerate(points)],
        [Obstacle("point", o, id=j) for j, o in enumerate(obstacles)],
    )
    gap = points[:, None] - obstacles[None]
    exact = np.linalg.norm(gap, axis=-1)
    np.testing.assert_allclose(res.distance, exact, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.normal, gap / exact[..., None], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.body_point, np.broadcast_to(points[:, None], gap.shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.obstacle_point, np.broadcast_to(obstacles[None], gap.shape), rtol=0, atol=1e-12)


def test_point_sphere_is_exact(lwr):
    """Point-sphere distance is |p - c| - r to 1e-12, n the unit vector, the witness on the sphere."""
    rng = np.random.default_rng(1)
    points = rng.uniform(-2, 2, (5, 3))
    centres = rng.uniform(-2, 2, (3, 3))
    radii = np.array([0.05, 0.2, 0.4])
    res = distances(
        lwr,
        [ControlPoint(f"c{i}", UNIVERSE, p) for i, p in enumerate(points)],
        [Obstacle("sphere", c, radius=r, id=j) for j, (c, r) in enumerate(zip(centres, radii, strict=True))],
    )
    gap = points[:, None] - centres[None]
    norm = np.linalg.norm(gap, axis=-1)
    np.testing.assert_allclose(res.distance, norm - radii, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.normal, gap / norm[..., None], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.obstacle_point, centres + radii[:, None] * res.normal, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("offset", "expected"),
    [
        ((0.5, 0.1, -0.05), 0.5 - 0.3),  # outside a face
        ((0.5, 0.4, 0.0), np.hypot(0.5 - 0.3, 0.4 - 0.2)),  # outside an edge
        ((0.5, -0.4, 0.3), np.linalg.norm([0.2, 0.2, 0.2])),  # outside a corner
        ((0.3, 0.0, 0.0), 0.0),  # on a face
    ],
)
def test_point_box_matches_analytic(lwr, offset, expected):
    """Point-box distance is the analytic one (face, edge, corner) to 1e-6, axis-aligned and turned."""
    centre = np.array([0.4, -0.2, 0.7])
    half = np.array([0.3, 0.2, 0.1])
    offset = np.asarray(offset)
    res = distances(lwr, [ControlPoint("c", UNIVERSE, centre + offset)], [Obstacle("box", centre, half_extents=half)])
    assert res.distance[0, 0] == pytest.approx(expected, abs=1e-6)
    # the same scene turned about the box centre
    R = random_rotation(np.random.default_rng(2))
    res = distances(
        lwr,
        [ControlPoint("c", UNIVERSE, centre + R @ offset)],
        [Obstacle("box", centre, R, half_extents=half)],
    )
    assert res.distance[0, 0] == pytest.approx(expected, abs=1e-6)


def test_capsule_sphere_matches_segment_point(lwr):
    """Capsule-sphere distance is the segment-to-centre distance minus both radii to 1e-6 at random poses."""
    rng = np.random.default_rng(3)
    for k in range(20):
        R, centre, length = random_rotation(rng), rng.uniform(-1, 1, 3), rng.uniform(0.1, 0.8)
        capsule = world_capsule("cap", centre, R, 0.07, length)
        sphere_centre = rng.uniform(-2, 2, 3)
        res = distances(lwr, [capsule], [Obstacle("sphere", sphere_centre, radius=0.1, id=k)])
        a, b = centre - 0.5 * length * R[:, 2], centre + 0.5 * length * R[:, 2]
        expected = segment_point_distance(a, b, sphere_centre) - 0.07 - 0.1
        assert res.distance[0, 0] == pytest.approx(expected, abs=1e-6)
        # fcl's own capsule-sphere distance agrees where they do not overlap
        if expected > 0:
            fcl_d = fcl_distance(
                fcl.Capsule(0.07, length),
                pin.SE3(R, centre),
                fcl.Sphere(0.1),
                pin.SE3(np.eye(3), sphere_centre),
            )
            assert res.distance[0, 0] == pytest.approx(fcl_d, abs=1e-6)


def test_point_capsule_obstacle_matches_segment_point(lwr):
    """A control point against a capsule obstacle: segment-to-point distance minus the radius (1e-12)."""
    rng = np.random.default_rng(4)
    R, centre = random_rotation(rng), np.array([0.2, 0.1, 0.5])
    obstacle = Obstacle("capsule", centre, R, radius=0.05, length=0.6)
    points = rng.uniform(-1, 1, (8, 3))
    res = distances(lwr, [ControlPoint(f"c{i}", UNIVERSE, p) for i, p in enumerate(points)], [obstacle])
    a, b = obstacle.axis_segment
    expected = [segment_point_distance(a, b, p) - 0.05 for p in points]
    np.testing.assert_allclose(res.distance[:, 0], expected, rtol=0, atol=1e-12)


def test_point_on_axis_gets_a_unit_normal(lwr):
    """A point on a capsule's axis or at a point obstacle still gets a unit normal, across the axis."""
    axis_point = np.array([0.0, 0.0, 0.1])
    res = distances(
        lwr,
        [ControlPoint("on_axis", UNIVERSE, axis_point)],
        [Obstacle("capsule", radius=0.05, length=0.6, id="cap"), Obstacle("point", axis_point, id="p")],
    )
    np.testing.assert_allclose(np.linalg.norm(res.normal, axis=-1), 1.0, atol=1e-12)
    assert res.distance[0, 0] == pytest.approx(-0.05, abs=1e-12)
    assert abs(res.normal[0, 0, 2]) < 1e-12


# ------------------------------------------------------------------ witness points
def mixed_scene() -> tuple[list, list[Obstacle]]:
    """Bodies and obstacles of every kind, apart from each other, at turned poses."""
    rng = np.random.default_rng(5)
    bodies = [
        world_capsule("cap_a", np.array([0.0, 0.0, 0.0]), random_rotation(rng), 0.06, 0.4),
        world_capsule("cap_b", np.array([0.1, -0.3, 0.2]), random_rotation(rng), 0.04, 0.2),
        ControlPoint("point_a", UNIVERSE, (0.05, 0.1, -0.1)),
    ]
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.25)
    obstacles = [
        Obstacle("point", (1.0, 0.2, 0.1), id="point"),
        Obstacle("sphere", (-0.9, 0.3, 0.4), radius=0.15, id="sphere"),
        Obstacle("box", (0.2, 1.1, -0.3), random_rotation(rng), half_extents=(0.2, 0.1, 0.3), id="box"),
        Obstacle("capsule", (0.3, -1.2, 0.5), random_rotation(rng), radius=0.1, length=0.5, id="capsule"),
        Obstacle("mesh", (-0.2, -0.3, 1.3), random_rotation(rng), mesh=mesh, id="mesh"),
    ]
    return bodies, obstacles


def test_witness_points_span_the_distance(lwr):
    """|p_body - p_obs| is the distance; n is unit and (p_body - p_obs) / d, from obstacle to body."""
    bodies, obstacles = mixed_scene()
    res = distances(lwr, bodies, obstacles)
    assert np.all(res.distance > 0.1)
    gap = res.body_point - res.obstacle_point
    np.testing.assert_allclose(np.linalg.norm(gap, axis=-1), res.distance, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(res.normal, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(gap, res.distance[..., None] * res.normal, atol=1e-6)
    # the body's witness point lies on the body's surface
    for i, body in enumerate(bodies):
        for j in range(len(obstacles)):
            if isinstance(body, Capsule):
                axis_distance = segment_point_distance(body.start, body.end, res.body_point[i, j])
                assert axis_distance == pytest.approx(body.radius, abs=1e-5)
            else:
                np.testing.assert_allclose(res.body_point[i, j], body.centre, atol=1e-12)


def test_mesh_distance_matches_the_same_box(lwr):
    """A box-shaped mesh gives the box's distances, witness points and normals."""
    rng = np.random.default_rng(6)
    R, centre, half = random_rotation(rng), np.array([0.5, -0.4, 0.2]), np.array([0.2, 0.15, 0.1])
    mesh = trimesh.creation.box(extents=2 * half)
    bodies = [
        ControlPoint("p", UNIVERSE, (1.2, 0.3, -0.4)),
        world_capsule("cap", np.array([-0.4, 0.2, 0.6]), random_rotation(rng), 0.05, 0.3),
    ]
    as_mesh = distances(lwr, bodies, [Obstacle("mesh", centre, R, mesh=mesh)])
    as_box = distances(lwr, bodies, [Obstacle("box", centre, R, half_extents=half)])
    np.testing.assert_allclose(as_mesh.distance, as_box.distance, atol=1e-5)
    np.testing.assert_allclose(as_mesh.obstacle_point, as_box.obstacle_point, atol=1e-4)
    np.testing.assert_allclose(as_mesh.normal, as_box.normal, atol=1e-4)


def test_penetration_normal_pushes_the_body_out(lwr):
    """In penetration d < 0, and moving the body by (|d| + 1 mm) along n leaves it 1 mm from the obstacle."""
    box = Obstacle("box", (0.0, 0.0, 0.0), half_extents=(0.3, 0.2, 0.25), id="box")
    sphere = Obstacle("sphere", (0.0, 0.0, 0.0), radius=0.3, id="sphere")
    capsule = Obstacle("capsule", (0.0, 0.0, 0.0), radius=0.1, length=0.5, id="capsule")
    R = random_rotation(np.random.default_rng(7))
    cases = [
        (lambda c: ControlPoint("p", UNIVERSE, c), np.array([0.1, 0.05, -0.02]), box),
        (lambda c: ControlPoint("p", UNIVERSE, c), np.array([0.1, 0.05, -0.02]), sphere),
        (lambda c: ControlPoint("p", UNIVERSE, c), np.array([0.03, 0.05, -0.02]), capsule),
        (lambda c: world_capsule("cap", c, R, 0.05, 0.3), np.array([0.2, 0.1, 0.0]), box),
        (lambda c: world_capsule("cap", c, R, 0.05, 0.3), np.array([0.2, 0.1, 0.0]), sphere),
        (lambda c: world_capsule("cap", c, R, 0.05, 0.3), np.array([0.05, 0.1, 0.0]), capsule),
    ]
    for make, centre, obstacle in cases:
        before = distances(lwr, [make(centre)], [obstacle])
        d, n = before.distance[0, 0], before.normal[0, 0]
        assert d < 0, (obstacle.id, d)
        assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
        after = distances(lwr, [make(centre + (-d + 1e-3) * n)], [obstacle])
        assert after.distance[0, 0] == pytest.approx(1e-3, abs=1e-4), obstacle.id


def test_mesh_crossing_reads_zero(lwr):
    """A capsule or point touching a mesh's surface reads 0, with a unit normal away from its centre."""
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    obstacle = Obstacle("mesh", (0.0, 0.0, 0.0), mesh=mesh)
    bodies = [
        world_capsule("cap", np.array([0.5, 0.1, 0.0]), np.eye(3), 0.05, 0.3),
        ControlPoint("p", UNIVERSE, (0.5, 0.1, 0.2)),
    ]
    res = distances(lwr, bodies, [obstacle])
    np.testing.assert_array_equal(res.distance[:, 0], 0.0)
    np.testing.assert_allclose(np.linalg.norm(res.normal, axis=-1), 1.0, atol=1e-12)
    assert np.all(res.normal[:, 0, 0] > 0.5)


# ------------------------------------------------------------------ persistence
def test_moving_an_obstacle_keeps_its_fcl_object(lwr):
    """set_pose moves the fcl object in place (same object), and the distance follows the move."""
    obstacle = Obstacle("box", (1.0, 0.0, 0.0), half_extents=(0.1, 0.1, 0.1), id="box")
    field = DistanceField([ControlPoint("p", UNIVERSE)], [obstacle])
    fcl_object = obstacle.fcl_object
    assert field.compute(lwr).distance[0, 0] == pytest.approx(0.9, abs=1e-9)
    set_pose(obstacle, (1.5, 0.0, 0.0))
    assert obstacle.fcl_object is fcl_object
    np.testing.assert_allclose(fcl_object.getTranslation(), (1.5, 0.0, 0.0))
    assert field.compute(lwr).distance[0, 0] == pytest.approx(1.4, abs=1e-9)
    R = pin.utils.rotate("z", np.pi / 4)
    set_pose(obstacle, (1.5, 0.0, 0.0), R)
    assert obstacle.fcl_object is fcl_object
    assert field.compute(lwr).distance[0, 0] == pytest.approx(1.5 - 0.1 * np.sqrt(2), abs=1e-9)


def test_set_radius_changes_the_distance(lwr):
    """A new sphere or capsule radius shows in the next distances (closed form and fcl)."""
    sphere = Obstacle("sphere", (1.0, 0.0, 0.0), radius=0.1, id="s")
    capsule = Obstacle("capsule", (0.0, 1.0, 0.0), radius=0.1, length=0.2, id="c")
    field = DistanceField([world_capsule("cap", np.zeros(3), np.eye(3), 0.05, 0.2)], [sphere, capsule])
    np.testing.assert_allclose(field.compute(lwr).distance, [[0.85, 0.85]], atol=1e-9)
    set_radius(sphere, 0.3)
    set_radius(capsule, 0.2)
    np.testing.assert_allclose(field.compute(lwr).distance, [[0.65, 0.75]], atol=1e-12)


def test_obstacles_are_added_and_removed_by_id(lwr):
    """Columns follow insertion order, duplicate ids are refused, minimum() gives D_min (eq. 22)."""
    field = DistanceField([ControlPoint("p", UNIVERSE)], [Obstacle("point", (2.0, 0, 0), id="far")])
    field.add_obstacle(Obstacle("point", (0.5, 0, 0), id="near"))
    with pytest.raises(ValueError, match="near"):
        field.add_obstacle(Obstacle("point", (0.1, 0, 0), id="near"))
    res = field.compute(lwr)
    assert res.obstacle_ids == ("far", "near")
    d_min, nearest = res.minimum()
    assert d_min[0] == pytest.approx(0.5) and nearest[0] == 1
    field.remove_obstacle("near")
    assert field.compute(lwr).distance.shape == (1, 1)
    d_min, nearest = DistanceField([ControlPoint("p", UNIVERSE)]).compute(lwr).minimum()
    assert d_min[0] == np.inf and nearest[0] == -1


# ------------------------------------------------------------------ robot capsules
def urdf_cylinders(robot: RobotModel) -> list[tuple[float, float]]:
    root = ET.parse(robot.urdf_path).getroot()
    return [
        (float(c.get("radius")), float(c.get("length"))) for col in root.iter("collision") for c in col.iter("cylinder")
    ]


def test_lwr_capsules_follow_the_urdf(lwr):
    """One capsule per collision cylinder of the LWR, with the cylinder's radius and length."""
    capsules = capsules_from_urdf(lwr)
    np.testing.assert_allclose([(c.radius, c.length) for c in capsules], urdf_cylinders(lwr), rtol=0, atol=1e-12)
    assert len(capsules) == 4


def test_lwr_upper_arm_spans_dh2_to_dh3():
    """The upper-arm capsule runs from DH frame 2's origin to DH frame 3's, at q = 0 and at a random q, both as
    the field places it (compiled, from the frame placements) and as the capsule places itself."""
    robot = load_lwr()
    capsules = {c.name: c for c in capsules_from_urdf(robot)}
    upper_arm = capsules["link3_0"]
    field = DistanceField([upper_arm])
    for q in (np.zeros(robot.nq), random_q(robot, np.random.default_rng(8))):
        robot.update(q)
        field.compute(robot)
        upper_arm.update(robot.data)
        (start,), (end,) = body_axes(field)
        for a, b in ((start, end), (upper_arm.start, upper_arm.end)):
            np.testing.assert_allclose(a, robot.data.oMf[robot.frame_id("dh2")].translation, atol=1e-12)
            np.testing.assert_allclose(b, robot.data.oMf[robot.frame_id("dh3")].translation, atol=1e-12)


def test_capsule_poses_match_pinocchio_geometry():
    """Capsule world poses equal pinocchio's geometry placements (USM, planar root, random configuration)."""
    robot = load_usm()
    rng = np.random.default_rng(9)
    q = planar_to_pin(np.concatenate((rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1.7, 1.7, 4))))
    robot.update(q)
    geom_model = pin.buildGeomFromUrdf(robot.model, str(robot.urdf_path), pin.GeometryType.COLLISION)
    geom_data = geom_model.createData()
    pin.updateGeometryPlacements(robot.model, robot.data, geom_model, geom_data)
    capsules = capsules_from_urdf(robot)
    assert len(capsules) == len(geom_model.geometryObjects) == 5
    for k, capsule in enumerate(capsules):
        capsule.update(robot.data)
        np.testing.assert_allclose(capsule.centre, geom_data.oMg[k].translation, atol=1e-12)
        np.testing.assert_allclose(capsule.rotation, geom_data.oMg[k].rotation, atol=1e-12)


MERGED_LINK_URDF = """<?xml version="1.0"?>
<robot name="merged">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0"
  iyz="0"/></inertial> </link> <joint name="fixed" type="fixed"><parent link="l1"/><child link="l2"/><origin
  xyz="0.3 0 0" rpy="0 1 0"/></joint> <link name="l2"><collision><origin xyz="0 0 0.2"/><geometry><cylinder
  radius="0.05" length="0.4"/></geometry> </collision></link>
</robot>
"""


def test_capsule_on_a_link_merged_by_a_fixed_joint(tmp_path):
    """A cylinder on a link merged into its parent by a fixed joint is placed like pinocchio's geometry."""
    path = tmp_path / "merged.urdf"
    path.write_text(MERGED_LINK_URDF)
    robot = RobotModel.from_urdf(path)
    robot.update(np.array([0.7]))
    (capsule,) = capsules_from_urdf(robot)
    capsule.update(robot.data)
    assert robot.model.frames[capsule.frame_id].name == "l2"
    expected = robot.data.oMf[capsule.frame_id] * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.2]))
    np.testing.assert_allclose(capsule.centre, expected.translation, atol=1e-12)
    np.testing.assert_allclose(capsule.rotation, expected.rotation, atol=1e-12)


# ------------------------------------------------------------------ repulsion
def test_repulsion_magnitude_shape():
    """r(0) ~ r_max for a large gamma, r(rho/2) = r_max/2, r decreases in d, and is 0 from the cutoff on."""
    r_max, rho, gamma = 0.15, 0.4, 50.0
    assert repulsion_magnitude(0.0, r_max, rho, gamma) == pytest.approx(r_max, rel=1e-15)
    assert repulsion_magnitude(rho / 2, r_max, rho, gamma) == r_max / 2
    d = np.linspace(0.0, rho, 400, endpoint=False)
    r = [repulsion_magnitude(x, r_max, rho, 5.0) for x in d]
    assert np.all(np.diff(r) < 0)
    assert [repulsion_magnitude(x, r_max, rho, gamma) for x in (rho, rho + 1e-9, 3.0)] == [0.0, 0.0, 0.0]
    assert repulsion_magnitude(0.3, r_max, rho, gamma, cutoff=0.25) == 0.0
    assert isinstance(repulsion_magnitude(0.1, r_max, rho, gamma), float)


def test_repulsion_magnitude_never_overflows():
    """A huge gamma gives r_max, r_max/2 and 0 without floating point warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = [repulsion_magnitude(x, 1.0, 0.4, 1e6) for x in (-0.1, 0.0, 0.2, 0.39)]
    assert r == [1.0, 1.0, 0.5, 0.0]


def test_repulsion_magnitude_rejects_bad_parameters():
    """rho <= 0 or gamma <= 0 raise ValueError naming the value."""
    with pytest.raises(ValueError, match="rho=0"):
        repulsion_magnitude(0.1, 1.0, 0.0, 5.0)
    with pytest.raises(ValueError, match="gamma=-1"):
        repulsion_magnitude(0.1, 1.0, 0.4, -1.0)


def test_mean_direction_with_one_and_two_obstacles():
    """With one obstacle the mean rule is the nearest rule; with two the normalised mean (eqs. 25-26)."""
    p = np.array([0.1, 0.2, 0.3])
    obstacles = np.array([[0.5, 0.2, 0.3], [0.1, -0.4, 0.6], [5.0, 5.0, 5.0]])
    gap = p - obstacles
    d = np.linalg.norm(gap, axis=-1)
    u = gap / d[:, None]
    np.testing.assert_allclose(mean_direction(d[:1], u[:1], 1.0), nearest_direction(d[:1], u[:1]), atol=1e-15)
    np.testing.assert_allclose(nearest_direction(d, u), u[0], atol=1e-15)
    mean = (u[0] + u[1]) / 2
    # the third obstacle is outside the surveillance distance and does not count
    np.testing.assert_allclose(mean_direction(d, u, 1.0), mean / np.linalg.norm(mean), atol=1e-15)
    np.testing.assert_array_equal(mean_direction(d, u, 0.1), 0.0)


def test_mean_direction_between_opposite_obstacles():
    """When the unit vectors cancel, the mean rule falls back to the nearest obstacle's direction."""
    d = np.array([0.2, 0.2 + 1e-9])
    u = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(mean_direction(d, u, 1.0), [1.0, 0.0, 0.0])


def test_repulsion_vector_per_body(lwr):
    """Eq. 27 on a field's output: r(D_min) along the mean direction, zero out of the surveillance area."""
    bodies = [ControlPoint("near", UNIVERSE, (0.0, 0.0, 0.0)), ControlPoint("far", UNIVERSE, (5.0, 0.0, 0.0))]
    obstacles = [Obstacle("point", (0.1, 0.0, 0.0), id=0), Obstacle("point", (0.0, 0.2, 0.0), id=1)]
    res = distances(lwr, bodies, obstacles)
    r = [repulsion_vector(res.distance[i], res.normal[i], 0.15, 0.4, 5.0) for i in range(2)]
    direction = np.array([-1.0, -1.0, 0.0]) / np.sqrt(2)
    np.testing.assert_allclose(r[0], repulsion_magnitude(0.1, 0.15, 0.4, 5.0) * direction, atol=1e-15)
    np.testing.assert_array_equal(r[1], 0.0)
    nearest = repulsion_vector(res.distance[0], res.normal[0], 0.15, 0.4, 5.0, rule="nearest")
    np.testing.assert_allclose(nearest, [-repulsion_magnitude(0.1, 0.15, 0.4, 5.0), 0.0, 0.0], atol=1e-15)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"kind": "point", "position": (0.0, np.nan, 0.0)}, "position.*nan"),
        ({"kind": "point", "position": (0.0, np.inf, 0.0)}, "position.*inf"),
        ({"kind": "point", "position": (0.0, 1.0)}, r"position.*\(0.0, 1.0\)"),
        ({"kind": "sphere", "radius": -0.1}, "radius.*-0.1"),
        ({"kind": "capsule", "radius": 0.1, "length": -2.0}, "length.*-2.0"),
        ({"kind": "box", "half_extents": (0.1, 0.0, 0.1)}, "half_extents.*0.0"),
        ({"kind": "box", "rotation": np.ones((3, 3)), "half_extents": (1, 1, 1)}, "rotation"),
        ({"kind": "box", "rotation": np.eye(2), "half_extents": (1, 1, 1)}, "rotation"),
        ({"kind": "cone"}, "cone"),
        ({"kind": "point", "radius": 0.2}, "radius"),
        ({"kind": "mesh", "mesh": None}, "mesh"),
    ],
)
def test_bad_obstacles_are_refused(kwargs, message):
    """Bad obstacle input raises ValueError whose message names the bad value."""
    with pytest.raises(ValueError, match=message):
        Obstacle(**kwargs)


def test_bad_moves_are_refused():
    """A NaN pose or a negative radius raises ValueError naming it and leaves the obstacle as it was."""
    obstacle = Obstacle("sphere", (1.0, 2.0, 3.0), radius=0.1)
    with pytest.raises(ValueError, match="nan"):
        set_pose(obstacle, (np.nan, 0.0, 0.0))
    with pytest.raises(ValueError, match="-1"):
        set_radius(obstacle, -1)
    np.testing.assert_array_equal(obstacle.position, (1.0, 2.0, 3.0))
    assert obstacle.radius == 0.1
    with pytest.raises(ValueError, match="radius"):
        Capsule("c", UNIVERSE, pin.SE3.Identity(), -0.5, 0.1)
    with pytest.raises(ValueError, match=r"offset.*nan"):
        ControlPoint("c", UNIVERSE, (np.nan, 0, 0))
