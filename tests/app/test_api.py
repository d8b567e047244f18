"""The API over real HTTP against uvicorn: state, commands through the loop, faults, and bad input."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import pytest
import websockets.sync.client

from app.server import App
from tb_core.scenario import files as scenarios


def wait_state(api: httpx.Client, predicate: Callable[[dict[str, Any]], bool], timeout: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        state = api.get("/api/state").json()
        if predicate(state):
            return state
        if time.monotonic() > deadline:
            raise AssertionError(f"state never satisfied the condition; last state t={state['t']}")
        time.sleep(0.05)


@pytest.fixture(autouse=True)
def fresh(api: httpx.Client) -> None:
    """Each test starts from usm-teleop, running, at its initial state."""
    if api.get("/api/state").json()["scenario"] != "usm-teleop":
        assert api.post("/api/scenario", json={"name": "usm-teleop"}).status_code == 200
    assert api.post("/api/reset").status_code == 200
    assert api.post("/api/resume").status_code == 200


def test_health_and_state_have_the_documented_keys(api: httpx.Client) -> None:
    """/api/health reports ok, the browser count and the loop; /api/state carries every documented key."""
    health = api.get("/api/health").json()
    assert health["status"] == "ok" and isinstance(health["clients"], int)
    assert {"rate_hz", "step_us_median", "step_us_p99", "overruns"} <= set(health["loop"])
    state = api.get("/api/state").json()
    keys = {
        "scenario",
        "t",
        "q",
        "qdot",
        "ee_position",
        "target_position",
        "manipulability",
        "mode",
        "tasks",
        "order",
        "d_minimal",
        "controls",
        "loop",
        "fault",
    }
    assert keys <= set(state)
    assert state["fault"] is None and len(state["ee_position"]) == 3
    assert [t["name"] for t in state["tasks"]] == ["sigma_a", "ee", "sigma_b", "base"]
    assert {"name", "kind", "active", "error"} <= set(state["tasks"][0])


def test_state_document_is_its_model_and_follows_every_command(api: httpx.Client) -> None:
    """/api/state is served from one rendering per snapshot: the bytes validate against StateOut and lose nothing
    its rendering keeps; two reads of a paused loop are the same document, and a command's answer is the state
    after the command, never the cached one before it."""
    from app.api.models import StateOut

    api.post("/api/pause")
    first, second = api.get("/api/state"), api.get("/api/state")
    assert first.content == second.content
    document = first.json()
    assert StateOut.model_validate(document).model_dump(mode="json") == document
    moved = api.put("/api/target", json={"position": [0.9, 0.4, 0.0]}).json()
    assert moved["target_position"][:2] == [0.9, 0.4] != document["target_position"][:2]
    assert api.get("/api/state").json()["target_position"] == moved["target_position"]


def test_openapi_and_docs_are_served(api: httpx.Client) -> None:
    """The OpenAPI document lists the endpoints and /docs answers."""
    paths = api.get("/openapi.json").json()["paths"]
    assert {"/api/health", "/api/state", "/api/target", "/api/obstacles/{obstacle_id}", "/api/trace.csv"} <= set(paths)
    assert api.get("/docs").status_code == 200


def test_target_put_is_reached_by_the_end_effector(api: httpx.Client) -> None:
    """After PUT /api/target the loop drives the EE to the new planar target (within 2 cm)."""
    goal = [2.1, 2.2]
    r = api.put("/api/target", json={"position": goal, "heading": 0.6})
    assert r.status_code == 200, r.text
    assert r.json()["target_position"][:2] == pytest.approx(goal)
    state = wait_state(api, lambda s: np.linalg.norm(np.subtract(s["ee_position"][:2], goal)) < 0.02)
    assert state["target_heading"] == pytest.approx(0.6)


def test_pause_step_resume_and_reset(api: httpx.Client) -> None:
    """Pause freezes time, step advances exactly one dt, resume runs again, reset goes back to t = 0."""
    paused = api.post("/api/pause").json()
    assert paused["paused"]
    t0 = paused["t"]
    time.sleep(0.2)
    assert api.get("/api/state").json()["t"] == t0
    stepped = api.post("/api/step").json()
    assert stepped["t"] == pytest.approx(t0 + stepped["dt"])
    assert not api.post("/api/resume").json()["paused"]
    wait_state(api, lambda s: s["t"] > t0 + 0.1)
    assert api.post("/api/reset").json()["t"] < t0 + 0.1


def test_scenario_switch_and_list(api: httpx.Client) -> None:
    """Every scenario file is listed; POST /api/scenario switches (fresh run) and the loop steps it."""
    listed = {s["name"] for s in api.get("/api/scenarios").json()}
    assert listed == set(scenarios.scenario_names())
    state = api.post("/api/scenario", json={"name": "lwr-ellipse"}).json()
    assert state["scenario"] == "lwr-ellipse" and state["dt"] == 0.001 and state["t"] < 0.5
    wait_state(api, lambda s: s["t"] > 0.2 and s["loop"]["rate_hz"] > 0)
    assert api.post("/api/scenario", json={"name": "usm-teleop"}).json()["scenario"] == "usm-teleop"


def test_fault_holds_the_robot_and_recovers_on_reset(api: httpx.Client) -> None:
    """A fault in the step (test hook) leaves the loop alive with the robot held still; reset clears it."""
    state = api.post("/api/test/fault", json={"steps": -1}).json()
    faulted = wait_state(api, lambda s: s["fault"] is not None and s["fault"]["active"])
    assert "injected" in faulted["fault"]["message"]
    time.sleep(0.2)
    held = api.get("/api/state").json()
    assert held["t"] > state["t"]  # the clock runs: the loop is alive
    assert np.allclose(held["qdot"], 0.0)  # safe command of the velocity-level controller: zero velocity
    assert api.get("/api/health").json()["fault"]["active"]
    recovered = api.post("/api/reset").json()
    assert recovered["fault"] is None
    wait_state(api, lambda s: s["t"] > 0.2 and s["fault"] is None)


def test_fault_clears_when_its_cause_is_gone(api: httpx.Client) -> None:
    """A fault that lasts a few steps is shown, then cleared without a reset once steps succeed again."""
    api.post("/api/test/fault", json={"steps": 20})
    state = wait_state(api, lambda s: s["fault"] is not None and not s["fault"]["active"])
    assert state["fault"]["count"] >= 1


def test_tasks_make_the_four_paper_cases_and_placement(api: httpx.Client) -> None:
    """PUT /api/tasks toggles sigma_a / sigma_b (the four cases) and moves a set-based task high or low."""
    for sigma_a, sigma_b in ((False, False), (False, True), (True, False), (True, True)):
        state = api.put("/api/tasks", json={"enabled": {"sigma_a": sigma_a, "sigma_b": sigma_b}}).json()
        enabled = {t["name"]: t["enabled"] for t in state["tasks"]}
        assert (enabled["sigma_a"], enabled["sigma_b"]) == (sigma_a, sigma_b)
    low = api.put("/api/tasks", json={"placement": {"sigma_a": "low"}}).json()
    assert [t["name"] for t in low["tasks"]] == ["ee", "sigma_a", "sigma_b", "base"]
    high = api.put("/api/tasks", json={"placement": {"sigma_a": "high"}}).json()
    assert [t["name"] for t in high["tasks"]] == ["sigma_a", "ee", "sigma_b", "base"]


def test_params_change_live(api: httpx.Client) -> None:
    """PUT /api/params changes a bound and the base home in the running loop."""
    state = api.put("/api/params", json={"sigma_b.lower": 0.7, "base.target.0": 0.1}).json()
    assert state["params"]["sigma_b.lower"] == 0.7 and state["params"]["base.target.0"] == 0.1
    assert state["base_home"][0] == 0.1


def test_tasks_read_edit_write_back(api: httpx.Client) -> None:
    """GET /api/tasks gives the stack top first; PUT of an edited list (a task removed, a bound and a gain changed,
    reordered) makes it the stack; a bad list (duplicate name, unknown kind, bound out of range, empty) is a 4xx
    naming the field and changes nothing."""
    stack = api.get("/api/tasks").json()
    assert [e["name"] for e in stack] == ["sigma_a", "ee", "sigma_b", "base"]
    assert {"name", "kind", "role", "enabled", "gains"} <= set(stack[0]) and stack[0]["role"] == "set-based"
    edited = [stack[1] | {"gains": {"kp": 1.0, "kd": 2.0, "k": 2.0}}, stack[0] | {"lower": 0.3}, stack[3]]
    r = api.put("/api/tasks", json=edited)
    assert r.status_code == 200, r.text
    assert [e["name"] for e in r.json()] == ["ee", "sigma_a", "base"]
    assert api.get("/api/state").json()["params"]["sigma_a.lower"] == 0.3
    for bad, field in (
        ([*edited, edited[0]], "more than once"),
        ([{"name": "x", "kind": "teleport"}], "teleport"),
        ([edited[0], edited[1] | {"lower": "low"}], "stack.1.lower"),
        ([], "no task"),
    ):
        r = api.put("/api/tasks", json=bad)
        assert 400 <= r.status_code < 500 and field in r.text, (r.status_code, r.text)
    assert [e["name"] for e in api.get("/api/tasks").json()] == ["ee", "sigma_a", "base"]
    api.put("/api/tasks", json=stack)


BAD_BODIES = [
    ("PUT", "/api/target", b'{"position": [NaN, 1.0]}', "position"),
    ("PUT", "/api/target", b'{"position": [Infinity, 1.0]}', "position"),
    ("PUT", "/api/target", b'{"position": [1.0]}', "position"),
    ("PUT", "/api/target", b'{"position": [1.0, 2.0], "heading": -Infinity}', "heading"),
    ("PUT", "/api/target", b'{"position": [1.0, 2.0, 3.0, 4.0]}', "position"),
    ("PUT", "/api/target", b'{"position": [1.0, 2.0], "colour": 1}', "colour"),
    ("PUT", "/api/target", b'{"position": [1.0, 2.0', "JSON"),
    ("PUT", "/api/params", b'{"sigma_a.lower": NaN}', "sigma_a.lower"),
    ("PUT", "/api/params", b'{"sigma_a.gains.k": -1.0}', "gains.k"),
    ("PUT", "/api/params", b'{"no_such_param": 1.0}', "no_such_param"),
    ("PUT", "/api/params", b'{"solver": "magic"}', "solver"),
    ("PUT", "/api/tasks", b'{"enabled": {"no_such_task": true}}', "no_such_task"),
    ("PUT", "/api/tasks", b'{"order": ["ee", "base"]}', "order"),
    ("PUT", "/api/tasks", b'{"placement": {"ee": "sideways"}}', "placement"),
    ("POST", "/api/scenario", b'{"name": "no-such-scenario"}', "name"),
    ("POST", "/api/obstacles", b'{"position": [0.1, 0.2, 0.3], "radius": 0.05}', "obstacles"),
    ("PUT", "/api/obstacles/7", b'{"position": [0.1, 0.2, 0.3]}', "id"),
    ("PUT", "/api/speed", b'{"factor": 1e9}', "factor"),
    ("PUT", "/api/target", b'{"position": [60.0, 0.0]}', "out of reach"),
    ("PUT", "/api/target", b'{"position": [1.0, 1.0], "orientation": [1e308, 1e308, 1e308, 1e308]}', "orientation"),
    ("PUT", "/api/params", b'{"sigma_a.gains.k": 5000.0}', "sigma_a.gains.k"),
    ("POST", "/api/obstacles", b'{"position": [0.1, 0.2, 0.3], "radius": 1.5}', "radius"),
    ("POST", "/api/step", b'{"n": 0}', "n"),
]


@pytest.mark.parametrize(("method", "path", "body", "field"), BAD_BODIES)
def test_bad_input_is_rejected_and_changes_nothing(
    api: httpx.Client, method: str, path: str, body: bytes, field: str
) -> None:
    """Malformed, non-finite, wrong-length, unknown or out-of-range input gets a 4xx naming the field; the
    target, parameters, tasks and scenario are unchanged."""
    api.post("/api/pause")
    before = api.get("/api/state").json()
    r = api.request(method, path, content=body, headers={"content-type": "application/json"})
    assert 400 <= r.status_code < 500, r.text
    assert field in r.json()["detail"], r.text
    after = api.get("/api/state").json()
    for key in ("scenario", "target_position", "target_heading", "params", "tasks", "obstacles", "t", "speed"):
        assert after[key] == before[key], key


def test_a_422_quotes_the_bad_value_cut_to_forty_characters(api: httpx.Client) -> None:
    """A refused value is quoted in the 422's detail after the field it was given for, a long string cut to its first
    40 characters, whether the request's validation or the parameters' check refuses it."""
    long = "x" * 1000
    for path, body in (("/api/params", {"solver": long}), ("/api/target", {"position": [0.1, 0.2], "bogus": long})):
        detail = api.put(path, json=body).json()["detail"]
        assert f"got '{'x' * 40}...'" in detail and "x" * 41 not in detail, detail


def test_trace_csv_has_the_runner_columns(api: httpx.Client) -> None:
    """GET /api/trace.csv returns the current run's rows with the headless runner's columns."""
    wait_state(api, lambda s: s["t"] > 0.3)
    lines = api.get("/api/trace.csv").text.splitlines()
    assert tuple(lines[0].split(",")) == scenarios.load("usm-teleop").columns
    assert len(lines) > 20
    assert all(len(line.split(",")) == len(lines[0].split(",")) for line in lines[1:])


def test_obstacles_crud_on_lwr_teleop(api: httpx.Client) -> None:
    """On lwr-teleop obstacles are listed, added, moved (and resized) and removed by id."""
    if "lwr-teleop" not in scenarios.scenario_names():
        pytest.skip("lwr-teleop is not in assets/scenarios")
    api.post("/api/scenario", json={"name": "lwr-teleop"})
    before = api.get("/api/obstacles").json()
    created = api.post("/api/obstacles", json={"position": [0.3, 0.3, 0.5], "radius": 0.04})
    assert created.status_code == 201, created.text
    oid = created.json()["id"]
    moved = api.put(f"/api/obstacles/{oid}", json={"position": [0.3, 0.2, 0.5], "radius": 0.06}).json()
    mine = next(o for o in moved if o["id"] == oid)
    assert mine["position"] == pytest.approx([0.3, 0.2, 0.5]) and mine["radius"] == pytest.approx(0.06)
    bad = api.put(
        f"/api/obstacles/{oid}", content=b'{"position": [0.3, NaN, 0.5]}', headers={"content-type": "application/json"}
    )
    assert bad.status_code == 422 and "position" in bad.json()["detail"]
    assert api.delete(f"/api/obstacles/{oid}").status_code == 200
    assert api.get("/api/obstacles").json() == before
    target = api.put("/api/target", json={"position": [0.2, 0.5, 0.3], "direction": [1.0, 0.0, 0.0]})
    assert target.status_code == 200, target.text


def test_page_and_websocket_share_the_api_port(live_app: App, api: httpx.Client) -> None:
    """The API port serves viser's page and forwards its websocket: a client gets viser's messages."""
    page = api.get("/")
    assert page.status_code == 200 and "<html" in page.text[:200].lower()
    url = live_app.url.replace("http://", "ws://")
    with websockets.sync.client.connect(url, subprotocols=["viser-v1.1.1"], open_timeout=10) as ws:
        first = ws.recv(timeout=10)
        assert isinstance(first, bytes) and len(first) > 0


DECLARED = [  # bounds declared in tb_core (config, obstacles) or the session, refused by the API before the loop
    ("PUT", "/api/speed", {"factor": 20.0}, "factor"),
    ("PUT", "/api/params", {"sigma_a.gains.k": -1.0}, "sigma_a.gains.k"),
    ("PUT", "/api/params", {"sigma_a.lower": "low"}, "sigma_a.lower"),
    ("PUT", "/api/target", {"position": [30.0, 45.0]}, "position"),
    ("PUT", "/api/target", {"position": [1.0, 1.0], "orientation": [0.0, 0.0, 0.0, 0.0]}, "orientation"),
    ("POST", "/api/obstacles", {"position": [0.0, 0.0, 0.0], "radius": 1.01}, "radius"),
]


@pytest.mark.parametrize(("method", "path", "body", "field"), DECLARED)
def test_declared_bounds_are_422_with_the_documented_body(
    api: httpx.Client, method: str, path: str, body: dict, field: str
) -> None:
    """A value beyond a bound the simulation enforces is a 422 naming the field, with the documented error body
    (detail a string), before it reaches the loop."""
    r = api.request(method, path, json=body)
    assert r.status_code == 422, r.text
    assert isinstance(r.json()["detail"], str) and field in r.json()["detail"]


def test_openapi_declares_the_bounds_and_every_status(api: httpx.Client) -> None:
    """The schema states the simulation's bounds (radius, speed) and documents each error status of a command with
    its body's schema: 422 as the string-detail error the server sends, not FastAPI's default."""
    from app.loop.loop import SPEED_RANGE
    from tb_core.collision.obstacles import MAX_RADIUS

    doc = api.get("/openapi.json").json()
    schemas = doc["components"]["schemas"]
    assert schemas["ObstacleIn"]["properties"]["radius"]["maximum"] == MAX_RADIUS
    factor = schemas["SpeedIn"]["properties"]["factor"]
    assert (factor["minimum"], factor["maximum"]) == SPEED_RANGE
    assert "HTTPValidationError" not in schemas
    put_target = doc["paths"]["/api/target"]["put"]["responses"]
    assert {"200", "400", "401", "403", "413", "415", "422", "503"} <= set(put_target)
    assert put_target["422"]["content"]["application/json"]["schema"]["$ref"].endswith("/ValidationErrorOut")
    assert "404" in doc["paths"]["/api/obstacles/{obstacle_id}"]["put"]["responses"]
    assert "503" in doc["paths"]["/api/health"]["get"]["responses"]


def test_lwr_reach_and_obstacle_count(api: httpx.Client) -> None:
    """On lwr-teleop a target beyond the arm's reach (0, 0, 1.1: the stretched arm reaches 0.868 m) is a 422 and
    the target stays; a scene full of obstacles refuses one more with a 422 naming obstacles."""
    from tb_core.collision.obstacles import MAX_OBSTACLES

    api.post("/api/scenario", json={"name": "lwr-teleop"})
    before = api.get("/api/state").json()
    r = api.put("/api/target", json={"position": [0.0, 0.0, 1.1]})
    assert r.status_code == 422 and "out of reach" in r.json()["detail"], r.text
    assert api.get("/api/state").json()["target_position"] == before["target_position"]
    added = []
    while len(api.get("/api/obstacles").json()) < MAX_OBSTACLES:
        added.append(
            api.post("/api/obstacles", json={"position": [0.5, 0.5, 1.0 + len(added)], "radius": 0.01}).json()["id"]
        )
    r = api.post("/api/obstacles", json={"position": [0.5, 0.5, 0.5]})
    assert r.status_code == 422 and "obstacles" in r.json()["detail"]
    for oid in added:
        assert api.delete(f"/api/obstacles/{oid}").status_code == 200


def test_trace_csv_is_streamed(api: httpx.Client) -> None:
    """GET /api/trace.csv is sent in chunks as it is written (no Content-Length up front) and reads back whole."""
    wait_state(api, lambda s: s["t"] > 0.3)
    with api.stream("GET", "/api/trace.csv") as r:
        assert r.status_code == 200 and "content-length" not in r.headers
        assert r.headers["transfer-encoding"] == "chunked"
        text = r.read().decode()
    assert text.splitlines()[0].split(",") == list(scenarios.load("usm-teleop").columns)


def test_garbage_on_the_page_socket_is_dropped_and_logged_rarely(
    live_app: App, caplog: pytest.LogCaptureFixture
) -> None:
    """Malformed frames on the page's websocket (text, bytes that are not MessagePack) are dropped before viser: the
    socket stays open, and 40 of them make at most one log line, with no traceback."""
    url = live_app.url.replace("http://", "ws://")
    with caplog.at_level("INFO"), websockets.sync.client.connect(url, subprotocols=["viser-v1.1.1"]) as ws:
        ws.recv(timeout=10)
        for i in range(20):
            ws.send(b"\x00\x01garbage" + bytes([i]))
            ws.send(f"text garbage {i}")
        time.sleep(0.5)
        ws.ping().wait(5)  # still open
        assert ws.recv(timeout=10)
    dropped = [r for r in caplog.records if "malformed viser message" in r.getMessage()]
    assert len(dropped) == 1, [r.getMessage() for r in dropped]
    assert not any(r.exc_info for r in caplog.records)


def test_hierarchy_route_gives_the_solved_stack_in_strict_json(api: httpx.Client) -> None:
    """GET /api/hierarchy over HTTP: strict JSON (no NaN) that validates against its documented model, one level
    per name of the state's solved order, top first, with the inspector's numbers in range (ranks at most the
    dimension, dofs left never growing down the stack, achievement in [0, 1] or null)."""
    import json

    from app.api.models import HierarchyOut

    api.post("/api/pause")
    order = api.get("/api/state").json()["order"]
    r = api.get("/api/hierarchy")
    assert r.status_code == 200, r.text
    document = json.loads(r.text, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert HierarchyOut.model_validate(document).model_dump(mode="json") == document
    levels = document["levels"]
    assert [lv["task"] for lv in levels] == order and order
    nv = len(api.get("/api/state").json()["qdot"])
    left = nv
    for lv in levels:
        assert 0 <= lv["rank_projected"] <= lv["rank"] <= lv["dim"]
        assert 0 <= lv["dofs_left"] <= left
        left = lv["dofs_left"]
        assert lv["achieved"] is None or 0.0 <= lv["achieved"] <= 1.0
        assert lv["relations"] is None  # usm-teleop's solver is strict (srmtp): the TPM's relations do not apply
    assert "/api/hierarchy" in api.get("/openapi.json").json()["paths"]


def test_a_command_answer_names_the_step_it_took_effect_at(api: httpx.Client) -> None:
    """Paused after 5 steps, `PUT /api/target` answers `X-Applied-Step: 5` (the first step to use it) with the new
    target in its state at t = 5 dt; a `POST /api/step` then answers with the step after the one it made, 6, and
    the state at t = 6 dt."""
    api.post("/api/pause")
    api.post("/api/reset")
    api.post("/api/step", json={"n": 5})
    moved = api.put("/api/target", json={"position": [0.9, 0.3]})
    assert moved.status_code == 200 and moved.headers["X-Applied-Step"] == "5"
    assert moved.json()["target_position"][:2] == [0.9, 0.3] and moved.json()["t"] == pytest.approx(5 * 0.01)
    stepped = api.post("/api/step")
    assert stepped.headers["X-Applied-Step"] == "6" and stepped.json()["t"] == pytest.approx(6 * 0.01)
