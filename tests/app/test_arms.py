"""Arms from URDFs (the catalogue's Panda and UR5, headless): the arm-teleop scenarios follow, keep the joint limits
and keep obstacles away from every link; collision shapes and their distance bound; bad URDFs fail clearly."""

from __future__ import annotations

import copy
import os

import fcl
import numpy as np
import pinocchio as pin
import pytest
import trimesh
from support.models import random_q

from app import cli
from app.ui.robot_meshes import FACES_PER_MESH, load_visuals, urdf_visuals, visual_mesh
from tb_core.collision.link_shapes import collision_shapes, distance
from tb_core.collision.obstacles import Obstacles
from tb_core.collision.self_collision import CONTACT_DISTANCE, self_collision_pairs
from tb_core.collision.shape_proximity import ShapeProximity
from tb_core.robot import catalog as robot_catalog
from tb_core.robot.urdf import UrdfError, geometry_model, load_arm
from tb_core.scenario import files as scenarios
from tb_core.scenario.simulation import Simulation

ARMS = ["panda", "ur5"]
CONTROLLERS = ["tpm-paper", "set-based"]
FOREARM = {"panda": ("panda_link4", "panda_link5"), "ur5": ("forearm_link", "wrist_1_link")}
RADIUS = 0.03  # m, the obstacle spheres


def arm_sim(name: str, controller: str, *, obstacles: bool = False) -> Simulation:
    sim = scenarios.load(f"{name}-teleop")
    sim.set_params({"controller": controller})
    if not obstacles:
        for ob in sim.obstacle_list():
            sim.remove_obstacle(ob["id"])
    return sim


def link_distances(shapes: list, robot: object, centre: np.ndarray, radius: float) -> list[float]:
    """python-fcl's distance from a sphere to every moving link's shape, each pair computed (no bound)."""
    sphere = fcl.CollisionObject(fcl.Sphere(radius), fcl.Transform(centre))
    out = []
    for shape in shapes:
        if shape.moving:
            shape.place(robot.placements[shape.frame_id])  # type: ignore[attr-defined]
            d = fcl.distance(shape.fcl_object, sphere, fcl.DistanceRequest(), fcl.DistanceResult())
            if d < 0:  # a penetration: its depth
                d = fcl.distance(
                    shape.fcl_object, sphere, fcl.DistanceRequest(enable_signed_distance=True), fcl.DistanceResult()
                )
            out.append(d)
    return out


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", ARMS)
def test_ee_reaches_a_reachable_target(name: str, controller: str) -> None:
    """A target the EE has at another configuration near the initial one is reached to 2 mm within 4 s."""
    sim = arm_sim(name, controller)
    robot = sim.robot
    q1 = sim.q.copy()
    q1[:4] += np.array([0.3, -0.25, 0.2, 0.25])[: min(4, len(q1))]
    robot.update(q1)
    target = robot.frame(sim.controller.ee_frame_id).position.copy()
    sim.set_target(target)
    sim.run(4000)
    assert np.linalg.norm(sim.status().ee_position - target) < 2e-3


@pytest.mark.parametrize("name", ARMS)
def test_joint_limits_hold_with_targets_outside_the_workspace(name: str) -> None:
    """Set-based controller, 20 s of targets 2 m away in ten directions (the reach shell turns them into stretched
    or folded postures): no joint ever leaves its URDF limits, even without the saturation stage (the set-based
    joint-limit tasks alone hold them), and some joint does come within 0.15 rad of a limit."""
    config = scenarios.load_config(f"{name}-teleop")
    config["controller"] = "set-based"
    config["obstacles"] = []
    config["controllers"]["set-based"]["saturation"] = None  # the stage would hold the limits by itself
    sim = scenarios.build(config)
    lower, upper = sim.robot.model.lowerPositionLimit, sim.robot.model.upperPositionLimit
    task = sim.controller.by_name["position"].task
    rng = np.random.default_rng(5)
    directions = rng.normal(size=(10, 3))
    directions[0] = (0.0, 0.0, -1.0)  # down through the base
    closest = np.inf
    for direction in directions:
        task.set_desired(2.0 * direction / np.linalg.norm(direction))
        for _ in range(2000):
            sim.step()
            assert np.all(sim.q >= lower) and np.all(sim.q <= upper), f"q {sim.q.tolist()} outside the limits"
            closest = min(closest, float(np.min(np.minimum(sim.q - lower, upper - sim.q))))
    assert closest < 0.15


def _forearm_side(sim: Simulation, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The forearm's middle and a horizontal direction across it, at the current configuration."""
    robot = sim.robot
    robot.update(sim.q)
    a, b = (robot.data.oMf[robot.frame_id(f)].translation.copy() for f in FOREARM[name])
    side = np.cross(b - a, (0.0, 0.0, 1.0))
    return 0.5 * (a + b), side / np.linalg.norm(side)


@pytest.mark.parametrize("name", ARMS)
def test_sphere_pushed_into_the_forearm_never_touches_a_link(name: str) -> None:
    """TPM paper's controller: a sphere pushed at 0.15 m/s from 0.3 m to the middle of the forearm (and held there
    1 s) never touches any link: the relaxed avoidance (eq. 29), in the stack below eps2, moves the arm out of its
    way (python-fcl distances of every link, not the controller's own)."""
    sim = arm_sim(name, "tpm-paper")
    shapes = collision_shapes(sim.robot.source, sim.robot)
    mid, side = _forearm_side(sim, name)
    oid = sim.add_obstacle(mid + 0.3 * side, RADIUS)
    lowest = np.inf
    for k in range(3001):
        if k % 10 == 0:
            centre = mid + max(0.0, 0.3 - 0.3 * k / 2000) * side
            sim.move_obstacle(oid, centre, None)
            sim.robot.update(sim.q)
            lowest = min(lowest, *link_distances(shapes, sim.robot, centre, RADIUS))
        sim.step()
    assert lowest > 0.0


@pytest.mark.parametrize("name", ARMS)
def test_set_based_avoidance_keeps_eps1_from_every_link(name: str) -> None:
    """Set-based controller: the target dragged (0.14 m/s) 0.35 m across a sphere 0.15 m beside the forearm: the
    distance from the sphere to every link stays at or above eps1 (to 5 mm: the braking of the saturation stage and
    fcl's tolerance), and the arm does come to the bound (within 1 cm of eps1)."""
    sim = arm_sim(name, "set-based")
    shapes = collision_shapes(sim.robot.source, sim.robot)
    eps1 = sim.controller.avoidance.entry.eps1  # type: ignore[union-attr]
    mid, side = _forearm_side(sim, name)
    centre = mid + 0.15 * side
    sim.add_obstacle(centre, RADIUS)
    ee = sim.status().ee_position
    lowest = np.inf
    for k in range(4000):
        if k % 10 == 0:
            sim.set_target(ee + 0.35 * side * min(1.0, k / 2500))
            sim.robot.update(sim.q)
            lowest = min(lowest, *link_distances(shapes, sim.robot, centre, RADIUS))
        sim.step()
    assert eps1 - 5e-3 <= lowest < eps1 + 0.01


@pytest.mark.parametrize("name", ARMS)
def test_distance_bound_finds_the_nearest_pair(name: str) -> None:
    """The bounded search (fcl only where a bounding sphere can beat the best) returns the minimum over every
    (link, obstacle) pair computed by fcl, at random configurations and obstacles, with fewer fcl calls."""
    arm = load_arm(name)
    robot = arm.robot
    shapes = collision_shapes(arm.source, robot)
    proximity = ShapeProximity(collision_shapes(arm.source, robot), robot.frame_id(arm.ee_frame), self_collision=False)
    rng = np.random.default_rng(2)
    pairs = 0
    for _ in range(20):
        robot.update(random_q(robot, rng))
        obstacles = Obstacles()
        for _ in range(3):
            obstacles.add(rng.uniform(-0.6, 0.6, 3) + np.array([0.0, 0.0, 0.4]), 0.03)
        found = proximity.measure(robot, obstacles, 0.15, 0.1, True)
        every = [
            d
            for c, r in zip(obstacles.centres, obstacles.radii, strict=True)
            for d in link_distances(shapes, robot, c, float(r))
        ]
        pairs += len(every)
        assert found.d_minimal == pytest.approx(min(every), abs=1e-6)
        np.testing.assert_allclose(
            np.linalg.norm(found.witness - found.witness_obstacle), abs(found.d_minimal), atol=1e-5
        )
    assert proximity.fcl_calls < pairs / 2


def test_collision_shapes_are_primitives_and_hulls() -> None:
    """The Panda's finger boxes stay fcl boxes and its link meshes become fcl convex hulls of their vertices: the
    hull is convex, holds every vertex of the link's mesh, and fcl's distance from a point 2 cm above its top vertex
    is 2 cm."""
    arm = load_arm("panda")
    shapes = {s.name: s for s in collision_shapes(arm.source, arm.robot)}
    node = {
        kind: fcl.CollisionObject(geometry).getNodeType()
        for kind, geometry in (("box", fcl.Box(1, 1, 1)), ("convex", _unit_hull()))
    }
    assert shapes["panda_leftfinger_0"].fcl_object.getNodeType() == node["box"]
    hull = shapes["panda_link4_0"]
    assert hull.fcl_object.getNodeType() == node["convex"]
    assert hull.mesh.is_convex
    source = trimesh.load(next(g for g in _collision_meshes(arm) if g.name == "panda_link4_0").meshPath, force="mesh")
    plane_offsets = np.einsum("ij,ij->i", hull.mesh.face_normals, hull.mesh.vertices[hull.mesh.faces[:, 0]])
    assert np.all(source.vertices @ hull.mesh.face_normals.T <= plane_offsets + 1e-9)
    top = hull.mesh.vertices[np.argmax(hull.mesh.vertices[:, 2])]
    hull.fcl_object.setTransform(fcl.Transform())
    probe = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform(top + np.array([0.0, 0.0, 0.02])))
    d = fcl.distance(hull.fcl_object, probe, fcl.DistanceRequest(), fcl.DistanceResult())
    assert d == pytest.approx(0.02, abs=1e-6)


def _unit_hull() -> fcl.Convex:
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    return fcl.Convex(box.vertices, len(box.faces), np.hstack([np.full((len(box.faces), 1), 3), box.faces]).ravel())


def _collision_meshes(arm: object) -> list:
    return list(geometry_model(arm.source, pin.GeometryType.COLLISION).geometryObjects)  # type: ignore[attr-defined]


# ------------------------------------------------------------------ bring your own URDF
ARM_URDF = """<robot name="two">
  <link name="base"/>
  <link name="upper">{upper}</link>
  <link name="lower"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="2" effort="1"/></joint>
  <joint name="j2" type="{j2}"><parent link="upper"/><child link="lower"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="2" effort="1"/></joint>
  <link name="tip"/>
  <joint name="wrist" type="fixed"><parent link="lower"/><child link="tip"/><origin xyz="0.3 0 0"/></joint>
</robot>
"""


def write_urdf(tmp_path, upper: str = "", j2: str = "revolute", name: str = "two.urdf"):
    path = tmp_path / name
    path.write_text(ARM_URDF.format(upper=upper, j2=j2))
    return path


def mesh_element(filename: str, part: str = "collision") -> str:
    return f'<{part}><geometry><mesh filename="{filename}"/></geometry></{part}>'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("<robot name='x'><link name='a'>", r"bad\.urdf: not valid XML: .*line 1"),
        ("<robt name='x'/>", r"bad\.urdf: the root element is <robt>, not <robot>"),
        (
            "<robot name='x'><link name='a'/><joint name='j' type='revolute'><parent link='a'/><child link='b'/>"
            "<axis xyz='0 0 1'/><limit lower='-1' upper='1' velocity='1' effort='1'/></joint></robot>",
            r"bad\.urdf: pinocchio cannot load it",
        ),
        (
            "<robot name='x'><link name='a'/><link name='b'/><joint name='j' type='fixed'><parent link='a'/>"
            "<child link='b'/></joint></robot>",
            r"bad\.urdf: robot 'x' has no movable joint",
        ),
    ],
)
def test_a_bad_urdf_names_the_file_and_the_element(tmp_path, text: str, message: str) -> None:
    """A URDF that is not XML, not a robot, that pinocchio cannot load or that has no movable joint: one
    UrdfError naming the file and what is wrong."""
    (tmp_path / "bad.urdf").write_text(text)
    with pytest.raises(UrdfError, match=message):
        load_arm({"urdf": str(tmp_path / "bad.urdf")})


def test_a_missing_mesh_and_an_unknown_frame_are_named(tmp_path) -> None:
    """A mesh that no package folder or relative path holds names its link and reference; an unknown EE frame is
    named with the links there are; a missing file is named."""
    path = write_urdf(tmp_path, mesh_element("package://nopkg/meshes/arm.stl", "visual"))
    with pytest.raises(
        UrdfError,
        match=r"two\.urdf: link 'upper': visual mesh 'package://nopkg/meshes/arm\.stl' "
        r"not found \(package folders: no --package-dir given\)",
    ):
        load_arm({"urdf": str(path)})
    path = write_urdf(tmp_path, name="ok.urdf")
    with pytest.raises(UrdfError, match=r"ok\.urdf: unknown frame 'hand' for the end effector; links are \[.*'tip'"):
        load_arm({"urdf": str(path), "ee": "hand"})
    with pytest.raises(UrdfError, match=r"nothere\.urdf: no such URDF file"):
        load_arm({"urdf": str(tmp_path / "nothere.urdf")})


def test_serve_refuses_a_bad_urdf_before_starting(tmp_path, capsys) -> None:
    """`tb-demo serve --urdf` with an unknown --ee frame exits with 2 and the loader's message, serving nothing."""
    path = write_urdf(tmp_path)
    before = os.environ.get(scenarios.EXTRA_DIRS_ENV)
    try:
        code = cli.main(["serve", "--urdf", str(path), "--ee", "hand", "--port", "1"])
    finally:
        _restore_env(before)
    assert code == 2
    assert "two.urdf: unknown frame 'hand'" in capsys.readouterr().err


def _restore_env(value: str | None) -> None:
    if value is None:
        os.environ.pop(scenarios.EXTRA_DIRS_ENV, None)
    else:
        os.environ[scenarios.EXTRA_DIRS_ENV] = value


def test_package_and_relative_mesh_paths_resolve_and_the_arm_runs(tmp_path) -> None:
    """`package://pkg/...` resolves in a --package-dir (the folder holding pkg, or pkg itself) and a relative path
    in the URDF's folder; the arm-teleop scenario `serve --urdf` writes for it builds and steps, its hull among the
    avoidance's shapes."""
    (tmp_path / "pkg" / "meshes").mkdir(parents=True)
    trimesh.creation.box((0.08, 0.08, 0.4)).apply_translation((0, 0, 0.2)).export(tmp_path / "pkg/meshes/arm.stl")
    upper = mesh_element("package://pkg/meshes/arm.stl") + mesh_element("pkg/meshes/arm.stl", "visual")
    path = write_urdf(tmp_path, upper)
    for folder in (tmp_path, tmp_path / "pkg"):
        arm = load_arm({"urdf": str(path), "package_dir": [str(folder)], "ee": "tip"})
        assert [s.name for s in collision_shapes(arm.source, arm.robot)] == ["upper_0"]
    before = os.environ.get(scenarios.EXTRA_DIRS_ENV)
    try:
        name = cli._urdf_scenario(path, None, [tmp_path])  # the EE: the last link, tip
        sim = scenarios.load(name)
        for _ in range(20):
            sim.step()
        assert np.all(np.isfinite(sim.q))
    finally:
        _restore_env(before)


# ------------------------------------------------------------------ the catalogue
def test_robots_lists_the_catalogue_or_says_how_to_install_it(capsys, monkeypatch) -> None:
    """`tb-demo robots` lists every arm with its EE frame; without example-robot-data it says how to install it,
    and loading a catalogue scenario raises a LookupError saying the same."""
    assert cli.main(["robots"]) == 0
    out = capsys.readouterr().out
    for arm in robot_catalog.ARMS.values():
        assert arm.name in out and arm.ee in out
    monkeypatch.setattr(robot_catalog, "share_dir", lambda: None)
    assert cli.main(["robots"]) == 0
    assert "not installed" in capsys.readouterr().out and "tb-demo[robots]" in robot_catalog.INSTALL_HINT
    with pytest.raises(LookupError, match=r"pip install 'tb-demo\[robots\]'"):
        load_arm("ur5")


def test_arm_teleop_derives_a_sensible_scenario() -> None:
    """The derived scenario starts inside the joint limits (margin kept), its target is the EE's initial position
    inside the reach shell, and its obstacles are clear of every link at the start."""
    for name in ARMS:
        config = scenarios.load_config(f"{name}-teleop")
        sim = scenarios.build(copy.deepcopy(config))
        model = sim.robot.model
        assert np.all(sim.q0 > model.lowerPositionLimit + 0.05) and np.all(sim.q0 < model.upperPositionLimit - 0.05)
        status = sim.status()
        np.testing.assert_allclose(status.target_position, status.ee_position, atol=1e-3)
        reach = config["controllers"]["tpm-paper"]["stack"][0]["reach"]
        assert reach["r_min"] < np.linalg.norm(status.ee_position - reach["center"]) < reach["r_max"]
        assert len(config["obstacles"]) == 3
        sim.robot.update(sim.q)
        shapes = collision_shapes(sim.robot.source, sim.robot)
        clearance = [
            d
            for ob in sim.obstacle_list()
            for d in link_distances(shapes, sim.robot, np.asarray(ob["position"]), ob["radius"])
        ]
        assert min(clearance) > 0.15


# ------------------------------------------------------------------ self-collision
# targets that fold each arm into itself, found by a sweep (8 directions from the shoulder on the reach shell's
# inner radius, dragged at 0.1 m/s, set-based controller without the self pairs): the ones the arm reaches by
# folding (the Panda's fingers onto its base, the UR5's wrist onto its forearm) without whirling through its wrist
FOLDING = {"panda": (0.29, 0.0, -0.96), "ur5": (-0.71, 0.0, 0.71)}


def self_distances(shapes: list, robot: object, pairs: tuple) -> float:
    """python-fcl's smallest distance over the measured self pairs, each pair computed (no bound)."""
    by_name = {s.name: s for s in shapes}
    for shape in shapes:
        shape.place(robot.placements[shape.frame_id])  # type: ignore[attr-defined]
    result = fcl.DistanceResult()
    return min(distance(by_name[a].fcl_object, by_name[b].fcl_object, result) for a, b in pairs)


@pytest.mark.parametrize("name", ARMS)
def test_self_pairs_leave_out_adjacent_links_and_those_in_contact_at_the_reference(name: str) -> None:
    """Every pair of shapes on two bodies is either measured or left out with its reason; "adjacent" pairs are on
    a body and its parent, "default" pairs are within CONTACT_DISTANCE at the reference posture, and every measured
    pair is farther apart than that there and on bodies that are neither the same nor adjacent."""
    arm = load_arm(name)
    robot, model = arm.robot, arm.robot.model
    shapes = {s.name: s for s in collision_shapes(arm.source, robot)}
    chosen = self_collision_pairs(arm.source)
    assert len(chosen.pairs) + len(chosen.excluded) == len(shapes) * (len(shapes) - 1) // 2
    assert {r for *_, r in chosen.excluded} <= {"same body", "adjacent", "default"}
    robot.update(arm.reference)
    for a, b, reason in chosen.excluded:
        ja, jb = shapes[a].joint_id, shapes[b].joint_id
        if reason == "adjacent":
            assert model.parents[ja] == jb
        if reason == "default":
            assert self_distances(list(shapes.values()), robot, ((a, b),)) < CONTACT_DISTANCE
    for a, b in chosen.pairs:
        ja, jb = shapes[a].joint_id, shapes[b].joint_id
        assert jb in model.supports[ja] and model.parents[ja] != jb and ja != jb
    assert self_distances(list(shapes.values()), robot, chosen.pairs) >= CONTACT_DISTANCE
    assert any(r == "adjacent" for *_, r in chosen.excluded)


@pytest.mark.parametrize("name", ARMS)
def test_self_distance_jacobian_matches_finite_differences(name: str) -> None:
    """At random configurations, the nearest self pair's relaxed-avoidance row n^T J on its relative frame equals
    n^T (J_a(p_a) - J_b(p_b)) of the two witness points, and the central differences of fcl's distance of that
    pair (where the distance is smooth: forward and backward differences agree)."""
    arm = load_arm(name)
    robot = arm.robot
    shapes = collision_shapes(arm.source, robot)
    proximity = ShapeProximity(shapes, robot.frame_id(arm.ee_frame))
    pairs = self_collision_pairs(arm.source).pairs
    by_name = {s.name: s for s in shapes}
    rng = np.random.default_rng(3)
    h, checked = 1e-6, 0
    for _ in range(25):
        q = random_q(robot, rng)
        robot.update(q)
        found = proximity.measure(robot, Obstacles(), 0.15, 0.1, True)
        if found.d_minimal < 0.005:  # in contact: the normal is the centres' direction, not the gradient
            continue
        _, J, _ = robot.point(found.frame_id, found.offset_local)
        row = found.normal @ J
        a, b = (by_name[n] for n in min(pairs, key=lambda p: self_distances(shapes, robot, (p,))))
        J_a = robot.point(a.frame_id, _local(robot, a.frame_id, found.witness))[1]
        J_b = robot.point(b.frame_id, _local(robot, b.frame_id, found.witness_obstacle))[1]
        np.testing.assert_allclose(row, found.normal @ (J_a - J_b), atol=1e-12)

        def d(dq: np.ndarray, q: np.ndarray = q, a: object = a, b: object = b) -> float:
            robot.update(q + dq)
            return self_distances(shapes, robot, ((a.name, b.name),))  # type: ignore[attr-defined]

        d0 = d(np.zeros_like(q))
        forward = np.array([(d(h * e) - d0) / h for e in np.eye(len(q))])
        backward = np.array([(d0 - d(-h * e)) / h for e in np.eye(len(q))])
        if np.abs(forward - backward).max() > 1e-4:  # a face or an edge of a hull changes here: not smooth
            continue
        np.testing.assert_allclose(row, 0.5 * (forward + backward), atol=2e-5)
        checked += 1
    assert checked >= 10


def _local(robot: object, frame_id: int, point: np.ndarray) -> np.ndarray:
    row = robot.placements[frame_id]  # type: ignore[attr-defined]
    return row[:9].reshape(3, 3) @ (point - row[9:12])


def _fold(name: str, controller: str, self_collision: bool, direction: np.ndarray | None = None) -> float:
    """No obstacles: the target dragged at 0.1 m/s from the EE to `direction` (FOLDING[name] unless given) on the
    reach shell's inner radius and held 1 s; the smallest measured-pair distance over the run (fcl, every pair)."""
    sim = arm_sim(name, controller)
    robot = sim.robot
    if not self_collision:
        # the distances without the self pairs, kept by the controller when it configures its step again
        sim.controller.distances = ShapeProximity(
            collision_shapes(robot.source, robot), sim.controller.ee_frame_id, self_collision=False
        )
        sim.controller.configure(sim.controller.config)
    reach = sim.controller.by_name["position"].entry.reach
    direction = np.asarray(FOLDING[name] if direction is None else direction, dtype=float)
    direction = direction / np.linalg.norm(direction)
    target = np.asarray(reach.center) + reach.r_min * direction
    ee = sim.status().ee_position
    seconds = float(np.linalg.norm(target - ee)) / 0.1
    shapes, pairs = collision_shapes(robot.source, robot), self_collision_pairs(robot.source).pairs
    lowest = np.inf
    for k in range(int((seconds + 1.0) / sim.dt)):
        if k % 10 == 0:
            sim.set_target(ee + (target - ee) * min(1.0, k * sim.dt / seconds))
            robot.update(sim.q)
            lowest = min(lowest, self_distances(shapes, robot, pairs))
        sim.step()
    return lowest


@pytest.mark.parametrize("name", ARMS)
def test_set_based_self_collision_keeps_eps1_between_links(name: str) -> None:
    """Set-based controller, a target that folds the arm into itself: every measured self pair stays at or above
    eps1 (to 5 mm: the braking of the saturation stage and fcl's tolerance) over the run, while the same run
    without the self pairs brings some pair more than 5 mm below eps1."""
    eps1 = scenarios.load_config(f"{name}-teleop")["controllers"]["set-based"]["stack"][1]["eps1"]
    assert _fold(name, "set-based", self_collision=True) >= eps1 - 5e-3
    assert _fold(name, "set-based", self_collision=False) < eps1 - 5e-3


@pytest.mark.slow
@pytest.mark.parametrize("name", ARMS)
def test_set_based_self_collision_holds_in_eight_folding_directions(name: str) -> None:
    """Set-based controller, the target dragged at 0.1 m/s to eight points of the reach shell's inner radius (the
    folding direction turned about the vertical in steps of 45 degrees): every measured self pair stays at or above
    eps1 - 5 mm in every run."""
    eps1 = scenarios.load_config(f"{name}-teleop")["controllers"]["set-based"]["stack"][1]["eps1"]
    fold = np.asarray(FOLDING[name], dtype=float)
    lowest = {}
    for k in range(8):
        c, s = np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)
        direction = np.array([c * fold[0] - s * fold[1], s * fold[0] + c * fold[1], fold[2]])
        lowest[45 * k] = _fold(name, "set-based", self_collision=True, direction=direction)
    assert min(lowest.values()) >= eps1 - 5e-3, f"{name}: the smallest self distance per direction (deg): {lowest}"


def test_tpm_self_collision_keeps_the_ur5_wrist_off_its_forearm() -> None:
    """TPM paper's controller, the UR5's folding target: the relaxed avoidance (eq. 29) of the nearest self pair,
    in the stack below eps2, keeps every measured pair from touching, while without the self pairs the wrist goes
    into the forearm. (On the Panda's folding target this controller does not bring any pair into contact even
    without the self pairs, so that run could not fail.)"""
    assert _fold("ur5", "tpm-paper", self_collision=True) > 0.0
    assert _fold("ur5", "tpm-paper", self_collision=False) < 0.0


@pytest.mark.parametrize("name", ARMS)
def test_page_visuals_sit_where_pinocchio_places_them(name: str) -> None:
    """The page's own reading of the URDF's visuals (app/ui/robot_meshes.py, off viser's loop) gives as many
    visuals as pinocchio's visual GeometryModel, each at the pose `updateGeometryPlacements` gives it."""
    arm = load_arm(name)
    robot = arm.robot
    drawn = load_visuals(arm.source, robot)
    geom = geometry_model(arm.source, pin.GeometryType.VISUAL)
    geom_data = geom.createData()
    robot.update(random_q(robot, np.random.default_rng(1)))
    pin.updateGeometryPlacements(robot.model, robot.data, geom, geom_data)
    mine = drawn.placements(robot)
    assert len(mine) == geom.ngeoms == len(drawn.meshes)
    for ours, theirs in zip(mine, geom_data.oMg, strict=True):
        np.testing.assert_allclose(ours.homogeneous, theirs.homogeneous, atol=1e-12)


def test_decimated_panda_meshes_keep_their_surface() -> None:
    """The browser's decimated meshes (about FACES_PER_MESH faces each) keep the surface of the Panda's mesh files
    to 15 % (decimating the Collada files' unmerged triangles used to drop nine tenths of it)."""
    arm = load_arm("panda")
    for visual in urdf_visuals(arm.source):
        assert visual.path is not None
        drawn = visual_mesh(visual)
        assert len(drawn.faces) < 2 * FACES_PER_MESH
        assert drawn.area == pytest.approx(trimesh.load(str(visual.path), force="mesh").area, rel=0.15)
