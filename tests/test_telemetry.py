"""Zenoh telemetry on loopback: every topic arrives, publishing never blocks, the view renders."""

import socket
import threading
import time

import pytest

from econav.commands.telemetry import render
from econav.controller.telemetry import QUEUE_CYCLES, TOPICS, Telemetry, subscribe, zenoh_config


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


SAMPLE = {
    "cycle": 5, "t": 0.1, "status": "driving", "reason": "driving", "goal_distance": 3.2,
    "pose": {"x": 1.0, "y": 2.0, "heading": 0.1, "speed": 0.5, "covariance": [[1, 0], [0, 1]]},
    "sensors": {"gps": [1.0, 2.0]}, "state": [0.5] * 8,
    "policy": {"action": 0, "action_name": "forward", "q_values": [1.0] * 6},
    "command": {"mode": "enable", "left": 6.0, "right": 6.0},
    "energy": {"estimated": 1.5, "path_length": 3.0, "battery_j": 250.0, "battery_w": 30.0,
               "battery_gaps": 0},
    "loop": {"compute_s": 0.0004, "overruns": 0},
}  # fmt: skip


def test_every_topic_reaches_a_subscriber():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got, lock = {}, threading.Lock()

    def on(topic, payload):
        with lock:
            got[topic] = payload

    tel = Telemetry("r7", listen=endpoint)
    session, _ = subscribe("r7", on, connect=endpoint)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(got) < len(TOPICS):
            tel.publish(SAMPLE)
            time.sleep(0.05)
        assert set(got) == set(TOPICS)
        assert got["pose"]["x"] == 1.0 and got["status"]["status"] == "driving"
        assert got["policy"]["action_name"] == "forward"
        assert got["state"] == {"cycle": 5, "value": [0.5] * 8} and got["pose"]["cycle"] == 5
    finally:
        session.close()
        tel.close()
    text = render(got)
    assert "forward" in text and "1.50 u" in text and "driving" in text and "0.500 0.500" in text
    assert "battery 250.0 J drawn, 30.0 W now" in text


def test_a_stalled_publisher_drops_instead_of_blocking():
    tel = Telemetry("r8", listen=f"tcp/127.0.0.1:{free_port()}")
    release = threading.Event()

    class Hanging:
        def put(self, payload):
            release.wait()  # the worker hangs here, as on a dead session

    tel._pubs["status"] = Hanging()
    try:
        for _ in range(QUEUE_CYCLES * 3):
            tel.publish(SAMPLE)  # returns at once although nothing is sent
        assert tel.dropped >= QUEUE_CYCLES
    finally:
        release.set()
        tel.close()


def test_only_loopback_endpoints_are_accepted():
    with pytest.raises(ValueError, match="not a loopback"):
        zenoh_config(listen=["tcp/0.0.0.0:7447"])
    with pytest.raises(ValueError, match="not a loopback"):
        zenoh_config(connect=["udp/224.0.0.224:7446"])


def test_a_goal_goes_to_the_controller_and_its_answer_comes_back(capsys):
    """``econav goal`` against a stand-in controller: a valid goal reaches on_goal, a bad payload
    is counted, and the command prints the navigation answer."""
    from econav.cli import main

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tel = Telemetry("r9", listen=endpoint)
    goals = []

    def on_goal(x, y):  # answer as a controller does: the navigation telemetry with the request
        goals.append((x, y))
        state = "refused" if x > 100 else "planning"
        for _ in range(20):
            tel.publish(
                {**SAMPLE, "navigation": {"requested": [x, y], "state": state, "reason": "off the map"}}
            )
            time.sleep(0.02)

    tel.on_goal(on_goal)
    try:
        session, _ = subscribe("r9", lambda *_: None, connect=endpoint)
        session.put("econav/r9/goal", b'{"x": "far"}')  # refused, counted
        session.close()
        assert main(["goal", "3", "-2", "--robot", "r9", "--connect", endpoint]) == 0
        assert "accepted goal (3.0, -2.0): planning" in capsys.readouterr().out
        assert main(["goal", "300", "0", "--robot", "r9", "--connect", endpoint]) == 1
        assert "refused: off the map" in capsys.readouterr().out
    finally:
        tel.close()
    assert goals == [(3.0, -2.0), (300.0, 0.0)] and tel.bad_goals == 1
