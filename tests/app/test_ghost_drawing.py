"""The ghost's critical pair on the page (app/ui/ghost_drawing.py), drawn on a real viser server from the state a
real session loop wrote (app/state_block.py): its dashes run from the state's ghost witness point to the ghost's
obstacle point, it follows them as the ghost moves, and it is hidden with the ghost off."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.session import Session, Snapshot
from app.ui.deadband import POSITION_M
from app.ui.ghost_drawing import PAIR_DASHES, GhostDrawing

FLOAT32 = 1e-6  # m: viser keeps a node's points as 32-bit floats


@pytest.fixture(scope="module")
def session() -> Iterator[Session]:
    """lwr-teleop's loop in a thread of this process, paused (each test steps it), with the set-based controller
    as the ghost of its TPM-paper robot."""
    session = Session("lwr-teleop", mode="thread")
    try:
        session.call("pause")
        session.call("ghost", timeout=60.0, overrides={"controller": "set-based"})
        yield session
    finally:
        session.close()


def _moved(session: Session, by: list[float], steps: int) -> Snapshot:
    """The target moved `by` m, then `steps` steps of the loop: the state after."""
    target = np.asarray(session.snapshot.target_position, dtype=float)
    session.call("set_target", position=(target + by).tolist())
    session.call("step", n=steps)
    return session.snapshot


def _assert_drawn_between(drawing: GhostDrawing, start: np.ndarray, end: np.ndarray, tolerance: float) -> None:
    """The pair shown as PAIR_DASHES dashes from `start` to `end`, every dash point on that segment, its end dots
    at `start` and `end`, all within `tolerance` m."""
    assert drawing.pair.visible
    dashes, ends = np.asarray(drawing.pair.points), np.asarray(drawing.pair_ends.points)
    assert dashes.shape == (PAIR_DASHES, 2, 3)
    np.testing.assert_allclose(dashes[0, 0], start, rtol=0, atol=tolerance)
    np.testing.assert_allclose(dashes[-1, 1], end, rtol=0, atol=tolerance)
    np.testing.assert_allclose(ends, np.array([start, end]), rtol=0, atol=tolerance)
    unit = (end - start) / np.linalg.norm(end - start)
    along = (dashes.reshape(-1, 3) - start) @ unit
    off_line = np.linalg.norm(np.cross(dashes.reshape(-1, 3) - start, unit), axis=1)
    assert float(off_line.max()) <= tolerance
    assert np.all(np.diff(along) > 0)  # in order from the robot's point to the obstacle's: dashes, not a scribble


def test_the_ghost_pair_is_drawn_between_the_states_ghost_witness_points(
    session: Session, viser_server: viser.ViserServer
) -> None:
    """After a 15 cm target move and 400 steps, the state carries the ghost's own critical pair (its witness points
    as far apart as its critical distance, to 1e-9 m, and away from the robot's pair); drawn from that state, the
    ghost's pair runs from its witness point to its obstacle point (to 32-bit float precision); after 200 more steps
    of another move the drawn pair is on the new witness points within the 0.1 mm deadband; with the ghost off it
    is hidden."""
    snap = _moved(session, [0.0, -0.15, 0.1], 400)
    ghost = snap.ghost
    assert ghost is not None and ghost.witness is not None and ghost.witness_obstacle is not None
    assert float(np.linalg.norm(ghost.witness_obstacle - ghost.witness)) == pytest.approx(ghost.d_minimal, abs=1e-9)
    assert snap.witness is not None
    assert float(np.linalg.norm(ghost.witness - snap.witness)) > 1e-4  # the ghost's pair, not the robot's
    drawing = GhostDrawing(viser_server.scene)
    try:
        drawing.rebuild(snap)
        drawing.update(snap)
        _assert_drawn_between(drawing, ghost.witness, ghost.witness_obstacle, FLOAT32)

        moved = _moved(session, [0.1, 0.05, -0.05], 200)
        later = moved.ghost
        assert later is not None and later.witness is not None and later.witness_obstacle is not None
        assert float(np.linalg.norm(later.witness - ghost.witness)) > 1e-3  # the pair moved
        drawing.update(moved)
        _assert_drawn_between(drawing, later.witness, later.witness_obstacle, POSITION_M + FLOAT32)

        session.call("ghost_off")
        session.call("step", n=1)
        off = session.snapshot
        assert off.ghost is None
        drawing.update(off)
        assert not drawing.pair.visible
    finally:
        drawing.remove()
