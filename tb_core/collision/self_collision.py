"""Which pairs of a URDF arm's collision shapes can meet: the list an SRDF's `disable_collisions` would hold, computed
from the geometry instead of written by hand.

A pair is left out, with its reason, when
- "same body": both shapes hang from one joint's body (links joined by fixed joints included): they cannot move
  with respect to each other;
- "adjacent": one body is the other's parent (the joint between them holds them in contact; MoveIt's "Adjacent");
- "default": they are closer than CONTACT_DISTANCE at the arm's reference posture (its SRDF posture, else the
  neutral configuration; MoveIt's "Default"): convex hulls fill the links' concavities, so two links that sit
  together there overlap as hulls, and a set-based distance task would start outside its set;
- "branches": neither body is the other's ancestor (a tree, not an arm's chain): no relative frame moves them.
Every other pair is measured each step (`tb_core.collision.shape_proximity`), the shape nearer the tool first: its
witness point is the control point, on the frame relative to the other body (`tb_core.robot.relative_frames`). A
measured pair's distance at the reference posture is kept (`reference_distances`): a pair that sits inside the TPM's
activation distance eps2 there (the Panda's hand and link5, 0.067 m apart) is given thresholds of its own rather than
left out (`shape_proximity`).
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from functools import lru_cache

import fcl

from tb_core.collision.link_shapes import collision_shapes, distance
from tb_core.robot.urdf import RobotSource, load_arm

log = logging.getLogger(__name__)

CONTACT_DISTANCE = 0.05  # m: arm-teleop's eps1


@dataclass(frozen=True)
class SelfCollisionPairs:
    """The pairs measured, (shape on the deeper body, shape on its ancestor), their distances at the reference
    posture, and the pairs left out with a reason."""

    pairs: tuple[tuple[str, str], ...]
    excluded: tuple[tuple[str, str, str], ...]
    reference_distances: tuple[float, ...]


@lru_cache(maxsize=16)
def self_collision_pairs(source: RobotSource) -> SelfCollisionPairs:
    """The self-collision pairs of an arm's collision shapes (see the module's docstring for the exclusions)."""
    arm = load_arm(source)
    robot, model = arm.robot, arm.robot.model
    shapes = collision_shapes(source, robot)
    robot.update(arm.reference)
    for shape in shapes:
        shape.place(robot.placements[shape.frame_id])
    pairs, excluded, at_rest, result = [], [], [], fcl.DistanceResult()
    for s, t in itertools.combinations(shapes, 2):
        deep, other = (s, t) if t.joint_id in model.supports[s.joint_id] else (t, s)
        ja, jb = deep.joint_id, other.joint_id
        if ja == jb:
            reason = "same body"
        elif jb not in model.supports[ja]:
            reason = "branches"
        elif model.parents[ja] == jb:
            reason = "adjacent"
        elif (d := distance(deep.fcl_object, other.fcl_object, result)) < CONTACT_DISTANCE:
            reason = "default"
        else:
            pairs.append((deep.name, other.name))
            at_rest.append(d)
            continue
        excluded.append((deep.name, other.name, reason))
    default = [(a, b) for a, b, reason in excluded if reason == "default"]
    log.info(
        "%s: %d self-collision pairs measured, %d left out (%d within %.2f m at the reference posture: %s)",
        robot.name,
        len(pairs),
        len(excluded),
        len(default),
        CONTACT_DISTANCE,
        default,
    )
    return SelfCollisionPairs(tuple(pairs), tuple(excluded), tuple(at_rest))
