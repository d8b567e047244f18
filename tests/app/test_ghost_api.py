"""The ghost controller over real HTTP (PUT/GET/DELETE /api/ghost, per visitor session): a comparison the schema
refuses is a 422 naming the field and changes nothing, the robot's own configuration stays on the robot, another
controller leaves it."""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest
from support.servers import per_visitor_app

pytestmark = pytest.mark.slow  # a served app whose host builds lwr-teleop: 10-60 s on the shared machine

SETTLE = 1.5  # s of the live loop after a target move: the arm moves centimetres


@pytest.fixture(scope="module")
def session() -> Iterator[tuple[httpx.Client, str]]:
    """A per-visitor lwr-teleop server and one visitor session's route prefix."""
    with per_visitor_app() as (_, client):
        created = client.post("/api/sessions", json={"scenario": "lwr-teleop"})
        assert created.status_code == 201, created.text
        yield client, f"/api/sessions/{created.json()['id']}"


def _state(client: httpx.Client, base: str) -> dict:
    answer = client.get(f"{base}/state")
    assert answer.status_code == 200, answer.text
    return answer.json()


def _move_target_and_settle(client: httpx.Client, base: str) -> dict:
    """The target 15 cm off where it is, then SETTLE s of the loop: the state after."""
    before = _state(client, base)
    target = before["target_position"]
    moved = client.put(f"{base}/target", json={"position": [target[0], target[1] - 0.15, target[2] + 0.1]})
    assert moved.status_code == 200, moved.text
    time.sleep(SETTLE)
    after = _state(client, base)
    assert after["t"] > before["t"]
    moved_by = sum((a - b) ** 2 for a, b in zip(after["ee_position"], before["ee_position"], strict=True)) ** 0.5
    assert moved_by > 0.01, "the robot moved: the ghost is compared in motion, not at rest"
    return after


def test_a_refused_comparison_names_the_field_and_changes_nothing(session: tuple[httpx.Client, str]) -> None:
    """With a ghost on ({"controller": "set-based"}), each refused comparison (an unknown key, an unknown
    controller, a gain below its bound, a key the ghost takes from the robot, a malformed body) answers 422 naming
    the field; the ghost is the one that was on, and the loop steps on without a fault."""
    client, base = session
    on = client.put(f"{base}/ghost", json={"overrides": {"controller": "set-based"}})
    assert on.status_code == 200, on.text
    for body, named in (
        ({"overrides": {"controllers.tpm-paper.no_such_key": 1}}, "no_such_key"),
        ({"overrides": {"controller": "no-such-controller"}}, "controller"),
        ({"overrides": {"controllers.tpm-paper.stack.position.gains.kp": -5}}, "kp"),
        ({"overrides": {"dt": 0.002}}, "dt"),
        ({"overrides": [1, 2]}, "overrides"),
        ({"controller": "set-based"}, "controller"),
    ):
        answer = client.put(f"{base}/ghost", json=body)
        assert answer.status_code == 422, (body, answer.status_code, answer.text)
        assert named in answer.json()["detail"], (body, answer.text)
    first = _state(client, base)
    time.sleep(0.3)
    state = _state(client, base)
    assert state["ghost"]["overrides"] == {"controller": "set-based"}
    assert state["fault"] is None and state["t"] > first["t"]
    assert client.get(f"{base}/ghost").json()["controller"] == "set-based"


def test_the_robots_own_configuration_stays_on_the_robot(session: tuple[httpx.Client, str]) -> None:
    """A ghost with no overrides (the robot's configuration), turned on mid-run, follows a target move over HTTP:
    its EE and joints stay within 1e-9 of the robot's while the robot moves centimetres, and the state's ghost
    critical pair (`witness`, `witness_obstacle`) is the robot's to 1e-9 m."""
    client, base = session
    on = client.put(f"{base}/ghost", json={"overrides": {}})
    assert on.status_code == 200, on.text
    state = _move_target_and_settle(client, base)
    ghost = state["ghost"]
    assert ghost["overrides"] == {}
    assert ghost["ee_gap"] < 1e-9 and ghost["joint_gap"] < 1e-9, ghost
    for key in ("witness", "witness_obstacle"):
        assert ghost[key] is not None and state[key] is not None, key
        assert max(abs(g - r) for g, r in zip(ghost[key], state[key], strict=True)) < 1e-9, key


def test_another_controller_leaves_the_robot_and_off_is_null(session: tuple[httpx.Client, str]) -> None:
    """The set-based controller as the ghost of the TPM-paper robot, on the same target move, ends more than 1 mm
    from it, its critical pair its own (witness points as far apart as its critical distance, 1e-9 m); DELETE turns
    it off (`ghost` null in the state and in GET /api/ghost)."""
    client, base = session
    on = client.put(f"{base}/ghost", json={"overrides": {"controller": "set-based"}})
    assert on.status_code == 200, on.text
    state = _move_target_and_settle(client, base)
    ghost = state["ghost"]
    assert ghost["ee_gap"] > 1e-3, ghost
    apart = sum((a - b) ** 2 for a, b in zip(ghost["witness"], ghost["witness_obstacle"], strict=True)) ** 0.5
    assert abs(apart - ghost["d_minimal"]) < 1e-9, ghost
    off = client.delete(f"{base}/ghost")
    assert off.status_code == 200 and off.json()["ghost"] is None, off.text
    assert client.get(f"{base}/ghost").json() is None
