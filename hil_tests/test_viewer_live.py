"""The drive as a person sees it: a real-time SIL drive with ``econav view`` attached, its page in
headless Chromium (two screenshots seconds apart: the rover moved), a Foxglove WebSocket client
decoding the live channels with the schemas they advertise, and the MCAP read back (its channels,
schemas and a log that spans the drive's sim time, in real time and in lockstep)."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import econav.sil.run as sil_run
from econav.controller.telemetry import TOPICS
from econav.sil import Scenario, run_scenario
from econav.sil.recorder import Recorder
from econav.viewer.browser import Chromium, chromium_path
from econav.viewer.client import FoxgloveClient, message_class
from econav.viewer.scene import channel_specs

ROVER_RGB = (255, 0, 255)
"""The page draws the rover in pure magenta, a colour nothing else on it has."""


def recording(monkeypatch):
    """The run's recorders as run.py makes them (collected, not changed: the drive's own wiring
    of scenario, endpoint and truth.csv is what is tested)."""
    made = []

    def make(*args, **kwargs):
        made.append(Recorder(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(sil_run, "Recorder", make)
    return made


def rover_centre(png: Path) -> tuple[float, float] | None:
    """The centroid [px] of the rover's magenta on a screenshot, None if it is not drawn."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    mask = (rgb[..., 0] > 230) & (rgb[..., 1] < 40) & (rgb[..., 2] > 230)
    if mask.sum() < 30:
        return None
    ys, xs = np.nonzero(mask)
    return float(xs.mean()), float(ys.mean())


def read_mcap(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: (c, summary.schemas[c.schema_id]) for c in summary.channels.values()}
        messages = {}
        for schema, channel, m in reader.iter_messages():
            messages.setdefault(channel.topic, []).append((m.log_time, m.publish_time, schema, m.data))
    return channels, messages


def check_recording(path, summary):
    """Every channel with its schema; the log spans the drive's sim time; messages decode."""
    channels, messages = read_mcap(path)
    specs = {s.topic: s for s in channel_specs("rover1")}
    assert set(channels) == set(specs)
    for topic, (channel, schema) in channels.items():
        s = specs[topic]
        assert (channel.message_encoding, schema.name, schema.encoding, schema.data) == (
            s.encoding, s.schema_name, s.schema_encoding, s.schema,
        )  # fmt: skip
    for topic in ("/tf/estimated", "/tf/truth", "/world/terrain", "/route/oracle", "/route/driven", "/gps"):
        _, _, schema, data = messages[topic][-1]
        message_class(schema.name, schema.data).FromString(data)  # decodes with its own schema
    poses = messages["econav/rover1/pose"]
    span_s = (poses[-1][0] - poses[0][0]) / 1e9
    truth = messages["econav/rover1/sil/truth"]
    assert (truth[-1][0] - truth[0][0]) / 1e9 == pytest.approx(summary["sim_time_s"], abs=0.1)
    # the controller's cycles, from its first estimate: within the sim's, which runs on a little
    assert span_s == pytest.approx(summary["loop"]["cycles"] * 0.02, abs=0.5)
    assert poses[-1][0] / 1e9 <= summary["sim_time_s"] + 0.02
    assert len(truth) == pytest.approx(summary["sim_time_s"] / 0.02, abs=3)
    for topic in TOPICS:
        assert len(messages[f"econav/rover1/{topic}"]) > 0.9 * len(poses), topic
    energy = [json.loads(m[3]) for m in messages["econav/rover1/energy"]]
    assert energy[-1]["battery_j"] > 0 and energy[-1]["estimated"] >= 0
    publish = [m[1] for m in poses]
    return span_s, (publish[-1] - publish[0]) / 1e9


def test_a_live_drive_in_the_browser_and_in_a_foxglove_client(tmp_path, monkeypatch):
    if chromium_path() is None:  # CI installs it (.ci/run); elsewhere the browser part is skipped
        if os.environ.get("CI"):
            pytest.fail("CI must install Debian's chromium (apt-get install chromium) for this test")
        pytest.skip("needs Debian's chromium (apt-get install chromium)")
    scn = Scenario(name="view", world="desert", realtime=True, max_seconds=60)
    made = recording(monkeypatch)
    result = {}
    drive = threading.Thread(target=lambda: result.update(run_scenario(scn, tmp_path / "run", progress=None)))
    drive.start()
    view = browser = client = None
    try:
        deadline = time.monotonic() + 60
        while not made and time.monotonic() < deadline:
            time.sleep(0.1)
        recorder = made[0]
        cmd = [sys.executable, "-m", "econav", "view", "--connect", recorder.endpoint, "--port", "0"]
        view = subprocess.Popen(
            [*cmd, "--http-port", "0", "--seconds", "120"], stdout=subprocess.PIPE, text=True
        )
        urls = {}
        for line in view.stdout:
            if line.startswith(("page", "foxglove")):
                urls[line.split()[0]] = line.split()[1]
            if line.startswith("attached"):
                break
        client = FoxgloveClient(urls["foxglove"])
        live = {}
        while len(client.channels) < len(channel_specs("rover1")):
            client.recv()
        client.subscribe(["/tf/estimated", "econav/rover1/energy", "/world/terrain", "/ranges/left"])

        def listen():
            try:
                while True:
                    m = client.recv()
                    if m is not None:
                        live.setdefault(m.topic, []).append(m)
            except (OSError, ConnectionError):
                pass  # closed at the end

        threading.Thread(target=listen, daemon=True).start()
        while (recorder.latest.get("status") or {}).get(
            "status"
        ) != "driving" and time.monotonic() < deadline:
            time.sleep(0.1)
        browser = Chromium()
        browser.open(urls["page"], settle_s=1.0)
        while (
            not browser.evaluate("window.econav.world && window.econav.pose") and time.monotonic() < deadline
        ):
            time.sleep(0.2)
        shots = []
        for name in ("first", "second"):
            state = browser.evaluate("({renders: window.econav.renders, pose: window.econav.pose})")
            shots.append((time.monotonic(), state, browser.screenshot(tmp_path / f"{name}.png")))
            if name == "first":
                time.sleep(4.0)
        (t1, s1, png1), (t2, s2, png2) = shots
        c1, c2 = rover_centre(png1), rover_centre(png2)
        assert c1 is not None and c2 is not None, "the rover is not drawn"
        moved_px = float(np.hypot(c2[0] - c1[0], c2[1] - c1[1]))
        assert moved_px > 20, (c1, c2)  # ~0.5 m/s for 4 s: ~2 m, ~90 px on the page's 20 m map
        assert np.hypot(s2["pose"][0] - s1["pose"][0], s2["pose"][1] - s1["pose"][1]) > 1.0
        rate = (s2["renders"] - s1["renders"]) / (t2 - t1)
        # live, not a picture: it redrew as the drive's messages came (at most 20 a second by
        # design, 19.8 measured on an idle machine, 7.6 under a loaded CI's software rendering)
        assert rate >= 2, f"the page redrew {rate:.1f} times a second"
        print(f"rover moved {moved_px:.0f} px; page redraws {rate:.1f}/s")
    finally:
        if browser is not None:
            browser.close()
        drive.join(timeout=180)
        if client is not None:
            client.close()
        if view is not None:
            view.terminate()
            view.wait(30)
    assert result["outcome"] == "goal"
    tf = [m.message.translation for m in live["/tf/estimated"]]
    assert len(tf) > 100 and np.hypot(tf[-1].x - tf[0].x, tf[-1].y - tf[0].y) > 2.0
    assert live["/world/terrain"][0].message.entities[0].triangles[0].points  # the terrain, decoded
    assert live["econav/rover1/energy"][-1].message["battery_j"] > 0
    assert list(live["/ranges/left"][-1].message.ranges)
    span_s, publish_s = check_recording(tmp_path / "run" / "telemetry.mcap", result)
    assert publish_s == pytest.approx(span_s, rel=0.2)  # real time: the wall clock kept pace


def test_a_lockstep_recording_spans_the_drives_sim_time(tmp_path, monkeypatch):
    """In lockstep the sim runs faster than the wall clock; the log still spans the sim time."""
    scn = Scenario(name="view-lockstep", world="desert", max_seconds=90)
    recording(monkeypatch)
    summary = run_scenario(scn, tmp_path, progress=None)
    assert summary["outcome"] == "goal"
    span_s, publish_s = check_recording(tmp_path / "telemetry.mcap", summary)
    print(f"log {span_s:.2f} s of sim time, written over {publish_s:.2f} s of wall time")
