"""The runner on a bus: what queued before its loop started is discarded, not judged."""

import can
from test_controller_loop import GOAL, FixedPolicy

from econav.controller.loop import LoopConfig, OnboardController
from econav.controller.runner import DRAIN_MAX_FRAMES, ControllerRunner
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
