"""The viewer's contracts without a drive: channel schemas generated from the telemetry
declaration (and readable by Foxglove's JSON Schema parser), the MCAP's channels, schemas and
sim-time stamps, the live relay decoded by a Foxglove WebSocket client with the schemas it
advertises, and a viewer attaching as a Zenoh client to a recorder the controller connects to."""

import json
import socket
import threading
import time
import urllib.request

import numpy as np
import pytest
from test_controller_loop import FixedPolicy, Rover
from test_navigation import flat_map, navigator

from econav.controller.loop import LoopConfig, OnboardController
from econav.controller.telemetry import DEFAULT_ENDPOINT, SCHEMA, TOPICS, Telemetry, split
from econav.jsonout import dumps as json_dumps
from econav.protocol.secoc import DEVELOPMENT_KEY
from econav.viewer import schemas
from econav.viewer.client import FoxgloveClient, message_class
from econav.viewer.endpoint import open_client, subscribe_on, watch_line
from econav.viewer.mcapsink import McapSink
from econav.viewer.scene import Scene, channel_specs, sim_ns
from econav.viewer.world import WorldView

WELL_KNOWN = {
    "/tf/estimated": "foxglove.FrameTransform", "/tf/truth": "foxglove.FrameTransform",
    "/rover/model": "foxglove.SceneUpdate", "/world/terrain": "foxglove.SceneUpdate",
    "/world/heights": "foxglove.Grid", "/route/oracle": "foxglove.SceneUpdate",
    "/route/planned": "foxglove.SceneUpdate", "/route/driven": "foxglove.SceneUpdate",
    "/gps": "foxglove.LocationFix", "/ranges/left": "foxglove.LaserScan",
    "/ranges/right": "foxglove.LaserScan", "/log": "foxglove.Log",
}  # fmt: skip


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def small_world(oracle=True):
    n = 41
    xs = np.linspace(-5, 5, n)
    heights = 0.1 * np.sin(xs)[None, :] * np.ones((n, 1))
    return WorldView(
        name="test", heights=heights, resolution=0.25, x_min=-5.0, y_min=-5.0,
        obstacles=((1.0, 1.0, 0.3, 0.5),), start=(-4.0, 0.0), goal=(4.0, 0.0),
        oracle=((-4.0, 0.0), (0.0, 0.5), (4.0, 0.0)) if oracle else None, run="r1",
    )  # fmt: skip


def telemetry_of_real_controllers():
    """Telemetry dicts of a fixed-goal and a goal-conditioned controller, from bring-up to driving."""
    out = []
    c = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=(5.0, 0.0)))
    rover = Rover(c)
    out += [rover.step(0.3).telemetry for _ in range(40)]
    nav = navigator(flat_map())
    c = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=None), navigator=nav)
    rover = Rover(c, x=-4.0)
    out += [rover.step().telemetry for _ in range(20)]
    c.request_goal(4.0, 0.0)
    out += [rover.step(0.3).telemetry for _ in range(60)]
    return out


# ---- a small JSON Schema validator for the subset the generator writes ------------------------
def validate(value, s, where="$"):
    t = s["type"]
    ok = {
        "object": isinstance(value, dict), "array": isinstance(value, list),
        "string": isinstance(value, str), "boolean": isinstance(value, bool),
        "integer": isinstance(value, int) and not isinstance(value, bool),
        "number": isinstance(value, int | float) and not isinstance(value, bool),
    }[t]  # fmt: skip
    assert ok, f"{where}: {value!r} is not {t}"
    if "enum" in s:
        assert value in s["enum"], f"{where}: {value!r} not in {s['enum']}"
    if t == "object":
        for name in s.get("required", []):
            assert name in value, f"{where}: {name} missing"
        for name, v in value.items():
            if name in s["properties"]:
                validate(v, s["properties"][name], f"{where}.{name}")
            elif isinstance(s.get("additionalProperties"), dict):
                validate(v, s["additionalProperties"], f"{where}.{name}")
    if t == "array":
        assert s.get("minItems", 0) <= len(value) <= s.get("maxItems", 10**9), f"{where}: {len(value)} items"
        for i, v in enumerate(value):
            validate(v, s["items"], f"{where}[{i}]")


def foxglove_parses(s, where):
    """The rules of Foxglove's (and Lichtblick's) parseJsonSchema: it throws on anything else."""
    assert s["type"] == "object" and isinstance(s["properties"], dict), where
    for name, f in s["properties"].items():
        assert f["type"] in ("boolean", "string", "number", "integer", "object", "array"), (where, name)
        if f["type"] == "object":
            foxglove_parses(f, f"{where}.{name}")
        if f["type"] == "array":
            item = f["items"]
            assert item["type"] in ("boolean", "string", "number", "integer", "object"), (where, name)
            if item["type"] == "object":
                foxglove_parses(item, f"{where}.{name}[]")


def test_every_topic_has_a_schema_from_the_declaration_that_foxglove_can_parse():
    assert set(SCHEMA) == set(TOPICS)
    for topic in TOPICS:
        s = schemas.topic_schema(topic)
        assert s["title"] == f"econav.telemetry.{topic}"
        assert set(s["properties"]) == {f.name for f in SCHEMA[topic]} and "cycle" in s["required"]
        foxglove_parses(s, topic)
        for f in SCHEMA[topic]:  # the declaration's unit and meaning travel with the schema
            assert f.doc in s["properties"][f.name]["description"]
    foxglove_parses(schemas.truth_schema(), "truth")
    assert schemas.topic_schema("energy")["properties"]["battery_j"]["type"] == "number"  # plottable


def test_real_telemetry_in_record_form_matches_its_schema():
    seen = {t: set() for t in TOPICS}
    for tel in telemetry_of_real_controllers():
        tel["loop"] = {"compute_s": 0.0004, "overruns": 0}  # the runner adds it (controller.runner)
        for topic, payload in split(tel).items():
            rec = schemas.record(topic, json.loads(json_dumps(payload)))  # as it arrives on Zenoh
            validate(rec, schemas.topic_schema(topic), topic)
            seen[topic] |= set(rec)
            json.dumps(rec, allow_nan=False)
    for topic in TOPICS:  # every declared field was seen (the declaration names what is sent)
        assert seen[topic] == {f.name for f in SCHEMA[topic]}, topic


def test_the_declared_enums_are_the_controllers():
    from econav.controller.loop import Status
    from econav.controller.navigator import NavState
    from econav.controller.telemetry import MODES, NAV_STATES, STATUSES
    from econav.protocol.codec import DriveMode

    assert tuple(s.value for s in Status) == STATUSES
    assert tuple(s.value for s in NavState) == NAV_STATES
    assert tuple(m.name.lower() for m in DriveMode) == MODES


def test_the_truth_schema_names_the_sims_truth_columns():
    from econav.commands.sim import TRUTH_COLUMNS

    names = [f.name for f in schemas.TRUTH_FIELDS]
    wheels = [c for c in TRUTH_COLUMNS if c.startswith("wheel_")]
    assert [c for c in TRUTH_COLUMNS if c not in wheels] == [n for n in names if n != "wheels"]
    assert len(wheels) == 4


def feed(scene, cycles=150):
    """Messages of a rover driving east from (-4, 0), with truth, GPS at 5 Hz and a route."""
    msgs = list(scene.static())
    for k in range(cycles):
        x = -4.0 + 0.01 * k
        tel = {
            "cycle": k, "t": k * 0.02, "status": "driving" if k > 10 else "starting",
            "reason": "driving" if k > 10 else "waiting", "goal": (4.0, 0.0), "goal_distance": 4.0 - x,
            "pose": {"x": x, "y": 0.0, "heading": 0.0, "speed": 0.5, "yaw_rate": 0.0,
                     "covariance": np.eye(3).tolist()},
            "sensors": {"gps": [round(x, 1), 0.0], "altitude": 0.0, "heading": 0.0, "ranges": (2.0, 1.5),
                        "bumper": False, "wheels": [4.0] * 4, "proximity": [0.0, 0.25]},
            "state": [0.5] * 8, "policy": {"action": 0, "action_name": "forward", "q_values": [1.0] * 6},
            "command": {"mode": "enable", "left": 6.0, "right": 6.0},
            "energy": {"estimated": 0.01 * k, "path_length": 0.01 * k, "battery_j": 0.5 * k,
                       "battery_w": 25.0, "battery_gaps": 0},
            "loop": {"compute_s": 0.0004, "overruns": 0},
            "navigation": {"state": "following", "reason": None, "requested": [4.0, 0.0], "plans": 1,
                           "replans": {}, "marked_obstacles": [], "route_length_m": 8.0, "progress_m": 0.0,
                           "remaining_m": 8.0, "off_route_m": 0.0, "predicted_j": 100.0,
                           "route": [[-4.0, 0.0], [0.0, 0.2], [4.0, 0.0]] if k % 50 == 0 else None},
        }  # fmt: skip
        for topic, payload in split(tel).items():
            msgs += scene.telemetry(topic, payload)
        row = {"cycle": k, "t": k * 0.02, "x": x + 0.01, "y": 0.01, "z": 0.2, "yaw": 0.0, "wheels": [4.0] * 4,
               "bumper": False, "freewheel": 0, "battery_j": 0.5 * k}  # fmt: skip
        msgs += scene.truth(row)
    msgs.append(scene.driven())
    return msgs


def test_the_mcap_holds_every_channel_with_its_schema_and_sim_time_stamps(tmp_path):
    from mcap.reader import make_reader

    scene = Scene("rover1", small_world())
    sink = McapSink(tmp_path / "t.mcap", channel_specs("rover1"))
    t0 = time.time_ns()
    sink.write(feed(scene))
    sink.close()
    with open(tmp_path / "t.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {ch.topic: (ch, summary.schemas[ch.schema_id]) for ch in summary.channels.values()}
        for topic, name in WELL_KNOWN.items():
            ch, sc = by_topic[topic]
            assert (ch.message_encoding, sc.name, sc.encoding) == ("protobuf", name, "protobuf")
        for topic in TOPICS:
            ch, sc = by_topic[f"econav/rover1/{topic}"]
            assert (ch.message_encoding, sc.encoding) == ("json", "jsonschema")
            assert json.loads(sc.data) == schemas.topic_schema(topic)  # the generated one, not a stub
        decoded = {}
        log_times = {}
        for sc, ch, m in reader.iter_messages():
            if sc.encoding == "jsonschema":
                value = json.loads(m.data)
            else:  # decoded with the FileDescriptorSet the file holds
                value = message_class(sc.name, sc.data).FromString(m.data)
            decoded.setdefault(ch.topic, []).append(value)
            log_times.setdefault(ch.topic, []).append(m.log_time)
            assert t0 <= m.publish_time <= time.time_ns()  # publish time: the wall clock
    assert log_times["econav/rover1/pose"] == [sim_ns(k) for k in range(150)]  # log time: cycle x 20 ms
    assert log_times["/world/terrain"] == [0]
    tf = decoded["/tf/estimated"][-1]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "base_link")
    assert tf.translation.x == pytest.approx(-4.0 + 0.01 * 149) and tf.timestamp.seconds == 2
    assert decoded["/tf/truth"][-1].child_frame_id == "truth"
    terrain = decoded["/world/terrain"][0].entities[0]
    assert len(terrain.triangles[0].points) == 41 * 41
    assert len(terrain.cylinders) == 3  # the obstacle, the start, the goal
    assert decoded["/world/heights"][0].column_count == 41
    assert len(decoded["/route/oracle"][0].entities[0].lines[0].points) == 3
    assert len(decoded["/route/planned"]) == 1  # the route is sent when it changes, not each second
    driven = decoded["/route/driven"][-1]
    assert {e.id for e in driven.entities} == {"truth", "estimated"}
    assert len(decoded["/gps"]) == 16 and 34.99 < decoded["/gps"][-1].latitude < 35.01
    assert list(decoded["/ranges/right"][-1].ranges) == [1.5]
    assert [m.message for m in decoded["/log"]] == ["starting: waiting", "driving: driving"]
    energy = decoded["econav/rover1/energy"][-1]
    assert energy["battery_j"] == 0.5 * 149 and energy["estimated"] == pytest.approx(1.49)
    assert decoded["econav/rover1/pose"][-1]["covariance"] == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    from econav.viewer.snapshot import draw, read_scene

    scene = read_scene(tmp_path / "t.mcap", at_s=1.0)  # a still of the 3D scene, from the file alone
    assert scene["/tf/estimated"].timestamp.seconds == 1 and "/world/terrain" in scene
    assert draw(scene, tmp_path / "scene.png").stat().st_size > 10_000


def test_a_long_drives_path_is_thinned_not_dropped():
    from econav.viewer.scene import TRAIL_MAX_POINTS

    scene = Scene("rover1", None)
    for i in range(5000):
        scene._extend("truth", 0.1 * i, 0.0)
    pts = scene.trails["truth"]
    assert len(pts) <= TRAIL_MAX_POINTS and pts[0] == (0.0, 0.0) and pts[-1][0] == pytest.approx(499.9, abs=1)
    gaps = np.diff([x for x, _ in pts])
    assert gaps.max() <= 2.1 * np.median(gaps)  # as evenly spaced at the start as at the end
    assert len(scene.driven()[2]) < 70_000  # one /route/driven message [bytes]


def test_the_relay_serves_the_recordings_channels_to_a_foxglove_client():
    from econav.viewer.page import PageServer
    from econav.viewer.relay import Relay

    relay = Relay("rover1", port=0, world=small_world())
    page = PageServer(relay, port=0)
    client = FoxgloveClient(f"ws://127.0.0.1:{relay.port}")
    try:
        deadline = time.monotonic() + 10
        while len(client.channels) < len(channel_specs("rover1")) and time.monotonic() < deadline:
            client.recv()
        advertised = {c.topic: c for c in client.channels.values()}
        for s in channel_specs("rover1"):  # the same schemas as the recording
            c = advertised[s.topic]
            assert (c.encoding, c.schema_name, c.schema_encoding, c.schema) == (
                s.encoding, s.schema_name, s.schema_encoding, s.schema,
            )  # fmt: skip
        client.subscribe(list(advertised))
        time.sleep(0.5)
        tel = {
            "cycle": 60, "t": 1.2, "status": "driving", "reason": "driving",
            "pose": {"x": 1.0, "y": 2.0, "heading": 0.5, "speed": 0.4, "yaw_rate": 0.0,
                     "covariance": np.eye(3).tolist()},
            "energy": {"estimated": 2.0, "path_length": 3.0, "battery_j": 150.0, "battery_w": None,
                       "battery_gaps": 0},
        }  # fmt: skip
        for topic, payload in split(tel).items():
            relay.on_sample(topic, payload)
        got = {}
        client.ws.settimeout(5)
        while not {"/tf/estimated", "econav/rover1/energy", "/world/terrain", "/rover/model"} <= set(got):
            m = client.recv()
            if m is not None:
                got[m.topic] = m
        tf = got["/tf/estimated"]
        assert tf.log_time_ns == sim_ns(60)
        assert (tf.message.translation.x, tf.message.translation.y) == (1.0, 2.0)
        assert got["econav/rover1/energy"].message == {"cycle": 60, "estimated": 2.0, "path_length": 3.0,
                                                       "battery_j": 150.0, "battery_gaps": 0}  # fmt: skip
        assert got["/world/terrain"].message.entities[0].id == "terrain"  # kept, sent to a new subscriber
        with urllib.request.urlopen(page.url) as r:
            html = r.read().decode()
        assert f"ws://127.0.0.1:{relay.port}" in html and "<script src" not in html and "<link" not in html
        with urllib.request.urlopen(page.url + "world.json") as r:
            assert WorldView.from_json(r.read()).name == "test"
        with urllib.request.urlopen(page.url + "history.json") as r:
            h = json.load(r)
        assert h["trail"] == [[1.0, 2.0]] and h["events"] == [[1.2, "driving", "driving"]]
    finally:
        client.close()
        page.close()
        relay.close()


def test_a_viewer_attaches_as_a_zenoh_client_to_the_recorder_the_controller_connects_to(tmp_path):
    """A recorder listens, the controller connects to it; a viewer that connects to the recorder
    as a client gets every topic and the world (a peer would get nothing: peers do not route)."""
    from econav.sil.recorder import Recorder

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec = Recorder(tmp_path / "t.mcap", "r5", listen=endpoint)
    rec.world = small_world()
    got, lock = {}, threading.Lock()

    def on(topic, payload):
        with lock:
            got[topic] = payload

    viewer = tel = None
    try:  # every session closed, whatever fails: an open one keeps the interpreter from exiting
        viewer = open_client(endpoint, timeout_s=10)
        subscribe_on(viewer, "r5", on)
        tel = Telemetry("r5", listen=None, connect=endpoint)
        sample = {"cycle": 3, "t": 0.06, "status": "driving", "reason": "driving",
                  "pose": {"x": 1.0, "y": 2.0, "heading": 0.1, "speed": 0.5, "yaw_rate": 0.0}}  # fmt: skip
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and len(got) < len(TOPICS):
            tel.publish(sample)
            time.sleep(0.05)
        assert set(got) >= set(TOPICS) and got["pose"]["x"] == 1.0 and rec.samples > 0
        answer = viewer.get("econav/r5/sil/world", timeout=5.0)
        replies = [r.ok.payload.to_bytes() for r in answer if r.ok is not None]
        assert WorldView.from_json(replies[0]).name == "test"
    finally:
        for session in (tel, viewer, rec):
            if session is not None:
                session.close()


def test_the_recorder_listens_on_the_default_endpoint_when_free_else_on_another(tmp_path):
    from econav.sil.recorder import Recorder

    port = int(DEFAULT_ENDPOINT.rsplit(":", 1)[1])
    blocker = socket.socket()
    blocker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh's listener does
    try:
        blocker.bind(("127.0.0.1", port))
        blocker.listen()
    except OSError:
        pass  # something else listens on 7447 already: the recorder must move aside all the same
    rec = None
    try:
        rec = Recorder(tmp_path / "t.mcap", "r6")
        assert rec.endpoint != DEFAULT_ENDPOINT and rec.endpoint.startswith("tcp/127.0.0.1:")
        assert f"--connect {rec.endpoint}" in watch_line(rec.endpoint)
    finally:
        if rec is not None:
            rec.close()  # an open Zenoh session would keep the interpreter from exiting
        blocker.close()
    assert watch_line(DEFAULT_ENDPOINT) == (
        "telemetry on tcp/127.0.0.1:7447: watch it with `econav view` (browser) or `econav telemetry`"
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["view", "--port", "70000"], "--port must be a TCP port 0-65535, got 70000"),
        (["view", "--connect", "tcp/10.0.0.1:7447"], "a loopback TCP endpoint"),
        (["view", "--robot", "a/b"], "--robot: robot id"),
        (["telemetry", "--connect", "tcp/0.0.0.0:7447"], "a loopback TCP endpoint"),
    ],
)
def test_view_and_telemetry_refuse_bad_input(argv, message, capsys):
    from econav.cli import main

    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_world_document_round_trips_and_refuses_a_broken_one():
    w = small_world()
    back = WorldView.from_json(w.to_json())
    assert back.name == w.name and np.allclose(back.heights, w.heights, atol=1e-3) and back.oracle == w.oracle
    assert back.height(0.0, 0.0) == pytest.approx(w.height(0.0, 0.0))
    doc = json.loads(w.to_json())
    doc["heights"] = doc["heights"][:-1]
    with pytest.raises(ValueError, match="heights"):
        WorldView.from_json(json.dumps(doc))
    with pytest.raises(ValueError, match="not a world document"):
        WorldView.from_json("{}")
