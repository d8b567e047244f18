"""The pairs a controller's avoidance acts on (`distances`, issue 21) reach a reader of the state block."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from app.session import Session


@pytest.fixture
def paused_teleop() -> Iterator[Session]:
    session = Session("lwr-teleop", mode="thread", realtime=False)
    session.call("pause")
    yield session
    session.close()


def test_the_state_publishes_every_pair_the_avoidance_acts_on(paused_teleop: Session) -> None:
    """lwr-teleop's start with a sphere 0.022 m from link5, the TPM acting on 3 distances: the snapshot's `pairs`
    has the critical pair first (its distance the state's d_minimal, its points the state's witness points), then
    the other pairs within eps2, nearest first; each row's distance is the length between its two witness points
    (a sphere pair, outside the link); with 1 distance there is only the critical row."""
    session = paused_teleop
    # where the scenario's sphere 0 stood before issue 21 moved it out of eps2: several pairs within eps2 at rest
    session.call("move_obstacle", id=session.snapshot.obstacles[0]["id"], position=[0.1, 0.5, 0.1])
    session.call("set_params", values={"controller": "tpm-paper", "distances": 3})
    session.call("step", n=3)
    snap = session.snapshot
    entry = next(e for e in snap.stack if e["kind"] == "avoidance")
    pairs = np.asarray(snap.pairs)
    assert pairs.shape[1] == 8 and 2 <= len(pairs) <= 3, pairs
    assert pairs[0, 0] == pytest.approx(snap.d_minimal, abs=1e-12)
    assert np.allclose(pairs[0, 2:5], snap.witness) and np.allclose(pairs[0, 5:8], snap.witness_obstacle)
    acted = pairs[:, 0] * pairs[:, 1]
    assert np.all(np.diff(acted) >= -1e-9), acted
    assert np.all(acted[1:] < float(entry["eps2"])), acted
    lengths = np.linalg.norm(pairs[:, 2:5] - pairs[:, 5:8], axis=1)
    assert np.allclose(lengths, pairs[:, 0], atol=1e-6), (lengths, pairs[:, 0])
    session.call("set_params", values={"distances": 1})
    session.call("step", n=1)
    assert np.asarray(session.snapshot.pairs).shape == (1, 8)
