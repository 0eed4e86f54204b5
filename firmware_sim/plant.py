"""The Pioneer 3-AT plant: PyBullet (DIRECT mode) physics of the rover on a world.

The wheels are velocity-controlled joints with a torque limit, so the rover climbs, stalls and
slips by physics, never by teleporting. The plant knows nothing of noise or rates: sensor
models in :mod:`econav.firmware_sim.sensors` read its ground truth.

Losses: the ground resists rolling with the world's coefficient of rolling resistance
(``World.rolling_resistance``, PyBullet's rolling friction at the wheel contacts, calibrated by
:data:`ROLLING_FRICTION_PER_CRR`); turning resists by the tyres' Coulomb friction as they scrub
sideways. PyBullet's default link damping (0.04), a velocity-proportional drag with no physical
counterpart here, is off. Every physics step feeds the wheels' torques and speeds to a
:class:`econav.firmware_sim.power.BatteryMeter` (``plant.meter``), which the env, the evaluation
and the SIL read as the battery's energy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from econav.firmware_sim._bullet import BulletClient, pybullet, stdout_to_stderr
from econav.firmware_sim.power import PIONEER_POWERTRAIN, BatteryMeter, PowertrainParams
from econav.firmware_sim.rover import PIONEER_3AT, RoverParams
from econav.firmware_sim.urdf import WHEEL_LINKS, urdf_file
from econav.firmware_sim.world import World
from econav.protocol.timing import PHYSICS_DT
from econav.protocol.vehicle import RANGE_SENSORS

SOLVER_ITERATIONS = 10
"""Constraint solver iterations per physics step (PyBullet's default is 50; 10 keeps contact
on a heightfield stable and is 2-3x faster)."""
TERRAIN_FRICTION = 0.8
"""Lateral friction coefficient of the ground [-]."""
SPAWN_DROP = 0.01
"""Gap between the wheels and the terrain when the rover is placed [m]."""
ROLLING_FRICTION_PER_CRR = 0.174
"""PyBullet rolling friction of a wheel per unit coefficient of rolling resistance [m]. Bullet
combines the wheel's rolling friction with the ground's Coulomb friction and caps the contact's
angular impulse by it, so the value that yields a resistance force of C_rr times the normal load
is measured, not derived: driving straight on level ground at 0.66 m/s it gives a metered
resistance within 10 % of C_rr * m * g for C_rr 0.02-0.10 (tests/test_power.py; 0.11 m, the
wheel radius, gives 0.63 of it)."""
SINK = 0.15
"""Depth cylinder obstacles are sunk into the terrain so slopes leave no gap [m]."""

TERRAIN_GROUP = 0b001
"""Collision group of the terrain; also the group PyBullet gives a ray."""
ROVER_GROUP = 0b010
"""Collision group of the rover's links."""
OBSTACLE_GROUP = 0b100
"""Collision group of the obstacles."""
WORLD_MASK = ROVER_GROUP | TERRAIN_GROUP
"""Mask of terrain and obstacles: they meet the rover and rays, never each other, so the static
world costs no contact tests against itself (that alone made steps 50x slower)."""
ROVER_MASK = TERRAIN_GROUP | OBSTACLE_GROUP
"""Mask of the rover's links, and of its range-sensor rays: rays pass through the rover."""


@dataclass(frozen=True)
class RoverTruth:
    """Ground-truth state of the rover."""

    position: NDArray[np.float64]
    """Chassis centre (x, y, z) [m]."""
    yaw: float
    """Heading of the body x axis projected on the ground plane [rad]."""
    roll: float
    """Roll [rad]."""
    pitch: float
    """Pitch [rad], positive nose down (right-hand rule about body y)."""
    velocity: NDArray[np.float64]
    """Chassis linear velocity (vx, vy, vz) [m/s]."""
    yaw_rate: float
    """Angular velocity about world z [rad/s]."""
    wheel_speeds: NDArray[np.float64]
    """Measured wheel angular speeds (FL, FR, RL, RR) [rad/s]."""
    wheel_torques: NDArray[np.float64]
    """Motor torques applied in the last physics step (FL, FR, RL, RR) [N m]."""
    up_z: float
    """z component of the body up axis (1 = level, < 0 = upside down)."""


class RoverPlant:
    """One PyBullet world with one rover. Owns its own physics client; call :meth:`close`."""

    def __init__(
        self,
        world: World,
        rover: RoverParams = PIONEER_3AT,
        dt: float = PHYSICS_DT,
        powertrain: PowertrainParams = PIONEER_POWERTRAIN,
    ) -> None:
        self.world = world
        self.rover = rover
        self.dt = dt
        self.steps = 0
        self.meter = BatteryMeter(powertrain)
        """Battery energy since the last reset (every physics step, settling included)."""
        with stdout_to_stderr():
            self._bc = BulletClient(connection_mode=pybullet.DIRECT)
        bc = self._bc
        bc.setGravity(0, 0, -9.81)
        # collisionFilterMode 0: a pair collides when (groupA & maskB) and (groupB & maskA)
        bc.setPhysicsEngineParameter(
            fixedTimeStep=dt, numSolverIterations=SOLVER_ITERATIONS, numSubSteps=0, collisionFilterMode=0
        )
        self.terrain_id = self._load_terrain()
        self.obstacle_ids = frozenset(self._load_obstacles())
        self._urdf_path = str(urdf_file(rover))
        self.robot_id = -1
        self._wheel_joints: list[int] = []
        self._command = np.zeros(4)
        self.reset(*world.start, world.start_yaw)

    # ---- world -----------------------------------------------------------------------------
    def _load_terrain(self) -> int:
        bc, w = self._bc, self.world
        ny, nx = w.heights.shape
        shape = bc.createCollisionShape(
            pybullet.GEOM_HEIGHTFIELD,
            meshScale=[w.resolution, w.resolution, 1.0],
            heightfieldData=w.heights.ravel().tolist(),  # row j (y) major, column i (x) minor
            numHeightfieldRows=nx,
            numHeightfieldColumns=ny,
        )
        x0, x1, y0, y1 = w.bounds
        # Bullet centres a heightfield on its bounding box: shift it back to world coordinates.
        z_mid = (float(w.heights.max()) + float(w.heights.min())) / 2
        body = bc.createMultiBody(0, shape, basePosition=[(x0 + x1) / 2, (y0 + y1) / 2, z_mid])
        bc.changeDynamics(body, -1, lateralFriction=TERRAIN_FRICTION)
        bc.setCollisionFilterGroupMask(body, -1, TERRAIN_GROUP, WORLD_MASK)
        return int(body)

    def _load_obstacles(self) -> list[int]:
        bc, ids = self._bc, []
        for ob in self.world.obstacles:
            ground = float(self.world.height_at(ob.x, ob.y))
            if ob.shape == "sphere":
                shape = bc.createCollisionShape(pybullet.GEOM_SPHERE, radius=ob.radius)
                z = ground + 0.4 * ob.radius
            else:
                length = ob.height + SINK
                shape = bc.createCollisionShape(pybullet.GEOM_CYLINDER, radius=ob.radius, height=length)
                z = ground - SINK + length / 2
            body = bc.createMultiBody(0, shape, basePosition=[ob.x, ob.y, z])
            bc.setCollisionFilterGroupMask(body, -1, OBSTACLE_GROUP, WORLD_MASK)
            ids.append(body)
        return ids

    # ---- rover -----------------------------------------------------------------------------
    def reset(self, x: float, y: float, yaw: float) -> None:
        """Place a fresh rover at rest at (x, y) facing ``yaw``, wheels just above the ground.

        The rover body is reloaded rather than moved, so its own contact state does not survive
        from a previous episode. The physics is not fully independent of how that episode ended,
        though: a reset after a different episode can settle the rover ~1e-4 m elsewhere, which
        a closed-loop driver then amplifies (docs/design-notes.md). A fresh plant, or the same
        history, repeats a trajectory exactly.
        """
        bc, p = self._bc, self.rover
        if self.robot_id >= 0:
            bc.removeBody(self.robot_id)
        z = float(self.world.height_at(x, y)) + p.wheel_radius + p.axle_to_chassis_centre + SPAWN_DROP
        # Lift by the height change under the wheelbase so no wheel starts inside a slope.
        corners = self.world.height_at(
            x + np.array([1, 1, -1, -1]) * p.body_length / 2, y + np.array([1, -1, 1, -1]) * p.body_width / 2
        )
        z += max(0.0, float(corners.max()) - float(self.world.height_at(x, y)))
        self.robot_id = bc.loadURDF(
            self._urdf_path, [x, y, z], bc.getQuaternionFromEuler([0, 0, yaw]), useFixedBase=False
        )
        names = {
            bc.getJointInfo(self.robot_id, j)[12].decode(): j for j in range(bc.getNumJoints(self.robot_id))
        }
        self._wheel_joints = [names[n] for n in WHEEL_LINKS]
        for link in [-1, *self._wheel_joints]:
            bc.changeDynamics(
                self.robot_id, link, lateralFriction=p.wheel_friction, linearDamping=0.0, angularDamping=0.0
            )
            bc.setCollisionFilterGroupMask(self.robot_id, link, ROVER_GROUP, ROVER_MASK)
        rolling = self.world.rolling_resistance * ROLLING_FRICTION_PER_CRR
        for link in self._wheel_joints:  # the axle is each wheel link's y axis
            bc.changeDynamics(
                self.robot_id,
                link,
                anisotropicFriction=[1.0, p.wheel_axial_friction_scale, 1.0],
                rollingFriction=rolling,
            )
        self.command(np.zeros(4))
        self.steps = 0
        self.meter.reset()

    def command(
        self, wheel_speeds: NDArray[np.float64] | list[float], max_torque: float | None = None
    ) -> NDArray[np.float64]:
        """Set wheel speed targets (FL, FR, RL, RR) [rad/s], clamped to the speed limit; returns them.

        ``max_torque`` [N m] defaults to the rover's torque limit; 0 lets the wheels coast.
        """
        torque = (
            self.rover.wheel_torque_limit
            if max_torque is None
            else min(max_torque, self.rover.wheel_torque_limit)
        )
        w = np.clip(
            np.asarray(wheel_speeds, dtype=np.float64),
            -self.rover.wheel_speed_limit,
            self.rover.wheel_speed_limit,
        )
        if w.shape != (4,) or not np.all(np.isfinite(w)):
            raise ValueError(f"wheel speeds must be 4 finite numbers, got {wheel_speeds!r}")
        self._command = w
        self._bc.setJointMotorControlArray(
            self.robot_id,
            self._wheel_joints,
            pybullet.VELOCITY_CONTROL,
            targetVelocities=w.tolist(),
            forces=[max(torque, 0.0)] * 4,
        )
        return w

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``dt``, metering the battery after each."""
        bc, robot, joints, meter, dt = self._bc, self.robot_id, self._wheel_joints, self.meter, self.dt
        for _ in range(n):
            bc.stepSimulation()
            states = bc.getJointStates(robot, joints)
            meter.update([s[3] for s in states], [s[1] for s in states], dt)
        self.steps += n

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return self.steps * self.dt

    # ---- ground truth ----------------------------------------------------------------------
    def truth(self) -> RoverTruth:
        """Ground-truth pose, velocity and wheel speeds."""
        bc = self._bc
        pos, quat = bc.getBasePositionAndOrientation(self.robot_id)
        lin, ang = bc.getBaseVelocity(self.robot_id)
        r = bc.getMatrixFromQuaternion(quat)  # row-major 3x3: columns are the body axes
        roll, pitch, _ = bc.getEulerFromQuaternion(quat)
        joints = bc.getJointStates(self.robot_id, self._wheel_joints)
        return RoverTruth(
            position=np.array(pos),
            yaw=math.atan2(r[3], r[0]),
            roll=roll,
            pitch=pitch,
            velocity=np.array(lin),
            yaw_rate=ang[2],
            wheel_speeds=np.array([j[1] for j in joints]),
            wheel_torques=np.array([j[3] for j in joints]),
            up_z=r[8],
        )

    def ranges(self) -> NDArray[np.float64]:
        """True distances [m] seen by the left and right range sensors (max range if nothing)."""
        bc = self._bc
        pos, quat = bc.getBasePositionAndOrientation(self.robot_id)
        r = np.array(bc.getMatrixFromQuaternion(quat)).reshape(3, 3)
        starts, ends = [], []
        for sx, sy, sz, syaw in RANGE_SENSORS.poses:
            origin = np.array(pos) + r @ np.array([sx, sy, sz])
            direction = r @ np.array([math.cos(syaw), math.sin(syaw), 0.0])
            starts.append(origin.tolist())
            ends.append((origin + RANGE_SENSORS.range_max * direction).tolist())
        hits = bc.rayTestBatch(starts, ends, collisionFilterMask=ROVER_MASK)
        r_max = RANGE_SENSORS.range_max
        out = np.array([r_max if h[0] < 0 else h[2] * r_max for h in hits])
        ranges: NDArray[np.float64] = np.clip(out, RANGE_SENSORS.range_min, r_max)
        return ranges

    def obstacle_contact(self) -> bool:
        """Whether any part of the rover touches an obstacle (the bumper/touch sensor's truth)."""
        return any(c[2] in self.obstacle_ids for c in self._bc.getContactPoints(bodyA=self.robot_id))

    def close(self) -> None:
        """Disconnect the physics client."""
        if self._bc is not None:
            self._bc.disconnect()
            self._bc = None

    def __enter__(self) -> RoverPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
