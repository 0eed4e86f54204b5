"""The SIL's process table records how each child ended: by itself (with the error it died with)
or ended by the run."""

import time

from econav.sil.checks import check
from econav.sil.processes import Processes, free_port, wait_port
from econav.sil.scenario import Expect


def test_a_child_that_dies_is_reported_with_its_last_line_and_one_the_run_stops_is_not(tmp_path):
    procs = Processes(tmp_path)
    dead = procs.start("bad", ["bus", "--port", "-1"])
    port = free_port()
    wait_port(port, procs.start("hub", ["bus", "--port", str(port), "--status-every", "0"]), 20.0)
    dead.wait(20.0)
    procs.start("killed", ["bus", "--port", str(free_port()), "--status-every", "0"])
    time.sleep(0.2)
    procs.kill("killed")
    procs.stop_all()
    exits = procs.exits()
    assert exits["bad"] == {
        "rc": 2,
        "by_itself": True,
        "last_line": "econav bus: error: --port must be 0..65535, got -1",
    }
    assert exits["hub"]["by_itself"] is False and "last_line" not in exits["hub"]
    assert exits["killed"] == {"rc": -9, "by_itself": False}


def test_the_processes_check_fails_on_a_child_that_died_by_itself(tmp_path):
    (tmp_path / "can.log").write_text("")
    summary = {
        "outcome": "driving",
        "reason": "driving",
        "max_wheel_speed_rad_s": 0.0,
        "faults": {},
        "files": [],
    }
    died = {"sim": {"rc": 1, "by_itself": True, "last_line": "RuntimeError: boom"}}
    fine = {"sim": {"rc": -15, "by_itself": False}, "controller": {"rc": 0, "by_itself": True}}
    checks = {c["name"]: c for c in check(Expect(), {**summary, "processes": died}, None, tmp_path)}
    assert not checks["processes"]["ok"]
    assert checks["processes"]["detail"] == "sim exited by itself with rc 1: RuntimeError: boom"
    checks = {c["name"]: c for c in check(Expect(), {**summary, "processes": fine}, None, tmp_path)}
    assert checks["processes"]["ok"]
