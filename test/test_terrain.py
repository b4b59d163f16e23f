"""Uneven ground: a random heightfield of +-1 cm and a 5 degree slope (uphill along +x).

The backend's grounds measured with pybullet ray tests, the robot's start on them,
and the whole controller (config/tuned.yaml) walking and trotting on each, lockstep.
"""
import math

import numpy as np
import pytest

from quad_stability.gait import GaitPattern
from quad_stability.legs import FOOT_RADIUS, LEG_NAMES, LegGeometry
from quad_stability.params import ParameterError, resolve
from quad_stability.paths import share_path
from quad_stability.rotations import quat_to_rotation
from quad_stability.state_machine import LocomotionPlanner
from quad_stability.swing import ground_plane_through_feet
from quad_stability_sim.closed_loop import ClosedLoop
from quad_stability_sim.monitor import CommandStep
from quad_stability_sim.pybullet_backend import PybulletBackend, SimConfig
from quad_stability_sim.stack import InProcessStack

AMPLITUDE_M = 0.01
SLOPE_RAD = math.radians(5.0)
STAND_HEIGHT_M = 0.315
TOTAL_MASS_KG = 10.5
G = 9.81

DURATION_S = 5.0
SETTLE_S = 1.0  # progress is counted from here (start from the stand, command ramp)
MIN_PROGRESS = 0.6  # of the commanded distance
MAX_TILT_RAD = 0.15
HEIGHT_ABOVE_GROUND_M = (0.27, 0.36)  # base over the ground under it, the whole run


def ground_z_by_ray(sim, points_xy):
    """Ground height (m) under each world x-y by a pybullet ray straight down; each must hit the ground."""
    hits = sim.client.rayTestBatch([[x, y, 1.0] for x, y in points_xy], [[x, y, -1.0] for x, y in points_xy])
    assert all(hit[0] == sim.ground_id for hit in hits)
    return np.array([hit[3][2] for hit in hits]), np.array([hit[4] for hit in hits])


def off_the_robot(points_xy):
    """The points a ray from above reaches without meeting the robot standing at the origin."""
    return points_xy[(np.abs(points_xy[:, 0]) > 0.4) | (np.abs(points_xy[:, 1]) > 0.3)]


def heightfield_vertices_xy(rng, n, half_side_m, cell_m):
    """n random grid vertices (where the heightfield's heights are exactly its data) in the square."""
    k = int(half_side_m / cell_m)
    return off_the_robot(rng.integers(-k, k + 1, size=(4 * n, 2)) * cell_m)[:n]


def test_heightfield_is_random_within_the_amplitude_and_seeded():
    config = SimConfig(ground="heightfield")
    rng = np.random.default_rng(0)
    vertices_xy = heightfield_vertices_xy(rng, 300, 4.5, config.ground_cell_size_m)
    with PybulletBackend(config) as sim:
        z_m, _ = ground_z_by_ray(sim, vertices_xy)  # several metres each way
        between_xy = off_the_robot(rng.uniform(-4.5, 4.5, size=(400, 2)))
        z_between_m, _ = ground_z_by_ray(sim, between_xy)
    assert np.all(np.abs(z_m) <= AMPLITUDE_M + 1e-6)  # heights are float32 in Bullet
    assert np.all(np.abs(z_between_m) <= AMPLITUDE_M + 1e-6)
    # uniform in +-a: std a / sqrt(3), nearly the whole range, neighbours differ
    assert 0.5 * AMPLITUDE_M < z_m.std() < 0.65 * AMPLITUDE_M
    assert z_m.max() - z_m.min() > 1.8 * AMPLITUDE_M
    with PybulletBackend(config) as same_seed:
        np.testing.assert_array_equal(ground_z_by_ray(same_seed, vertices_xy)[0], z_m)
    with PybulletBackend(SimConfig(ground="heightfield", seed=1)) as other_seed:
        assert not np.allclose(ground_z_by_ray(other_seed, vertices_xy)[0], z_m)


def test_neighbouring_heightfield_vertices_differ_by_millimetres():
    """A bump per cell: the 2 cm foot feels a different height at every step."""
    config = SimConfig(ground="heightfield")
    cell_m = config.ground_cell_size_m
    rng = np.random.default_rng(1)
    vertices_xy = heightfield_vertices_xy(rng, 200, 3.0, cell_m)
    with PybulletBackend(config) as sim:
        z_m, _ = ground_z_by_ray(sim, vertices_xy)
        z_next_m, _ = ground_z_by_ray(sim, vertices_xy + [cell_m, 0.0])
    # |u - v| of two uniform heights in +-a averages 2a/3
    assert np.mean(np.abs(z_next_m - z_m)) == pytest.approx(2.0 * AMPLITUDE_M / 3.0, rel=0.2)


def test_slope_rises_along_x_at_five_degrees():
    with PybulletBackend(SimConfig(ground="slope")) as sim:
        points_xy = off_the_robot(np.random.default_rng(2).uniform(-3.0, 3.0, size=(200, 2)))
        z_m, normals = ground_z_by_ray(sim, points_xy)
    np.testing.assert_allclose(z_m, points_xy[:, 0] * math.tan(SLOPE_RAD), atol=1e-9)
    np.testing.assert_allclose(normals, [[-math.sin(SLOPE_RAD), 0.0, math.cos(SLOPE_RAD)]] * len(z_m), atol=1e-9)


def foot_ground_distances_m(sim):
    """Signed distance of each foot sphere to the ground (m), negative inside it."""
    return np.array([min(point[8] for point in sim.client.getClosestPoints(
        bodyA=sim.robot_id, bodyB=sim.ground_id, distance=0.5, linkIndexA=link)) for link in sim.foot_link_ids])


@pytest.mark.parametrize("ground", ["heightfield", "slope"])
def test_robot_starts_resting_on_the_ground(ground):
    config = SimConfig(ground=ground)
    with PybulletBackend(config) as sim:
        start = sim.ground_truth()
        # every foot just above its own ground, none inside it: the base is lifted the
        # plane's 2 mm drop, which is less along an inclined facet's normal
        gaps_m = foot_ground_distances_m(sim)
        assert np.all(gaps_m > 0.8 * config.drop_clearance) and np.all(gaps_m < config.drop_clearance + 1e-6)
        np.testing.assert_allclose(start.quat_base_xyzw, [0.0, 0.0, 0.0, 1.0])  # level
        # the stand's leg length on average: the feet moved up and down around it
        leg_length_m = start.p_base_in_world[2] - np.mean(start.p_feet_in_world[:, 2])
        assert leg_length_m == pytest.approx(STAND_HEIGHT_M - FOOT_RADIUS, abs=2e-3)

        sag_m, truth, fell = sag_under_joint_pd(sim)
    assert not fell
    # it settles as on the plane (the PD's own sag under the weight), on all four feet
    with PybulletBackend() as plane:
        sag_on_plane_m, _, _ = sag_under_joint_pd(plane)
    assert abs(sag_m - sag_on_plane_m) < 0.0015, (sag_m, sag_on_plane_m)
    np.testing.assert_allclose(truth.foot_normal_force.sum(), TOTAL_MASS_KG * G, rtol=0.03)
    assert np.all(truth.foot_normal_force > 0.15 * TOTAL_MASS_KG * G)


def sag_under_joint_pd(sim, seconds=0.5):
    """Hold the start posture with the drives' joint PD for `seconds`: how far the base went down
    (m), the ground truth, fell."""
    z0_m = sim.ground_truth().p_base_in_world[2]
    q0 = sim.read_sensors().q
    zeros = np.zeros_like(q0)
    sim.set_joint_command(q0, zeros, zeros, np.full_like(q0, 80.0), np.full_like(q0, 2.0))
    sim.step(round(seconds / sim.dt))
    truth = sim.ground_truth()
    return z0_m - truth.p_base_in_world[2], truth, sim.fell()


def test_footholds_lie_on_the_plane_of_the_standing_feet():
    """The planner's touch-down heights on a slope (the robot follows its plan exactly)."""
    rise = math.tan(SLOPE_RAD)
    geometry = LegGeometry()
    feet = np.array([geometry.nominal_foot_in_base(leg, 0.0) for leg in range(4)])
    feet[:, 2] = FOOT_RADIUS + rise * feet[:, 0]  # foot centres on the slope
    np.testing.assert_allclose(ground_plane_through_feet(feet), [FOOT_RADIUS, rise, 0.0], atol=1e-12)
    np.testing.assert_allclose(ground_plane_through_feet(feet[[0, 2]]), [np.mean(feet[[0, 2], 2]), 0.0, 0.0])

    planner = LocomotionPlanner(GaitPattern.walk(1.0, 0.75), margin_d=0.01)
    p_com, v_com, lift_offs = np.array([0.0, 0.0, STAND_HEIGHT_M]), np.zeros(3), 0
    for k in range(1000):
        plan = planner.update(k * 0.002, p_com, v_com, 0.0, feet, (0.2, 0.0, 0.0))
        for leg, name in enumerate(LEG_NAMES):
            if f"{name} lift-off" in plan.events:
                lift_offs += 1
                foothold = plan.footholds[leg]
                assert foothold[2] == pytest.approx(FOOT_RADIUS + rise * foothold[0], abs=1e-9)
        p_com, v_com, feet = plan.p_com_d, plan.v_com_d, plan.p_feet_d
    assert lift_offs == 8 and feet[:, 0].min() > 0.1  # two strides, 0.2 m uphill


def test_ground_parameters():
    p = resolve("pybullet_sim")
    assert (p["ground"], p["ground_height_amplitude_m"], p["ground_slope_deg"]) == ("plane", 0.01, 5.0)
    with pytest.raises(ParameterError, match="ground"):
        resolve("pybullet_sim", {"ground": "stairs"})
    config = SimConfig.from_params(resolve("pybullet_sim", {"ground": "slope", "ground_slope_deg": 3.0,
                                                             "ground_height_amplitude_m": 0.02}))
    assert (config.ground, config.ground_slope_deg, config.ground_height_amplitude_m) == ("slope", 3.0, 0.02)
    with pytest.raises(ValueError, match="stairs"):
        PybulletBackend(SimConfig(ground="stairs"))


# ----- the closed loop on each ground -----

def run_stack(ground, gait, vx):
    """Through the ROS nodes, lockstep: (t, x, y, z, tilt) per tick from ground truth, the
    ground height under the base, fell."""
    with InProcessStack(schedule=[CommandStep(0.0, vx, 0.0, 0.0, gait)],
                        overrides={"pybullet_sim": {"ground": ground}}) as stack:
        summary = stack.run(DURATION_S)
        samples = np.array(stack.monitor.samples)[:, [0, 1, 2, 3, 8]]
        ground_z_m, _ = stack.nodes["pybullet_sim"].backend.ground_under(samples[:, 1:3])
    return samples, ground_z_m, summary["fell"]


def run_closed_loop(ground, gait, vx):
    """The same core objects without ROS (quicker): the same columns as run_stack."""
    loop = ClosedLoop(share_path("config", "tuned.yaml"),
                      overrides={"gait_scheduler": {"gait": gait}, "pybullet_sim": {"ground": ground}})
    loop.gait = gait
    rows, fell = [], False
    try:
        while loop.t < DURATION_S - 1e-9 and not fell:
            loop.command.set(loop.t, vx, 0.0, 0.0)
            loop.tick()
            truth = loop.sim.ground_truth()
            tilt_rad = math.acos(min(1.0, quat_to_rotation(truth.quat_base_xyzw)[2, 2]))
            rows.append((loop.t, *truth.p_base_in_world, tilt_rad))
            fell = loop.sim.fell()
        samples = np.array(rows)
        ground_z_m, _ = loop.sim.ground_under(samples[:, 1:3])
    finally:
        loop.close()
    return samples, ground_z_m, fell


@pytest.mark.parametrize("ground,gait,vx,runner", [
    ("heightfield", "walk", 0.1, run_closed_loop),
    ("heightfield", "trot", 0.2, run_stack),
    ("slope", "walk", 0.1, run_closed_loop),
    ("slope", "trot", 0.2, run_stack),
], ids=["heightfield-walk", "heightfield-trot", "slope-walk", "slope-trot"])
def test_walks_and_trots_on_uneven_ground(ground, gait, vx, runner):
    samples, ground_z_m, fell = runner(ground, gait, vx)
    t, x, y, z, tilt = samples.T
    settled = t >= SETTLE_S
    progress = (x[-1] - x[settled][0]) / (vx * (t[-1] - t[settled][0]))
    height_m = z - ground_z_m
    # shown with -s (no capsys: the stack's EventsExecutor needs the real stderr)
    print(f"\n{ground} {gait} vx {vx}: progress {progress:.2f} of the command, max tilt {tilt.max():.3f} rad, "
          f"height above ground {height_m.min():.3f}-{height_m.max():.3f} m, y {y[-1]:+.3f} m")
    assert not fell
    assert t[-1] == pytest.approx(DURATION_S, abs=0.01)
    assert MIN_PROGRESS < progress < 1.5
    assert tilt.max() < MAX_TILT_RAD
    assert HEIGHT_ABOVE_GROUND_M[0] < height_m.min() and height_m.max() < HEIGHT_ABOVE_GROUND_M[1]
    assert abs(y[-1]) < 0.1  # m sideways
