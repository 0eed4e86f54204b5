"""The simulated rover: terrain and worlds, the PyBullet plant, sensor models, the motor-driver
firmware and the loopback CAN hub (the ``[sim]`` extra).
"""
