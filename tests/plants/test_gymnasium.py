"""The gymnasium adapter: Pendulum-v1's state map and dynamics, MuJoCo's qpos/qvel, refusals."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flinn.errors import PlantError
from flinn.plants import PENDULUM, GymnasiumLoop, open_loop_data, plant_from_spec

gym = pytest.importorskip("gymnasium")

DT = 0.05  # Pendulum-v1's period, s


def _starts() -> np.ndarray:
    return np.array([[0.3, -0.5], [2.0, 1.0], [-2.9, 6.0], [0.0, 0.0]])


def test_the_state_map_agrees_with_the_environments_own_state() -> None:
    plant = plant_from_spec("gymnasium:Pendulum-v1", dt=DT)
    x = plant.reset(_starts())
    # The observation is float32: the map is exact to its rounding.
    np.testing.assert_allclose(x, _starts(), atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(30):
        x = plant.step(rng.uniform(-2, 2, (4, 1)))
        own = np.array([loop.env.state for loop in plant.plant.loops])
        wrapped = np.arctan2(np.sin(own[:, 0]), np.cos(own[:, 0]))
        np.testing.assert_allclose(x[:, 0], wrapped, atol=1e-6)
        np.testing.assert_allclose(x[:, 1], own[:, 1], atol=1e-5)
    assert (np.abs(x[:, 0]) <= math.pi).all()


def test_a_step_with_a_known_torque_follows_the_pendulum_equations() -> None:
    plant = plant_from_spec("gymnasium:Pendulum-v1", dt=DT)
    x0 = _starts()
    plant.reset(x0)
    torque = np.array([[1.0], [-1.5], [3.0], [0.5]])  # 3.0 is beyond the +-2 N m limit
    x1 = plant.step(torque)
    # theta'' = 3 g / (2 l) sin(theta) + 3 / (m l^2) u, g = 10, m = l = 1, semi-implicit Euler.
    u = np.clip(torque[:, 0], -2.0, 2.0)
    speed = np.clip(x0[:, 1] + (15.0 * np.sin(x0[:, 0]) + 3.0 * u) * DT, -8.0, 8.0)
    angle = x0[:, 0] + speed * DT
    expected = np.stack([np.arctan2(np.sin(angle), np.cos(angle)), speed], axis=1)
    np.testing.assert_allclose(x1, expected, atol=1e-5)
    # And the continuous-time equations over one period (solve_ivp): the env's Euler scheme
    # is first order, so it is off by O(dt^2) = 0.0025 times the derivatives, which here
    # reach 10 rad/s^2 (the acceleration) and 90 rad/s^3 (its rate, 15 cos(theta) theta_dot).
    free = np.abs(speed) < 8.0
    for i in np.flatnonzero(free):
        ode = solve_ivp(
            lambda t, s, i=i: [s[1], 15.0 * math.sin(s[0]) + 3.0 * u[i]],
            (0.0, DT),
            x0[i],
            rtol=1e-10,
            atol=1e-12,
        )
        assert abs(angle[i] - ode.y[0, -1]) < 0.015  # rad, 0.6 * 10 * dt^2
        assert abs(speed[i] - ode.y[1, -1]) < 0.15  # rad/s, 0.6 * 90 * dt^2


def test_a_sampling_period_other_than_the_environments_is_one_line() -> None:
    with pytest.raises(PlantError, match=r"steps every 0.05 s but the model samples every 0.01"):
        plant_from_spec("gymnasium:Pendulum-v1", dt=0.01)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("gymnasium:CartPole-v1", "Discrete action space"),
        ("gymnasium:MountainCarContinuous-v0", "no state map"),
        ("gymnasium:NoSuchEnv-v0", "doesn't exist"),
    ],
)
def test_environments_flinn_cannot_run_are_refused(spec: str, message: str) -> None:
    with pytest.raises(PlantError, match=message):
        plant_from_spec(spec)


def test_a_users_state_map_wraps_any_environment() -> None:
    loop = GymnasiumLoop(gym.make("Pendulum-v1"), PENDULUM)
    assert loop.reset(np.array([0.1, 0.2])) == pytest.approx([0.1, 0.2], abs=1e-6)
    assert loop.step(np.array([0.0])).shape == (2,)


def test_a_mujoco_environment_runs_on_qpos_and_qvel() -> None:
    pytest.importorskip("mujoco")
    plant = plant_from_spec("gymnasium:InvertedPendulum-v5", dt=0.04)
    assert plant.state_names == ("q1", "q2", "q1dot", "q2dot")
    low, high = plant.state_box
    np.testing.assert_allclose(low[:2], [-1.0, -math.pi / 2], atol=1e-9)  # joint ranges
    assert np.isinf(low[2:]).all()
    x0 = np.array([[0.1, 0.05, 0.0, 0.0], [-0.2, -0.02, 0.1, 0.3]])
    np.testing.assert_allclose(plant.reset(x0), x0, atol=1e-12)
    x1 = plant.step(np.array([[1.0], [-1.0]]))
    data = [loop.env.data for loop in plant.plant.loops]
    np.testing.assert_allclose(x1, [np.r_[d.qpos, d.qvel] for d in data], atol=1e-12)
    assert x1[0, 2] > 0 > x1[1, 2]  # the cart accelerates along the push


def test_logs_are_cut_where_the_angle_wraps() -> None:
    plant = plant_from_spec("gymnasium:Pendulum-v1", dt=DT)
    assert plant.periodic == (0,)
    # Swinging through the bottom (theta = pi) and back: theta jumps between pi and -pi.
    data = open_loop_data(plant, np.array([[2.0, 6.0], [0.1, 0.0]]), np.zeros((2, 21)))
    assert data.num_trajectories >= 3  # the swinging run is cut, the other is whole
    assert 21 in data.lengths and sum(data.lengths) <= 2 * 21
    for traj in data:
        assert np.abs(np.diff(traj.x[:, 0])).max() < math.pi
        assert (np.abs(traj.x[:, 0]) <= math.pi).all()


def test_the_reacher_is_its_arm_alone_and_steps_by_mujocos_own_dynamics() -> None:
    mujoco = pytest.importorskip("mujoco")
    plant = plant_from_spec("gymnasium:Reacher-v5", dt=0.02)
    assert plant.state_names == ("q1", "q2", "q1dot", "q2dot")  # the target is not state
    low, high = plant.state_box
    np.testing.assert_allclose([low[1], high[1]], [-3.0, 3.0], atol=1e-12)  # the elbow's stop
    assert np.isinf(low[[0, 2, 3]]).all() and np.isinf(high[[0, 2, 3]]).all()
    x0 = np.array([[0.5, -1.0, 0.0, 0.0], [0.0, 0.5, 1.0, -2.0]])
    np.testing.assert_allclose(plant.reset(x0), x0, atol=1e-12)
    loops = plant.plant.loops
    targets = [loop.env.data.qpos[2:].copy() for loop in loops]
    # The accelerations MuJoCo's model predicts at x0: M(q) qdd = G u + f_passive - c.
    u = np.array([[0.1, 0.0], [-0.05, 0.08]])
    predicted = []
    for loop, x, ui in zip(loops, x0, u, strict=True):
        model, data = loop.env.model, loop.env.data
        full = np.zeros((model.nv, model.nv))
        try:
            mujoco.mj_fullM(model, data, full)
        except TypeError:  # MuJoCo before 4 takes the sparse qM
            mujoco.mj_fullM(model, full, data.qM)
        force = model.actuator_gear[:, 0] * ui + data.qfrc_passive[:2] - data.qfrc_bias[:2]
        predicted.append(x[2:] + np.linalg.solve(full[:2, :2], force) * 0.02)
    x1 = plant.step(u)
    for loop, target in zip(loops, targets, strict=True):
        np.testing.assert_array_equal(loop.env.data.qpos[2:], target)  # the target stays
    # One 0.02 s period: the accelerations (up to 20 rad/s^2 here) change over it with the
    # damping (1 N m s) and the coupling, by 4e-3 rad/s at most in these two steps.
    np.testing.assert_allclose(x1[:, 2:], predicted, atol=0.01)
    assert x1[0, 2] > 0.3 and x1[1, 3] > -2.0 + 0.2  # each pushed joint speeds along its push


def test_a_mujoco_model_in_a_plant_file_holds_a_pose_with_its_own_gravity_torque() -> None:
    mujoco = pytest.importorskip("mujoco")
    arm = Path(__file__).resolve().parents[2] / "benchmarks" / "gravity_arm.py"
    plant = plant_from_spec(f"{arm}:GravityArm", dt=0.02)
    assert plant.state_names == ("q1", "q2", "q1dot", "q2dot")
    np.testing.assert_allclose(plant.state_box[1], [1.5, 2.5, 5.0, 5.0], atol=1e-12)
    pose = np.array([[0.5, 0.5, 0.0, 0.0], [-0.3, 1.0, 0.0, 0.0]])
    plant.reset(pose)
    # The actions that cancel gravity (qfrc_bias at rest) through the gears hold the pose;
    # half of them let it fall.
    hold = np.array(
        [loop.data.qfrc_bias / loop.model.actuator_gear[:, 0] for loop in plant.plant.loops]
    )
    for _ in range(25):  # 0.5 s
        x = plant.step(hold)
    np.testing.assert_allclose(x, pose, atol=1e-6)
    plant.reset(pose)
    for _ in range(25):
        x = plant.step(hold / 2)
    assert (np.abs(x[:, 0] - pose[:, 0]) > 0.05).all()
    assert mujoco.MjModel is type(plant.plant.loops[0].model)
