"""Relative frames: a frame on a joint's body whose Jacobian is that body's relative to an ancestor body's, so that
a control-point task on it moves one link with respect to another (self-collision avoidance).

For a point p fixed on the body of joint a and an ancestor joint b, J_a(p) - J_b(p) is J_a(p) with the columns of
b's supporting joints zeroed: those joints move p on a and the copy of p on b alike. The distance of two links'
witness points p_a, p_b (unit normal n from p_b to p_a) changes at n^T (J_a(p_a) - J_b(p_b)) qdot, and
n^T J_b(p_b) = n^T J_b(p_a) (the two points of b differ by d n, and w_b x d n is orthogonal to n), so the relaxed
avoidance row (TPM paper, eq. 29) on the relative frame, n^T J(p_a), is the self distance's Jacobian.

The frames are ordinary pinocchio frames (placed at a's joint, so poses and Jdot v come as for any frame); only
their Jacobian's support is narrowed. Jdot v of a relative frame is that of its own columns (the point moving at
its relative velocity), which leaves out the product of b's and the relative motion's rates.
"""

from __future__ import annotations

from pathlib import Path

import pinocchio as pin

from tb_core.robot.model import RobotModel

PREFIX = "relative:"


def add_relative_frames(model: pin.Model) -> dict[tuple[int, int], int]:
    """Add a relative frame for every (joint a, ancestor joint b) pair with a moving b that is not a's parent
    (an adjacent body never needs one, nor the fixed base: a's own frames serve); {(a, b): frame id}."""
    frames = {}
    for a in range(1, model.njoints):
        for b in model.supports[a][1:-1]:  # a's ancestors but the universe and a itself
            if b == model.parents[a]:
                continue
            name = f"{PREFIX}{model.names[a]}/{model.names[b]}"
            frames[(a, b)] = model.addFrame(pin.Frame(name, a, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return frames


class RelativeFrameRobot(RobotModel):
    """A `RobotModel` whose relative frames (`add_relative_frames`) have the Jacobian of joint a's body relative
    to joint b's."""

    def __init__(
        self, model: pin.Model, relative: dict[tuple[int, int], int], *, name: str = "", urdf_path: Path | None = None
    ) -> None:
        super().__init__(model, name=name, urdf_path=urdf_path)
        self.relative = relative
        for (_, b), frame_id in relative.items():
            for joint_id in model.supports[b][1:]:  # b and its ancestors but the universe
                joint = model.joints[joint_id]
                self._supports[frame_id, joint.idx_v : joint.idx_v + joint.nv] = False

    def relative_frame(self, a: int, b: int) -> int:
        """The frame of joint a's body relative to its ancestor joint b's; a KeyError names a pair without one."""
        frame_id = self.relative.get((a, b))
        if frame_id is None:
            raise KeyError(
                f"{self.name}: no relative frame of joint {self.model.names[a]!r} to "
                f"{self.model.names[b]!r} (b must be a moving, non-adjacent ancestor of a)"
            )
        return frame_id
