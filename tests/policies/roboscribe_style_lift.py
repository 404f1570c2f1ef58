"""A Lift policy in the original RoboScribe style: a class, robosuite's transform utils, scalar reads."""
import numpy as np
import robosuite.utils.transform_utils as T


class Policy:
    def __init__(self):
        self.reset()

    def reset(self):
        self.phase = "approach"
        self.PHASE = self.phase
        self.timer = 0

    def get_action(self, obs):
        eef = np.asarray(obs["robot0_eef_pos"])
        cube = np.asarray(obs["cube_pos"])
        _, _, yaw = T.mat2euler(T.quat2mat(obs["cube_quat"]))
        action = np.zeros(7)
        action[6] = -1.0
        if self.phase == "approach":
            target = cube + np.array([0, 0, 0.08])
            if np.linalg.norm(target - eef) < 0.01:
                self.phase = "lower"
        if self.phase == "lower":
            target = cube + np.array([0, 0, -0.005])
            if np.linalg.norm(target - eef) < 0.008:
                self.phase = "close"
        if self.phase == "close":
            target = cube
            action[6] = 1.0
            self.timer += 1
            if self.timer > 15:
                self.phase = "lift"
        if self.phase == "lift":
            target = np.array([eef[0], eef[1], cube[2] + 0.2])
            action[6] = 1.0
        action[:3] = np.clip(10.0 * (target - eef), -1, 1)
        self.PHASE = self.phase
        return action
