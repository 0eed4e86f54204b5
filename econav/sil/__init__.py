"""Software-in-the-loop runs: the loopback CAN hub, the simulated rover and the onboard
controller as three processes, with a telemetry recorder and optional faults.

:func:`run_scenario` starts, in order: the Zenoh recorder (listening, so the controller's first
cycle is recorded), ``econav bus`` (with its traffic log and hub faults), ``econav run`` (the
controller, which connects to the bus and waits for SYNC), then ``econav sim`` (which starts
the clock once it is on the bus). It waits for the controller to stop (goal, collision, or its
time limit), stops the sim and the hub, and writes the run folder:

| file              | what                                                               |
|-------------------|--------------------------------------------------------------------|
| can.log           | every CAN frame the hub forwarded (python-can .log, `cantools decode`) |
| telemetry.mcap    | Foxglove schemas and JSON with generated schemas, log time = sim time |
| truth.csv         | the plant's true pose and metered battery energy every cycle (`econav sim --truth`) |
| controller.json   | the controller's own summary (`econav run --summary`)               |
| sim.json          | the sim's and the motor driver's counters (`econav sim --summary`)  |
| path.png          | terrain, obstacles, the oracle's route, the drive by energy (not with draw=False) |
| summary.json      | the outcome, ECEM and battery energies, path, oracle, loop figures, rejected frames |
| *.out             | each process's own output                                          |

Every process it starts is stopped before it returns, also on Ctrl-C, and what was recorded
up to then is kept and summarised.

| module        | job                                                                  |
|---------------|----------------------------------------------------------------------|
| ``scenario``  | the scenario file's schema (:class:`Scenario`, its faults and expectations) |
| ``processes`` | child processes that are always stopped; ports and readiness waits    |
| ``recorder``  | Zenoh telemetry to MCAP, and the latest value per topic              |
| ``rogue``     | the rogue node that forges and replays wheel commands                |
| ``simclock``  | the sim's clock as seen on the bus (SYNC cycles)                     |
| ``run``       | :func:`run_scenario`: start, watch and stop the processes            |
| ``records``   | readers of the run folder's recordings (truth.csv, can.log, JSON)    |
| ``summary``   | summary.json from what was recorded                                 |
| ``checks``    | the scenario's expectations against the summary and the recordings   |
"""

from econav.sil.processes import free_port, wait_port
from econav.sil.records import read_frames, read_truth
from econav.sil.run import run_scenario
from econav.sil.scenario import Expect, Scenario, ScenarioFaults, load_scenario

__all__ = [
    "Expect",
    "Scenario",
    "ScenarioFaults",
    "free_port",
    "load_scenario",
    "read_frames",
    "read_truth",
    "run_scenario",
    "wait_port",
]
