import math

import numpy as np
import pytest

from econav.controller.actions import wheel_speeds
from econav.firmware_sim.plant import RoverPlant
from econav.firmware_sim.sensors import NOISELESS, SensorNoise, SensorSuite
from econav.firmware_sim.world import Obstacle, World
from econav.protocol.timing import PHYSICS_HZ


def ramp_world(grade, obstacles=()):
    xs = np.linspace(-10, 10, 201)
    h = np.tile(np.maximum(xs + 8.0, 0.0) * grade, (201, 1))  # flat for x < -8, then the ramp
    return World("ramp", 0, h, 0.1, -10.0, -10.0, tuple(obstacles), (-9.0, 0.0), (9.0, 0.0))


def drive(plant, action, seconds):
    plant.command(wheel_speeds(action))
    plant.step(round(seconds * PHYSICS_HZ))
    return plant.truth()


@pytest.fixture
def flat():
    with RoverPlant(ramp_world(0.0)) as plant:
        plant.reset(0.0, 0.0, 0.0)
        plant.step(48)
        yield plant


def test_heightfield_matches_the_world_model():
    xs = np.linspace(-10, 10, 201)
    h = 0.05 * (xs[None, :] + 10) + 0.02 * (xs[:, None] + 10) ** 1.5  # varies along x and along y
    w = World("tilted", 0, h, 0.1, -10.0, -10.0, (), (-9.0, 0.0), (9.0, 0.0))
    with RoverPlant(w) as plant:
        for x, y in [(-9.0, 3.0), (-2.0, -4.0), (5.5, 7.0), (8.0, -8.0)]:
            hit = plant._bc.rayTest([x, y, 20.0], [x, y, -20.0])[0]
            assert hit[3][2] == pytest.approx(float(w.height_at(x, y)), abs=1e-3)


def test_full_forward_drives_at_wheel_speed_times_radius(flat):
    t0 = flat.truth()
    t1 = drive(flat, 0, 3.0)
    speed = (t1.position[0] - t0.position[0]) / 3.0
    assert speed == pytest.approx(6.0 * 0.11, rel=0.05)
    assert abs(t1.position[1]) < 0.05
    np.testing.assert_allclose(t1.wheel_speeds, 6.0, atol=0.2)


@pytest.mark.parametrize("action, sign, least_deg", [(2, 1, 60), (4, -1, 60), (3, 1, 2), (5, -1, 2)])
def test_turn_actions_turn_the_right_way(flat, action, sign, least_deg):
    # skid steering scrubs: a spin turns ~90 deg/s (kinematics alone: 190; a real Pioneer 3-AT
    # ~140), a slow turn ~3 deg/s. With isotropic tyre friction a spin managed 69 deg/s on
    # level ground and none on the desert's dunes (wheel_axial_friction_scale).
    yaw0 = flat.truth().yaw
    t = drive(flat, action, 1.0)
    turned = math.remainder(t.yaw - yaw0, 2 * math.pi)
    assert sign * turned > math.radians(least_deg)


def test_spin_turns_in_place(flat):
    p0 = flat.truth().position
    t = drive(flat, 2, 2.0)
    assert np.linalg.norm(t.position[:2] - p0[:2]) < 0.05


def ramp_climb_speed(grade, start_x, rolling_resistance):
    w = ramp_world(grade)
    w = World(w.kind, 0, w.heights, 0.1, -10.0, -10.0, (), w.start, w.goal, rolling_resistance)
    with RoverPlant(w) as plant:
        plant.reset(start_x, 0.0, 0.0)
        plant.step(48)
        x0 = plant.truth().position[0]
        t = drive(plant, 0, 3.0)
        return (t.position[0] - x0) / 3.0, 1.0 - (t.position[0] - x0) / 3.0 / (t.wheel_speeds.mean() * 0.11)


@pytest.mark.parametrize("rolling_resistance", [0.02, 0.05, 0.10])
def test_climbs_its_rated_grade_but_slips_on_a_much_steeper_one(rolling_resistance):
    # driving onto the slope from the flat, it climbs the rated 35 % at nearly full speed
    assert ramp_climb_speed(0.35, -9.5, rolling_resistance)[0] > 0.5
    # from a standstill on the slope, load moves to the rear wheels, which slip: it still
    # climbs 25 % (0.24-0.43 m/s measured); on the rated 35 % it slides back (traction-limited)
    assert ramp_climb_speed(0.25, -7.0, rolling_resistance)[0] > 0.15
    speed, slip = ramp_climb_speed(0.8, -7.0, rolling_resistance)
    assert slip > 0.5  # the wheels spin, the rover hardly moves
    assert speed < 0.0  # slides back down


def test_motion_is_continuous_never_teleports(flat):
    flat.command(wheel_speeds(0))
    last = flat.truth().position
    for _ in range(240):
        flat.step(1)
        now = flat.truth().position
        assert np.linalg.norm(now - last) < 0.7 / PHYSICS_HZ * 1.5
        last = now


def test_range_sensors_see_an_obstacle_ahead():
    w = ramp_world(0.0, [Obstacle(1.5, 0.0, 0.3, 1.0)])
    with RoverPlant(w) as plant:
        plant.reset(0.0, 0.0, 0.0)
        plant.step(10)
        left, right = plant.ranges()
        # sensors on the front face, 0.21 m ahead of the centre: expect 1.5 - 0.27 - 0.21 m
        assert left == pytest.approx(1.5 - math.sqrt(0.3**2 - 0.12**2) - 0.21, abs=0.02)
        assert right == pytest.approx(left, abs=0.01)
        plant.reset(0.0, 0.0, math.pi)  # facing away: nothing within range
        plant.step(10)
        np.testing.assert_allclose(plant.ranges(), 2.0)


def test_bumper_detects_a_collision():
    w = ramp_world(0.0, [Obstacle(1.0, 0.0, 0.2, 1.0)])
    with RoverPlant(w) as plant:
        plant.reset(0.0, 0.0, 0.0)
        plant.step(10)
        assert not plant.obstacle_contact()
        drive(plant, 0, 1.5)
        assert plant.obstacle_contact()


def test_commands_are_clamped_and_checked(flat):
    np.testing.assert_allclose(flat.command([10, -10, 1, 0]), [6.4, -6.4, 1, 0])
    with pytest.raises(ValueError):
        flat.command([1, 2, 3])
    with pytest.raises(ValueError):
        flat.command([1, 2, 3, math.nan])


def test_sensor_noise_is_seeded_and_centred(flat):
    noise = SensorNoise()
    a = SensorSuite(flat, noise, np.random.default_rng(4))
    b = SensorSuite(flat, noise, np.random.default_rng(4))
    assert a.gps() == b.gps()
    fixes = np.array([[f.x, f.y, f.z] for f in (a.gps() for _ in range(400))])
    truth = flat.truth().position
    np.testing.assert_allclose(fixes.mean(axis=0), truth, atol=0.01)
    assert fixes[:, 0].std() == pytest.approx(noise.gps_xy, rel=0.15)
    exact = SensorSuite(flat, NOISELESS, np.random.default_rng(0))
    assert exact.compass() == pytest.approx(flat.truth().yaw)


def test_static_world_has_no_contacts_with_itself():
    # sunk obstacles touch the terrain; with PyBullet's default OR filter they were contact-
    # tested every step, which made the forest 200x slower
    w = ramp_world(0.2, [Obstacle(-2.0, 3.0, 0.2, 1.0), Obstacle(2.0, -3.0, 0.2, 1.0, "sphere")])
    with RoverPlant(w) as plant:
        plant.step(5)
        for ob in plant.obstacle_ids:
            assert plant._bc.getContactPoints(bodyA=plant.terrain_id, bodyB=ob) == ()


def test_pybullet_prints_nothing_on_stdout(capfd):
    # its C code prints "argv[0]=" on connecting: that would corrupt `econav evaluate --json`
    with RoverPlant(ramp_world(0.0)):
        pass
    assert capfd.readouterr().out == ""


def test_the_urdf_is_written_once_per_content_and_a_killed_plant_leaves_no_new_file(tmp_path):
    import dataclasses
    import os
    import signal
    import subprocess
    import sys

    from econav.firmware_sim.rover import PIONEER_3AT
    from econav.firmware_sim.urdf import pioneer_urdf, urdf_file

    a = urdf_file(folder=tmp_path)
    assert a.read_text() == pioneer_urdf() and urdf_file(folder=tmp_path) == a
    heavier = urdf_file(dataclasses.replace(PIONEER_3AT, mass=13.0), folder=tmp_path)
    assert heavier != a and "13.0" not in a.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([a.name, heavier.name])
    code = (
        "import sys, time; from econav.firmware_sim.plant import RoverPlant; "
        "from econav.firmware_sim.worldgen import make_world; "
        "p = RoverPlant(make_world('desert')); print('up', flush=True); time.sleep(60)"
    )
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    for _ in range(2):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
        assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert [p.name for p in (tmp_path / "econav-urdf").iterdir()] == [a.name]
