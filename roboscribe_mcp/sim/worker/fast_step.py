"""A faster env.step for the worker: robosuite's own step with its per-substep bookkeeping taken out.

robosuite runs the arm controller at every physics substep (25 per step at 20 Hz), and most of that time is not
physics or the controller's math but bookkeeping around them: the robot's action dimension rebuilt from the
controllers' limits three times per substep, site names looked up again and again, and each site Jacobian
computed three times through the binding's wrappers. `accelerate(env)` replaces `env.step` on that env alone with
the same sequence of MuJoCo calls and the same numpy arithmetic on the same arrays, with those costs hoisted out:
the physics, the controllers' torques, the observations and the rewards come out bit for bit as robosuite's
(`compare_with_robosuite`, run by tests/test_fast_step.py for every supported robot and arm controller, checks
qpos, qvel, the actuator commands, every observation and the reward after every step; bench/fast_step.py times it).

What it keeps from robosuite untouched: each controller's `run_controller` (the torque math), the policy step's
substep (robosuite's own `robot.control`, which also pushes the proprioception buffers), the observables and
`_post_action`. What it does itself: the robot's part of `_pre_action` on the other substeps, each controller's
state update (the reference site's pose, velocity and Jacobian, the joint state and the mass matrix), after
which the controller's own `update()` finds nothing to do.

It applies only where this was proven: robosuite 1.5.2, fixed-base robots with the BASIC composite controller,
lite physics and no viewer. Anything else keeps robosuite's step (`accelerate` returns False), and so does
every env while ROBOSCRIBE_FAST_STEP=0 is set in the server's environment.
"""

from __future__ import annotations

import os
import time
import types
from dataclasses import dataclass

import mujoco
import numpy as np

PROVEN_ROBOSUITE = "1.5.2"


def accelerate(env) -> bool:
    """Give `env` the fast step; False, with env unchanged, where it does not apply or ROBOSCRIBE_FAST_STEP=0."""
    if os.environ.get("ROBOSCRIBE_FAST_STEP", "1") == "0" or not applies(env):
        return False
    if getattr(env, "_roboscribe_fast", None) is None:
        env._roboscribe_fast = _FastPath(env)
        env.step = types.MethodType(_step, env)
    return True


def applies(env) -> bool:
    """Whether `env` is one the fast step was proven on."""
    import robosuite
    from robosuite.controllers.composite.composite_controller import CompositeController
    from robosuite.environments.base import MujocoEnv
    from robosuite.environments.robot_env import RobotEnv
    from robosuite.robots.fixed_base_robot import FixedBaseRobot

    env_type = type(env)
    return (
        robosuite.__version__ == PROVEN_ROBOSUITE
        and isinstance(env, RobotEnv)
        and env_type.step is MujocoEnv.step
        and env_type._pre_action is RobotEnv._pre_action
        and env.lite_physics
        and env.viewer is None
        and not env.has_renderer
        and all(type(robot).control is FixedBaseRobot.control for robot in env.robots)
        and all(type(robot.composite_controller) is CompositeController for robot in env.robots)
    )


class _RobotPath:
    """One robot's controllers and constant indices, as they were at the last reset (controllers are rebuilt
    by every reset)."""

    def __init__(self, robot, model) -> None:
        from robosuite.controllers.parts.controller import Controller
        from robosuite.controllers.parts.gripper.gripper_controller import GripperController
        from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController

        self.robot = robot
        self.composite = robot.composite_controller
        self.action_dim = robot.action_dim
        arms = [self.composite.part_controllers[arm] for arm in self.composite.arms]
        # The site CompositeController.get_controller_base_pose reads for each arm's origin.
        self.arms = [(arm, model.site_name2id(f"{arm.naming_prefix}{arm.part_name}_center")) for arm in arms]
        self.parts = []
        for name, controller in self.composite.part_controllers.items():
            if not robot._enabled_parts.get(name, False):
                continue
            kind = type(controller)
            if (kind.update is Controller.update and kind.update_reference_data is Controller.update_reference_data
                    and kind._update_single_reference is Controller._update_single_reference):
                updater = _ArmUpdate(controller, model)
            elif kind is SimpleGripController and controller.interpolator is None:
                updater = _GripUpdate(controller)
            elif kind.update is GripperController.update:
                updater = _JointUpdate(controller)
            else:
                updater = None
            actuators = robot._ref_actuators_indexes_dict[name]
            self.parts.append((name, controller, updater, actuators,
                               model.actuator_ctrlrange[actuators, 0].copy(), model.actuator_ctrlrange[actuators, 1].copy()))

    def current(self) -> bool:
        return self.robot.composite_controller is self.composite

    def control(self, sim, action: np.ndarray) -> None:
        """robot.control(action, policy_step=False), its controllers' state updates done here."""
        if len(action) != self.action_dim:
            raise AssertionError(f"environment got invalid action dimension -- expected {self.action_dim}, got {len(action)}")
        data = sim.data._data
        # robosuite sets the origins twice (in control, then in run_controller), to the same values: once here.
        for controller, site in self.arms:
            controller.update_origin(np.array(data.site_xpos[site]), np.array(data.site_xmat[site].reshape([3, 3])))
        applied = []
        for _, controller, updater, actuators, low, high in self.parts:
            if updater is not None and controller.new_update:
                updater(sim)
            applied.append(updater.run() if isinstance(updater, _GripUpdate) else controller.run_controller())
        ctrl = sim.data._data.ctrl
        for (_, _, _, actuators, low, high), torques in zip(self.parts, applied):
            ctrl[actuators] = np.clip(torques, low, high)


class _ArmUpdate:
    """Controller.update(): the reference site's pose, velocity and Jacobian, the joint state and the mass matrix."""

    def __init__(self, controller, model) -> None:
        self.controller = controller
        names = controller.ref_name if isinstance(controller.ref_name, list) else [controller.ref_name]
        self.sites = [] if controller.ref_name is None else [model.site_name2id(name) for name in names]
        self.single = controller.num_ref_sites == 1 if controller.ref_name is not None else True
        self.qvel_index = controller.qvel_index
        self.qpos_index = controller.qpos_index

    def __call__(self, sim) -> None:
        c = self.controller
        model, data = sim.model._model, sim.data._data
        if not c.lite_physics:
            mujoco.mj_forward(model, data)
        nv, qvel, index = model.nv, data.qvel, self.qvel_index
        for row, site in enumerate(self.sites):
            jacp = np.zeros((3, nv))
            jacr = np.zeros((3, nv))
            mujoco.mj_jacSite(model, data, jacp, jacr, site)
            at = slice(None) if self.single else row
            c.ref_pos[at] = data.site_xpos[site]
            c.ref_ori_mat[at] = data.site_xmat[site].reshape([3, 3])
            c.ref_pos_vel[at] = np.dot(jacp, qvel)
            c.ref_ori_vel[at] = np.dot(jacr, qvel)
            j_pos, j_ori, j_full = (c.J_pos, c.J_ori, c.J_full) if self.single else (c.J_pos[row], c.J_ori[row], c.J_full[row])
            j_pos[:, :] = jacp[:, index]
            j_ori[:, :] = jacr[:, index]
            j_full[:3] = j_pos
            j_full[3:] = j_ori
        c.joint_pos = np.array(data.qpos[self.qpos_index])
        c.joint_vel = np.array(qvel[index])
        mass_matrix = np.ndarray(shape=(nv, nv), dtype=np.float64, order="C")
        mujoco.mj_fullM(model, mass_matrix, data.qM)
        # Indexed in two steps as robosuite does: the result's memory layout decides BLAS's summation order.
        c.mass_matrix = mass_matrix[index, :][:, index]
        c.new_update = False


class _JointUpdate:
    """GripperController.update(): the joint state."""

    def __init__(self, controller) -> None:
        self.controller = controller

    def __call__(self, sim) -> None:
        c = self.controller
        c.joint_pos = np.array(sim.data._data.qpos[c.qpos_index])
        c.joint_vel = np.array(sim.data._data.qvel[c.qvel_index])
        c.new_update = False


class _GripUpdate(_JointUpdate):
    """SimpleGripController without an interpolator: its command is a function of the goal alone, which only a
    policy step sets, so it is computed once per goal and reused on the substeps after."""

    def __init__(self, controller) -> None:
        super().__init__(controller)
        self.goal = None
        self.command = None

    def run(self) -> np.ndarray:
        c = self.controller
        if c.goal_qvel is None or c.goal_qvel is not self.goal:
            self.command = np.array(c.run_controller())
            self.goal = c.goal_qvel
        else:
            c.new_update = True
        return self.command


class _FastPath:
    """What the fast step keeps across steps for one env: its sim and each robot's path, rebuilt when they change."""

    def __init__(self, env) -> None:
        self.env = env
        self.sim = None
        self.robots: list[_RobotPath] = []

    def robot_paths(self) -> list[_RobotPath]:
        env = self.env
        if self.sim is not env.sim or len(self.robots) != len(env.robots) or not all(
                path.robot is robot and path.current() for path, robot in zip(self.robots, env.robots)):
            self.sim = env.sim
            self.robots = [_RobotPath(robot, env.sim.model) for robot in env.robots]
        return self.robots


def _step(env, action):
    """MujocoEnv.step for a RobotEnv with lite physics and no viewer, the substeps' control done by _RobotPath."""
    if env.done:
        raise ValueError("executing action in terminated episode")
    env.timestep += 1
    if len(action) != env.action_dim:
        raise AssertionError(f"environment got invalid action dimension -- expected {env.action_dim}, got {len(action)}")
    fast = env._roboscribe_fast
    sim = env.sim
    model, data = sim.model._model, sim.data._data
    for substep in range(int(env.control_timestep / env.model_timestep)):
        mujoco.mj_step1(model, data)
        if substep == 0:
            # The policy step: robosuite's own control (set the goal, push the proprioception buffers).
            env._pre_action(action, True)
        else:
            cutoff = 0
            for path in fast.robot_paths():
                path.control(sim, action[cutoff:cutoff + path.action_dim])
                cutoff += path.action_dim
        mujoco.mj_step2(model, data)
        env._update_observables()
    env.cur_time += env.control_timestep
    reward, done, info = env._post_action(action)
    return env._get_observations(), reward, done, info


@dataclass(frozen=True)
class Comparison:
    """robosuite's step against the fast one on the same actions from the same initial states."""

    worst: float  # the largest difference in any state array, actuator command, observation or reward
    steps: int
    plain_s: float
    fast_s: float


def random_actions(dim: int, steps: int, seed: int) -> np.ndarray:
    """A random walk over the whole action range, the last (gripper) entry switching between open and closed."""
    rng = np.random.default_rng(seed)
    walk = np.clip(np.cumsum(rng.normal(0.0, 0.25, (steps, dim)), axis=0), -1.0, 1.0)
    walk[:, -1] = np.where((np.arange(steps) // 40) % 2 == 0, -1.0, 1.0)
    return walk


def compare_with_robosuite(cfg, steps: int, seeds: tuple[int, ...] = (0,)) -> Comparison:
    """Step two envs made alike, one with robosuite's step and one with the fast step, through the same actions,
    and compare them after every step (`cfg` an EnvConfig). Raises RuntimeError where the fast step does not apply."""
    from roboscribe_mcp.sim.worker.envs import make_env, reset_with_seed

    plain, fast = make_env(cfg), make_env(cfg)
    try:
        if not accelerate(fast):
            raise RuntimeError(f"the fast step does not apply to {cfg.env} with {cfg.robot}")
        worst = plain_s = fast_s = 0.0
        for seed in seeds:
            reset_with_seed(plain, seed)
            reset_with_seed(fast, seed)
            for action in random_actions(plain.action_dim, steps, seed):
                started = time.perf_counter()
                obs_a, reward_a, _, _ = plain.step(action)
                middle = time.perf_counter()
                obs_b, reward_b, _, _ = fast.step(action)
                plain_s += middle - started
                fast_s += time.perf_counter() - middle
                worst = max(worst, _difference(plain, fast, obs_a, obs_b), abs(reward_a - reward_b))
        return Comparison(worst, steps * len(seeds), plain_s, fast_s)
    finally:
        plain.close()
        fast.close()


def _difference(plain, fast, obs_a: dict, obs_b: dict) -> float:
    worst = 0.0
    for name in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
        a, b = getattr(plain.sim.data, name), getattr(fast.sim.data, name)
        if a.size:
            worst = max(worst, float(np.max(np.abs(a - b))))
    if obs_a.keys() != obs_b.keys():
        return float("inf")
    for key in obs_a:
        a, b = np.asarray(obs_a[key], float), np.asarray(obs_b[key], float)
        if a.shape != b.shape:
            return float("inf")
        if a.size:
            worst = max(worst, float(np.max(np.abs(a - b))))
    return worst
