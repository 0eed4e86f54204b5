"""The onboard controller: the fixed-rate loop, the estimator, the state vector (Eq 11), ECEM
energy, the ONNX policy runtime and Zenoh telemetry.

Installs and runs with the base dependencies alone (no torch, pybullet or gymnasium): it is
the code that runs on the robot.
"""
