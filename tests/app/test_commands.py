"""The command layer (app/commands.py) that the API, the stream and the page share: the page refuses a target out
of reach in the API's words before it reaches the loop, and applies one within reach."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
import pytest
import viser
from support.snapshots import wait_for

from app.commands import target_command
from app.ports import free_port
from app.session import Session
from app.ui.commands import Commands
from app.ui.viser_loop import ViserLoop


@pytest.fixture(scope="module")
def session() -> Iterator[Session]:
    """lwr-teleop, paused (the loop in a thread of this process)."""
    session = Session("lwr-teleop", mode="thread")
    try:
        session.call("pause")
        yield session
    finally:
        session.close()


@pytest.fixture
def commands(session: Session) -> Iterator[Commands]:
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield Commands(session, ViserLoop(server))
    finally:
        server.stop()


def test_a_page_target_out_of_reach_is_refused_in_the_apis_words(
    session: Session, commands: Commands, caplog: pytest.LogCaptureFixture
) -> None:
    """A drag to twice the scenario's reach is refused by the page with the message `target_command` gives the API
    and the stream (the loop's own words differ), and the target stays where it was."""
    before = session.snapshot
    far = [2.0 * before.target_range, 0.0, 0.0]
    with pytest.raises(ValueError, match="out of reach") as refused:
        target_command(before, far)
    with caplog.at_level(logging.INFO, logger="app.ui.commands"):
        assert not commands.send_target(None, far)
    assert f"UI command set_target rejected: {refused.value}" in caplog.messages
    np.testing.assert_array_equal(session.snapshot.target_position, before.target_position)


def test_a_page_target_within_reach_is_applied(session: Session, commands: Commands) -> None:
    """A drag 2 cm above the target (within reach) passes the checks and the loop moves the target there."""
    near = np.add(session.snapshot.target_position, (0.0, 0.0, 0.02)).tolist()
    assert commands.send_target(None, near)
    wait_for(session, lambda s: np.allclose(s.target_position, near, atol=1e-12), timeout=5.0)
