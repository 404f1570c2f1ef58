"""A policy that does nothing: the arm holds still with the gripper open."""
import numpy as np

PHASE = "idle"


def reset():
    pass


def get_action(obs):
    return np.zeros(7)
