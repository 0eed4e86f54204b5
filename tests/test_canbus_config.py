import argparse

import pytest

from econav.commands.canbus import add_can_arguments, bus_config


def parse(*argv):
    p = argparse.ArgumentParser()
    add_can_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture
def no_python_can_config(monkeypatch, tmp_path):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", "CAN_BITRATE"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.chdir(tmp_path)  # no ./can.ini


def test_default_is_the_loopback_hub(no_python_can_config):
    assert bus_config(parse()) == {
        "interface": "socketcand",
        "channel": "vcan0",
        "host": "127.0.0.1",
        "port": 29536,
        "tcp_tune": True,
    }


def test_python_can_configuration_applies_without_flags(no_python_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "test")
    config = bus_config(parse())
    assert config["interface"] == "virtual" and config["channel"] == "test"


def test_socketcan_on_linux_needs_no_host(no_python_can_config):
    assert bus_config(parse("--can-interface", "socketcan", "--can-channel", "vcan0")) == {
        "interface": "socketcan",
        "channel": "vcan0",
    }


def test_flags_and_options(no_python_can_config):
    config = bus_config(
        parse("--can-port", "30000", "--can-option", "tcp_tune=false", "--can-option", "x=1.5")
    )
    assert config["port"] == 30000 and config["tcp_tune"] is False and config["x"] == 1.5
    with pytest.raises(ValueError, match="KEY=VALUE"):
        bus_config(parse("--can-option", "nonsense"))


def test_unreachable_bus_is_a_clear_error(no_python_can_config, capsys):
    from econav.cli import main

    assert main(["sim", "--world", "desert", "--can-port", "1", "--max-cycles", "1"]) == 2
    err = capsys.readouterr().err
    assert "cannot open the CAN bus" in err and "econav bus" in err


def test_python_can_socketcand_config_gets_the_hub_defaults(no_python_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcand")
    config = bus_config(parse())
    assert (config["host"], config["port"], config["channel"]) == ("127.0.0.1", 29536, "vcan0")


def test_only_loopback_hubs(no_python_can_config):
    with pytest.raises(ValueError, match="loopback only"):
        bus_config(parse("--can-host", "10.1.2.3"))
