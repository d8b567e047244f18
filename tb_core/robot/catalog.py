"""The arms of `example-robot-data` (the optional extra `tb-demo[robots]`): where each URDF is, its end-effector
frame, the joints held still (grippers) and the SRDF posture it starts from.

The package is a data wheel (cmeel layout): its URDFs name their meshes `package://example-robot-data/...`, resolved
against `<prefix>/share`. Nothing here loads a robot; `tb_core.robot.urdf` does.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from pathlib import Path

DISTRIBUTION = "example-robot-data"
INSTALL_HINT = "pip install 'tb-demo[robots]' (or: pip install example-robot-data pycollada)"


class RobotsNotInstalledError(LookupError, ValueError):
    """The robots extra is missing: a lookup that failed, and a request (a scenario, a robot) the caller can be
    refused, as any bad value is."""


@dataclass(frozen=True)
class CatalogArm:
    """One arm of the package: paths relative to its `robots/` folder."""

    name: str
    description: str
    urdf: str
    ee: str
    srdf: str | None = None
    posture: str | None = None  # the SRDF group_state the arm starts near
    lock: tuple[str, ...] = ()  # joints held at their posture value (gripper fingers)


ARMS: dict[str, CatalogArm] = {
    arm.name: arm
    for arm in (
        CatalogArm(
            "panda",
            "Franka Emika Panda, 7 joints, hand held closed",
            "panda_description/urdf/panda.urdf",
            "panda_hand_tcp",
            "panda_description/srdf/panda.srdf",
            "default",
            ("panda_finger_joint1", "panda_finger_joint2"),
        ),
        CatalogArm(
            "ur5",
            "Universal Robots UR5, 6 joints",
            "ur_description/urdf/ur5_robot.urdf",
            "tool0",
            "ur_description/srdf/ur5.srdf",
        ),
        CatalogArm(
            "xarm7",
            "UFactory xArm 7, 7 joints",
            "xarm_description/urdf/xarm7.urdf",
            "link_eef",
            "xarm_description/srdf/xarm7.srdf",
            "hold-up",
        ),
        CatalogArm(
            "z1",
            "Unitree Z1, 6 joints, gripper held",
            "z1_description/urdf/z1.urdf",
            "link06",
            "z1_description/srdf/z1.srdf",
            "arm_up",
            ("jointGripper",),
        ),
    )
}


def share_dir() -> Path | None:
    """`<prefix>/share` of the installed package (the folder `package://example-robot-data` resolves in), or None
    when the extra is not installed."""
    try:
        dist = importlib.metadata.distribution(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        return None
    share = Path(str(dist.locate_file("cmeel.prefix/share")))
    return share if (share / DISTRIBUTION / "robots").is_dir() else None


def robots_dir() -> Path:
    """The package's `robots/` folder; RobotsNotInstalledError, saying how to install it, when it is missing."""
    share = share_dir()
    if share is None:
        raise RobotsNotInstalledError(f"the robots of {DISTRIBUTION} are not installed: {INSTALL_HINT}")
    return share / DISTRIBUTION / "robots"


def arm(name: str) -> CatalogArm:
    """The catalogue entry of an arm; a KeyError naming the known ones."""
    if name not in ARMS:
        raise KeyError(f"unknown robot {name!r}; catalogue robots are {', '.join(ARMS)}")
    return ARMS[name]


def available() -> list[tuple[CatalogArm, bool]]:
    """Every catalogue arm and whether its URDF is installed."""
    share = share_dir()
    root = None if share is None else share / DISTRIBUTION / "robots"
    return [(a, root is not None and (root / a.urdf).is_file()) for a in ARMS.values()]
