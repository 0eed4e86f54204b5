"""The one exception family of econav.

Every error that a bad input causes (a file, a CAN frame, a CLI flag, a model, a checkpoint)
is an :class:`EconavError`; its message names the input and the problem. The CLI turns any of
them into exit code 2 with that message (:func:`econav.cli.main`). Each class also derives
from the built-in it refines (``ValueError`` mostly), so ``except ValueError`` keeps working.

This module imports nothing: every layer, the onboard controller included, may use it.
"""

from __future__ import annotations


class EconavError(Exception):
    """Root of econav's exceptions: a refused input, with a message that says which and why."""


class ConfigError(EconavError, ValueError):
    """A TOML file (training config, experiment, scenario) is unreadable, not TOML, or holds an
    unknown key or a bad value (:mod:`econav.tomlfile`)."""


class ScenarioError(ConfigError):
    """A SIL scenario file is unreadable or names unknown settings (:mod:`econav.sil`)."""


class ExperimentError(ConfigError):
    """An experiment file is unreadable or inconsistent (:mod:`econav.training.experiments`)."""


class DecodeError(EconavError, ValueError):
    """A CAN frame cannot be decoded (:func:`econav.protocol.codec.decode`). ``reason`` says
    why, for the receivers' counters: "unknown_id", "length", "payload" (bytes the DBC cannot
    decode), "range" (a signal outside its DBC range) or "enum" (a value no state has)."""

    def __init__(self, message: str, reason: str = "payload") -> None:
        super().__init__(message)
        self.reason = reason


class ProtocolError(EconavError, ValueError):
    """A socketcand line the loopback hub cannot parse (:mod:`econav.firmware_sim.canhub`)."""


class PolicyError(EconavError, ValueError):
    """An ONNX policy is unreadable, fails its content hash, or does not fit the controller
    (:mod:`econav.controller.policy`). ``check`` names the failed check: "file", "ops",
    "metadata" or "signature"."""

    def __init__(self, message: str, check: str = "metadata") -> None:
        super().__init__(message)
        self.check = check


class PathFileError(EconavError, ValueError):
    """A path CSV for ``econav energy`` is unreadable or malformed
    (:mod:`econav.controller.pathfile`)."""


class SteepDescentError(EconavError, ValueError):
    """A descent steeper than ECEM's 45 degree domain (:mod:`econav.controller.energy`)."""


class CheckpointError(EconavError, ValueError):
    """A training checkpoint is unreadable or belongs to another run
    (:mod:`econav.training.checkpoint`)."""


class NoRouteError(EconavError, RuntimeError):
    """A planner finds no route between start and goal (:mod:`econav.training.oracle`,
    :mod:`econav.controller.planner`)."""


class PlannerError(EconavError, RuntimeError):
    """The onboard planner process died or did not answer in time
    (:mod:`econav.controller.navigator`)."""


class MapError(EconavError, ValueError):
    """A terrain map file is unreadable or not a map (:mod:`econav.controller.map_file`)."""


class CommandError(EconavError):
    """A CLI command refuses its arguments (:mod:`econav.cli`)."""


class RealtimeError(EconavError):
    """Real-time scheduling or CPU affinity asked for the loop thread is invalid or refused by
    the OS (:mod:`econav.controller.realtime`); the message names the setting and what grants it."""
