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


def compass_burst(controller, k, n):
    enc = FrameEncoder()
    for _ in range(n):
        controller.receive(FrameId.COMPASS, enc.encode(FrameId.COMPASS, {"Heading": 0.5}), k)


def test_a_late_loop_takes_its_backlog_and_only_then():
    plain = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=GOAL))
    compass_burst(plain, 5, 8)  # 8 in one cycle from one id: a second sender walking the counter
    assert plain.counters.rejected.get("too_many_frames") == 4

    late = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=GOAL))
    late.expect_backlog(5, 6)  # the loop was 6 periods late: 6 more frames of each id are its own
    compass_burst(late, 5, 8)
    assert not late.counters.rejected
    enc = FrameEncoder()
    enc.counters[FrameId.COMPASS] = 7  # the same sender, in sequence, one cycle on: no allowance left
    for _ in range(6):
        late.receive(FrameId.COMPASS, enc.encode(FrameId.COMPASS, {"Heading": 0.5}), 6)
    assert late.counters.rejected.get("too_many_frames") == 2


def test_an_overrun_in_timer_mode_tells_the_controller_what_it_missed():
    controller = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=GOAL))
    seen = []
    controller.expect_backlog = lambda k, periods: seen.append((k, periods))  # type: ignore[method-assign]
    t = [0.0]

    def clock():
        return t[0]

    class Idle:
        def recv(self, timeout=None):
            t[0] += max(timeout or 0.0, 0.0005)
            return None

        def send(self, msg):
            if len(seen) == 0 and t[0] > 0.05:
                t[0] += 0.1  # the host takes the vCPU for 100 ms mid-cycle

    runner = ControllerRunner(controller, Idle(), mode="timer", clock=clock)
    runner.run(max_cycles=6)
    assert runner.stats.overruns == 1 and len(seen) == 1
    k, periods = seen[0]
    assert 1 <= k <= 6  # the cycle after the late one
    assert periods in (5, 6)  # 100 ms at 50 Hz: the periods skipped, and the one it ran late in
