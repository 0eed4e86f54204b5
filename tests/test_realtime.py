"""Real-time scheduling of the loop thread: asked, granted or refused with the reason, and always
given back when the loop ends."""

import os
import threading

import can
import pytest
from test_controller_loop import GOAL, FixedPolicy

from econav.controller import realtime
from econav.controller.loop import LoopConfig, OnboardController
from econav.controller.realtime import RealtimeRequest, enter, leave
from econav.controller.runner import ControllerRunner
from econav.errors import RealtimeError
from econav.protocol.secoc import DEVELOPMENT_KEY
from econav.sil.checks import check
from econav.sil.scenario import Expect


def fifo_permitted():
    def probe(out):
        try:
            leave(enter(RealtimeRequest(priority=1)))
            out.append(True)
        except RealtimeError:
            out.append(False)

    out = []
    t = threading.Thread(target=probe, args=(out,))
    t.start()
    t.join()
    return out[0]


needs_fifo = pytest.mark.skipif(not fifo_permitted(), reason="this user may not use SCHED_FIFO")


def in_thread(fn):
    """Run ``fn`` on a fresh thread (scheduling changes stay off pytest's); its result or error."""
    box = {}

    def body():
        try:
            box["result"] = fn()
        except BaseException as e:  # handed back to the test
            box["error"] = e

    t = threading.Thread(target=body)
    t.start()
    t.join(30)
    assert not t.is_alive()
    if "error" in box:
        raise box["error"]
    return box["result"]


@pytest.mark.parametrize("priority", [0, 100, -1, True])
def test_a_priority_outside_1_to_99_is_refused(priority):
    with pytest.raises(RealtimeError, match="priority must be an integer 1-99"):
        RealtimeRequest(priority=priority)


def test_a_cpu_this_process_may_not_use_is_refused():
    cpu = max(os.sched_getaffinity(0)) + 1
    with pytest.raises(RealtimeError, match=f"--cpu {cpu}: this process may run on CPUs"):
        in_thread(lambda: enter(RealtimeRequest(cpu=cpu)))


def test_a_refused_priority_names_what_grants_it_and_leaves_the_thread_as_it_was(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    cpu = min(os.sched_getaffinity(0))

    def attempt():
        before = realtime.current()
        with pytest.raises(RealtimeError, match=r"refuses SCHED_FIFO.*CAP_SYS_NICE.*rtprio"):
            enter(RealtimeRequest(priority=40, cpu=cpu))
        return before, realtime.current()

    before, after = in_thread(attempt)
    assert after == before  # the affinity set first was put back


@needs_fifo
def test_enter_gives_the_thread_fifo_and_one_cpu_and_leave_restores_both():
    cpu = min(os.sched_getaffinity(0))

    def cycle():
        before = realtime.current()
        grant = enter(RealtimeRequest(priority=20, cpu=cpu))
        during = realtime.current()
        leave(grant)
        return before, during, realtime.current(), grant

    before, during, after, grant = in_thread(cycle)
    assert during == {"policy": "SCHED_FIFO", "priority": 20, "cpus": [cpu]}
    assert after == before and before["policy"] == "SCHED_OTHER"
    assert grant.summary()["rt_priority"] == 20 and grant.summary()["cpu"] == cpu
    assert grant.memory_locked or grant.memory_note  # locked, or it says why not
    assert realtime.current()["policy"] == "SCHED_OTHER"  # pytest's own thread never changed


@needs_fifo
def test_the_runner_cycles_under_fifo_and_gives_it_back_when_the_loop_ends():
    seen = []
    controller = OnboardController(FixedPolicy(0), DEVELOPMENT_KEY, LoopConfig(goal=GOAL))

    def drive():
        with can.Bus(interface="virtual", channel="rt-test", receive_own_messages=False) as bus:
            runner = ControllerRunner(
                controller,
                bus,
                mode="timer",
                on_cycle=lambda _out: seen.append(realtime.current()["policy"]),
                realtime=RealtimeRequest(priority=10),
            )
            runner.run(max_cycles=5)
        return runner.granted, realtime.current()

    granted, after = in_thread(drive)
    assert seen == ["SCHED_FIFO"] * 5
    assert granted is not None and granted.priority == 10 and after["policy"] == "SCHED_OTHER"


def summary(granted, p99_ms, overruns=3):
    return {
        "outcome": "goal",
        "reason": "goal reached",
        "loop": {"overruns": overruns, "sync_to_command": {"p99_ms": p99_ms}},
        "realtime": None if granted is None else {"granted": granted},
        "files": [],
    }


@pytest.mark.parametrize("granted", [True, False, None])
def test_wall_clock_checks_fail_when_missed_and_are_marked_timing_whatever_the_priority(tmp_path, granted):
    (tmp_path / "can.log").write_text("")
    expect = Expect(max_overruns=0, max_command_latency_p99_ms=1.0)
    checks = {c["name"]: c for c in check(expect, summary(granted, 4.0), None, tmp_path)}
    for name in ("overruns", "command_latency"):
        assert not checks[name]["ok"] and checks[name]["timing"] is True
    checks = {c["name"]: c for c in check(expect, summary(granted, 0.5, overruns=0), None, tmp_path)}
    assert checks["overruns"]["ok"] and checks["command_latency"]["ok"]
    assert not checks["outcome"]["timing"]


@pytest.mark.parametrize(
    "flags, says",
    [
        (["--rt-priority", "0"], "priority must be an integer 1-99, got 0"),
        (["--cpu", "4096"], "--cpu 4096: this process may run on CPUs"),
    ],
)
def test_econav_run_refuses_bad_real_time_options_before_joining_the_bus(flags, says, capsys):
    from econav.cli import main

    code = main(["run", "--policy", "policies/desert.onnx", "--no-telemetry", *flags])
    assert code == 2 and says in capsys.readouterr().err


@pytest.mark.parametrize(
    "faults, judged_on_bus", [({}, True), ({"rogue": True}, False), ({"corrupt": 0.02}, False)]
)
def test_with_foreign_frames_on_the_bus_the_speed_limit_is_what_the_driver_accepted(
    tmp_path, faults, judged_on_bus
):
    # a bit-flipped copy of a wheel command (a rogue run with corrupt = 0.02): 8.56 rad/s, refused by
    # the driver on its CRC; the controller never sent it
    (tmp_path / "can.log").write_text("(1.0) vcan0 100#9B44610995286663\n")
    s = {**summary(None, 0.5), "faults": faults, "max_accepted_command_rad_s": 6.0}
    checks = {c["name"]: c for c in check(Expect(), s, None, tmp_path)}
    assert checks["speed_limit"]["ok"] is not judged_on_bus, checks["speed_limit"]
