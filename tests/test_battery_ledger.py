import numpy as np
import pytest

from econav.controller.battery_ledger import MAX_GAP_RECORDS, BatteryLedger
from econav.protocol.codec import FrameEncoder, FrameId, decode
from econav.protocol.timing import CONTROL_DT, HEARTBEAT_EVERY, SENSOR_TIMEOUT_S

DT = CONTROL_DT


def drive(ledger, cycles, every=HEARTBEAT_EVERY, voltage=12.5, current=2.0, start=0):
    """The loop's order: a cycle, then the frames that arrive before the next SYNC."""
    for k in range(start, start + cycles):
        ledger.advance(k)
        if k % every == 0:
            ledger.reading(k, voltage, current)


def test_constant_power_integrates_exactly():
    led = BatteryLedger(DT)
    drive(led, 500)  # 10 s at 25 W
    led.advance(500)
    assert led.first_cycle == 0 and led.end_cycle == 501
    assert led.energy_j == pytest.approx(25.0 * 501 * DT)
    assert led.readings == 100 and led.gaps == 0 and led.unmetered_s == 0.0
    assert led.power_w == pytest.approx(25.0)


def test_each_reading_is_held_until_the_next():
    led = BatteryLedger(DT)
    led.reading(0, 12.0, 1.0)  # 12 W for cycles 0-4
    for k in range(5):
        led.advance(k)
    led.reading(5, 12.0, 2.0)  # 24 W for cycles 5-9
    for k in range(5, 10):
        led.advance(k)
    assert led.energy_j == pytest.approx((5 * 12.0 + 5 * 24.0) * DT)


def test_nothing_before_the_first_reading():
    led = BatteryLedger(DT)
    for k in range(100):
        led.advance(k)
    assert led.energy_j == 0.0 and led.first_cycle is None and led.end_cycle is None
    assert led.power_w is None and led.summary()["gap_cycles"] == []


def test_a_gap_is_not_bridged():
    led = BatteryLedger(DT)
    hold = round(SENSOR_TIMEOUT_S / DT)  # 25 cycles
    drive(led, 100, voltage=10.0, current=1.0)  # 10 W, readings up to cycle 95
    for k in range(100, 300):  # the driver is silent from cycle 96 on
        led.advance(k)
    assert led.power_w is None
    # the last reading (cycle 95) is held through cycle 95 + hold (0.5 s old), then the ledger stops
    end = 95 + hold + 1
    assert led.energy_j == pytest.approx(10.0 * end * DT)
    assert led.gaps == 1
    assert led.gap_cycles == [(end, 300)]  # still open
    led.reading(300, 10.0, 2.0)  # back, at 20 W: nothing of the gap is filled in from either side
    drive(led, 100, voltage=10.0, current=2.0, start=300)
    assert led.gaps == 1 and led.gap_cycles == [(end, 300)]
    assert led.unmetered_s == pytest.approx((300 - end) * DT)
    assert led.energy_j == pytest.approx((10.0 * end + 20.0 * 100) * DT)
    assert led.end_cycle == 400


def test_up_to_the_timeout_is_bridged():
    hold = round(SENSOR_TIMEOUT_S / DT)
    led = BatteryLedger(DT)
    drive(led, 1000, every=hold, voltage=10.0, current=1.0)  # a reading every 0.5 s: no gap
    assert led.gaps == 0 and led.energy_j == pytest.approx(10.0 * 1000 * DT)
    led = BatteryLedger(DT)
    drive(led, 1000, every=hold + 1, voltage=10.0, current=1.0)  # every 0.52 s: a cycle short each time
    assert led.gaps == 1000 // (hold + 1)
    assert led.unmetered_s == pytest.approx(led.gaps * DT)


def test_cycles_skipped_by_the_loop_are_integrated_with_the_held_reading():
    led = BatteryLedger(DT)
    led.reading(0, 10.0, 1.0)
    led.advance(0)
    led.advance(3)  # two SYNCs lost: cycles 1-3 at once
    assert led.energy_j == pytest.approx(10.0 * 4 * DT) and led.end_cycle == 4
    led.advance(2)  # backwards: nothing
    assert led.end_cycle == 4


def test_a_reading_stamped_with_an_integrated_cycle_counts_from_the_next():
    led = BatteryLedger(DT)
    led.reading(0, 10.0, 1.0)
    led.advance(5)  # through cycle 5 at 10 W
    led.reading(5, 10.0, 3.0)  # arrived after cycle 5 ran: 30 W from cycle 6
    led.advance(6)
    assert led.energy_j == pytest.approx((6 * 10.0 + 30.0) * DT)


def test_the_gap_records_are_bounded():
    led = BatteryLedger(DT)
    for i in range(MAX_GAP_RECORDS + 20):
        led.reading(i * 100, 12.0, 1.0)
        led.advance(i * 100 + 99)
    assert led.gaps == MAX_GAP_RECORDS + 20 and len(led.gap_cycles) == MAX_GAP_RECORDS


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="period_s"):
        BatteryLedger(0.0)
    with pytest.raises(ValueError, match="timeout_s"):
        BatteryLedger(DT, timeout_s=0.001)


def test_the_dbc_bounds_a_reading_to_the_signals_raw_range():
    """Decode range-checks DRIVER_STATE, but BusVoltage and Current span their raw bits (0-25.5 V,
    0-655.35 A): no frame can carry more than that, and nothing below it is refused. The worst a
    single forged reading can add is 25.5 V x 655.35 A over its hold (the module docstring)."""
    enc = FrameEncoder()
    base = {"State": 2, "FaultWatchdog": 0, "FaultOvercurrent": 0, "FaultUndervoltage": 0,
            "FaultNotOperational": 0, "FaultAuthentication": 0, "CommandAge": 0}  # fmt: skip
    top = decode(
        FrameId.DRIVER_STATE,
        enc.encode(FrameId.DRIVER_STATE, {**base, "BusVoltage": 25.5, "Current": 655.35}),
    )
    assert (top["BusVoltage"], top["Current"]) == (pytest.approx(25.5), pytest.approx(655.35))
    for name, value in (("BusVoltage", 25.6), ("Current", 655.4), ("Current", -0.01)):
        with pytest.raises(Exception):  # noqa: B017 - the encoder refuses it (cantools' own error)
            enc.encode(FrameId.DRIVER_STATE, {**base, "BusVoltage": 12.0, "Current": 1.0, name: value})
    # the largest raw values of the two signals decode inside the range: the check refuses none
    raw = bytearray(enc.encode(FrameId.DRIVER_STATE, {**base, "BusVoltage": 12.0, "Current": 1.0}))
    raw[3:6] = b"\xff\xff\xff"  # BusVoltage (byte 3) and Current (bytes 4-5) all ones
    sig = decode(FrameId.DRIVER_STATE, bytes(raw))  # (the E2E CRC is the controller's check before this)
    assert (sig["BusVoltage"], sig["Current"]) == (pytest.approx(25.5), pytest.approx(655.35))
    led = BatteryLedger(DT)
    led.reading(0, float(top["BusVoltage"]), float(top["Current"]))
    led.advance(HEARTBEAT_EVERY - 1)  # held until the next genuine reading, 0.1 s later
    assert led.energy_j == pytest.approx(25.5 * 655.35 * HEARTBEAT_EVERY * DT)
    assert led.energy_j < 1.7e3
    assert np.isfinite(led.energy_j)


def truth_log(power_w, cycles):
    """A truth log whose meter grows by power_w[k] over cycle k."""
    from econav.sil.records import TRUTH_DTYPE

    t = np.zeros(cycles + 1, dtype=TRUTH_DTYPE)
    t["cycle"] = np.arange(cycles + 1)
    t["battery_j"] = np.concatenate([[0.5], 0.5 + np.cumsum(np.asarray(power_w) * DT)])
    return t


def test_the_sil_compares_the_ledger_with_the_meter_over_its_span_without_its_gaps():
    from econav.sil.summary import battery_figures

    power = np.full(600, 20.0)
    power[200:300] = 80.0  # the driver was silent here: the ledger has a gap, the meter goes on
    truth = truth_log(power, 600)
    led = BatteryLedger(DT)
    drive(led, 150, voltage=10.0, current=2.0, start=50)  # readings 50..195
    for k in range(200, 300):
        led.advance(k)  # held through 220, a gap from 221
    drive(led, 300, voltage=10.0, current=2.0, start=300)  # 20 W again from 300 to 599
    b = battery_figures(truth, led.summary())
    assert b["span_cycles"] == [50, 600] and b["gaps"] == 1 and b["gaps_recorded"]
    assert b["metered_run_j"] == pytest.approx((500 * 20.0 + 100 * 80.0) * DT)
    # the ledger held the reading of cycle 195 through cycle 220, then a gap to the reading of
    # cycle 300 (which counts from 301: cycle 300 had run): metered cycles 50-220 and 301-599
    assert led.gap_cycles == [(221, 301)]
    assert b["ledger_j"] == pytest.approx(470 * 20.0 * DT)
    assert b["metered_j"] == pytest.approx((470 * 20.0 + 21 * 60.0) * DT)  # cycles 200-220 at 80 W
    assert b["error"] == pytest.approx(b["ledger_j"] / b["metered_j"] - 1)
    assert battery_figures(truth, None)["error"] is None


def test_the_battery_check_judges_fault_free_drives_only():
    from econav.sil.checks import BATTERY_TOLERANCE, _battery_ledger

    battery = {"ledger_j": 100.0, "metered_j": 110.0, "error": 100 / 110 - 1, "span_s": 20.0,
               "gaps": 0, "unmetered_s": 0.0, "gaps_recorded": True}  # fmt: skip
    assert abs(battery["error"]) > BATTERY_TOLERANCE
    name, ok, detail = _battery_ledger({"battery": battery, "faults": {}, "attack": None})
    assert name == "battery_ledger" and not ok and "-9.09%" in detail
    assert _battery_ledger({"battery": battery, "faults": {"zenoh": False}, "attack": None})[1] is False
    for faults in ({"drop": 0.3}, {"attack": "fuzz"}):
        assert _battery_ledger({"battery": battery, "faults": faults, "attack": None})[1]
    good = {**battery, "ledger_j": 108.0, "error": 108 / 110 - 1}
    assert _battery_ledger({"battery": good, "faults": {}, "attack": None})[1]
    # on a bus the run does not own, a forger the scenario did not declare: the ledger counted
    # its frames, and says so
    forged = {**good, "forged": 2}
    external = {"hub": False, "interface": "socketcan", "channel": "vcan0"}
    name, ok, detail = _battery_ledger({"battery": forged, "faults": {}, "attack": None, "bus": external})
    assert ok and "found DRIVER_STATE forged" in detail and "2 forged" in detail
    # on its own hub nobody else sends DRIVER_STATE: frames counted forged are a controller fault
    for bus in ({"hub": True, "interface": "socketcand"}, None):
        name, ok, detail = _battery_ledger({"battery": forged, "faults": {}, "attack": None, "bus": bus})
        assert not ok and "refused as forged on a fault-free hub" in detail
    # with a fault injected (bit flips make frames that look forged) it is reported, not judged
    bus = {"hub": True, "interface": "socketcand"}
    assert _battery_ledger({"battery": forged, "faults": {"corrupt": 0.01}, "attack": None, "bus": bus})[1]
