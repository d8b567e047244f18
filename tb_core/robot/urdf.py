"""Any fixed-base arm from a URDF: a catalogue arm by name, or a user's URDF with its end-effector frame and package
folders, checked before anything runs.

A bad description fails here with one `UrdfError` naming the file and the element: a file that does not parse or
that pinocchio cannot load, a mesh that is not found (`package://` and relative paths are resolved as ROS does), a
frame or a joint that does not exist, a robot with no movable joint. The joints a catalogue entry holds (gripper
fingers) are locked at their posture value (`pinocchio.buildReducedModel`), so the arm's joints are the
controller's.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from tb_core.robot import catalog as robot_catalog
from tb_core.robot.relative_frames import RelativeFrameRobot, add_relative_frames

log = logging.getLogger(__name__)


class UrdfError(ValueError):
    """A robot description that cannot be used, with the file and the element at fault."""


@dataclass(frozen=True)
class RobotSource:
    """Everything that rebuilds an arm's kinematic and geometry models (a catalogue arm or a user's URDF)."""

    urdf: Path
    ee: str | None = None  # None: the last link of the chain
    package_dirs: tuple[Path, ...] = ()
    srdf: Path | None = None
    posture: str | None = None
    lock: tuple[str, ...] = ()
    label: str = ""  # the catalogue name, or the URDF's file name


@dataclass(frozen=True)
class LoadedArm:
    """A checked arm: its model, its EE frame and the posture it starts near (reduced configuration)."""

    robot: RelativeFrameRobot
    ee_frame: str
    reference: np.ndarray
    source: RobotSource


def source_for(spec: str | dict) -> RobotSource:
    """The source of a scenario's `robot` value: a catalogue name, or {urdf, ee, package_dir, srdf, posture, lock}."""
    if isinstance(spec, str):
        arm = robot_catalog.arm(spec)
        root = robot_catalog.robots_dir()
        return RobotSource(
            root / arm.urdf,
            arm.ee,
            (root.parent.parent,),
            None if arm.srdf is None else root / arm.srdf,
            arm.posture,
            arm.lock,
            arm.name,
        )
    dirs = spec.get("package_dir") or []
    dirs = [dirs] if isinstance(dirs, str) else dirs
    urdf = Path(spec["urdf"]).expanduser()
    return RobotSource(
        urdf,
        spec.get("ee"),
        tuple(Path(d).expanduser() for d in dirs),
        None if spec.get("srdf") is None else Path(spec["srdf"]).expanduser(),
        spec.get("posture"),
        tuple(spec.get("lock") or ()),
        urdf.name,
    )


# ------------------------------------------------------------------ meshes
def resolve_mesh(filename: str, urdf_dir: Path, package_dirs: tuple[Path, ...]) -> Path | None:
    """The file a URDF mesh reference names: `package://pkg/rest` in a package folder (one that contains `pkg`,
    or `pkg` itself), `file://` paths, and paths relative to the URDF's folder; None when no file is there."""
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://") :].partition("/")
        for d in package_dirs:
            for candidate in (d / package / rest, d / rest if d.name == package else None):
                if candidate is not None and candidate.is_file():
                    return candidate
        return None
    path = Path(filename[len("file://") :] if filename.startswith("file://") else filename)
    path = path if path.is_absolute() else urdf_dir / path
    return path if path.is_file() else None


def _pinocchio_package_dirs(source: RobotSource) -> list[str]:
    """Folders pinocchio searches for `package://pkg/...` (it wants the folder that contains pkg)."""
    dirs = []
    for d in source.package_dirs:
        dirs += [str(d), str(d.parent)]
    return dirs


def _check_meshes(source: RobotSource, root: ET.Element) -> None:
    for link in root.iter("link"):
        for part in ("visual", "collision"):
            for element in link.findall(part):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                filename = mesh.get("filename", "")
                if resolve_mesh(filename, source.urdf.parent, source.package_dirs) is None:
                    where = ", ".join(str(d) for d in source.package_dirs) or "no --package-dir given"
                    raise UrdfError(
                        f"{source.urdf}: link {link.get('name')!r}: {part} mesh {filename!r} not found "
                        f"(package folders: {where})"
                    )


# ------------------------------------------------------------------ loading
@lru_cache(maxsize=16)
def _parsed(source: RobotSource) -> tuple[pin.Model, np.ndarray, list[int]]:
    """The full model, the posture (full configuration) and the ids of the joints to lock; every check but the
    EE frame's."""
    path = source.urdf
    if not path.is_file():
        raise UrdfError(f"{path}: no such URDF file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise UrdfError(f"{path}: not valid XML: {exc}") from None
    if root.tag != "robot":
        raise UrdfError(f"{path}: the root element is <{root.tag}>, not <robot>")
    _check_meshes(source, root)
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise UrdfError(f"{path}: pinocchio cannot load it: {exc}") from None
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != joint.nv:
            raise UrdfError(
                f"{path}: joint {model.names[j]!r} is continuous ({joint.shortname()}): only revolute and "
                "prismatic joints with limits are supported"
            )
    q = pin.neutral(model)
    if source.posture is not None:
        if source.srdf is None or not source.srdf.is_file():
            raise UrdfError(f"{path}: posture {source.posture!r} needs an SRDF file, got {source.srdf}")
        pin.loadReferenceConfigurations(model, str(source.srdf), False)
        if source.posture not in model.referenceConfigurations:
            raise UrdfError(
                f"{source.srdf}: no group_state {source.posture!r}; states are "
                f"{list(model.referenceConfigurations.keys())}"
            )
        q = np.array(model.referenceConfigurations[source.posture])
    missing = [name for name in source.lock if not model.existJointName(name)]
    if missing:
        raise UrdfError(f"{path}: joint {missing[0]!r} to hold does not exist; joints are {list(model.names)[1:]}")
    lock = [model.getJointId(name) for name in source.lock]
    if model.nv - sum(model.joints[j].nv for j in lock) == 0:
        raise UrdfError(f"{path}: robot {model.name!r} has no movable joint")
    return model, np.clip(q, model.lowerPositionLimit, model.upperPositionLimit), lock


def load_arm(spec: str | dict | RobotSource) -> LoadedArm:
    """A checked arm from a catalogue name, a scenario's robot table or a source; a UrdfError names what is wrong."""
    source = spec if isinstance(spec, RobotSource) else source_for(spec)
    full, q_full, lock = _parsed(source)
    model = pin.buildReducedModel(full, lock, q_full) if lock else full.copy()
    ee = source.ee if source.ee is not None else _last_link(model)
    if not model.existFrame(ee):
        links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
        raise UrdfError(f"{source.urdf}: unknown frame {ee!r} for the end effector; links are {links}")
    try:
        ee_id = model.getFrameId(ee)
    except ValueError:  # a link and a joint of that name
        raise UrdfError(f"{source.urdf}: frame name {ee!r} is ambiguous (a link and a joint share it)") from None
    if model.frames[ee_id].parentJoint == 0:
        raise UrdfError(f"{source.urdf}: the end-effector frame {ee!r} is on the base: no joint moves it")
    # every link's frame relative to its non-adjacent ancestors, for the self distances' Jacobians
    robot = RelativeFrameRobot(
        model, add_relative_frames(model), name=source.label or model.name, urdf_path=source.urdf
    )
    robot.source = source
    reference = np.array([q_full[full.joints[full.getJointId(model.names[j])].idx_q] for j in range(1, model.njoints)])
    return LoadedArm(robot, ee, reference, source)


def _last_link(model: pin.Model) -> str:
    return next(f.name for f in reversed(model.frames) if f.type == pin.FrameType.BODY)


def geometry_model(source: RobotSource, kind: pin.GeometryType) -> pin.GeometryModel:
    """The arm's collision or visual geometry on its (reduced) model, meshes resolved."""
    full, q_full, lock = _parsed(source)
    geom = pin.buildGeomFromUrdf(full, str(source.urdf), kind, package_dirs=_pinocchio_package_dirs(source))
    if not lock:
        return geom
    _, reduced = pin.buildReducedModel(full, [geom], lock, q_full)
    return reduced[0]
