"""The runner on a bus: what queued before its loop started is discarded, not judged."""

import can
import pytest
from test_controller_loop import GOAL, FixedPolicy

from econav.controller.loop import LoopConfig, OnboardController
from econav.controller.runner import DRAIN_MAX_FRAMES, ControllerRunner, LoopStats, Series
from econav.protocol.codec import FrameEncoder, FrameId
from econav.protocol.secoc import DEVELOPMENT_KEY


def test_frames_queued_before_the_loop_are_drained_not_read_as_an_attack():
    controller = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=GOAL))
    enc = FrameEncoder()
    with (
        can.Bus(interface="virtual", channel="drain-test") as sender,
        can.Bus(interface="virtual", channel="drain-test") as bus,
    ):
        for _ in range(30):  # 0.6 s of a compass the controller was too busy loading to read
            data = enc.encode(FrameId.COMPASS, {"Heading": 0.5})
            sender.send(can.Message(arbitration_id=FrameId.COMPASS, data=data, is_extended_id=False))
        runner = ControllerRunner(controller, bus, mode="timer")
        stats = runner.run(max_cycles=3)
    assert stats.drained == 30 and stats.summary()["drained_at_start"] == 30
    assert not controller.attacked and not controller.counters.rejected


def test_a_flood_is_drained_only_up_to_its_bound():
    class Flood:
        def recv(self, timeout=None):
            return can.Message(arbitration_id=FrameId.COMPASS, data=bytes(8), is_extended_id=False)

    controller = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=GOAL))
    runner = ControllerRunner(controller, Flood(), mode="timer")
    runner._drain()
    assert runner.stats.drained == DRAIN_MAX_FRAMES


def test_timing_series_hold_a_bounded_window_and_the_maximum_of_the_whole_run():
    s = Series(capacity=100)
    s.add(-0.5)  # 500 ms, once, long ago: still the maximum
    for i in range(1000):
        s.add(0.001 * (i % 10))
    assert len(s) == 1001 and len(s.values()) == 100
    summary = s.summary()
    assert summary["max_ms"] == 500.0
    assert summary["p50_ms"] == pytest.approx(4.5, abs=0.5) and summary["p99_ms"] == pytest.approx(9.0)
    assert Series().summary() is None


def test_period_error_is_each_interval_between_starts_minus_the_period():
    stats = LoopStats(period=0.02)
    for t in (0.0, 0.02, 0.045, 0.06):
        stats.started(t)
    assert sorted(stats.period_error.values()) == pytest.approx([-0.005, 0.0, 0.005])
    assert stats.summary()["period_error"]["max_ms"] == pytest.approx(5.0)
