"""A small closed-loop Lift policy used by the tests: reach above the cube, descend, close, lift."""
import numpy as np
PHASE = "reach"
_t = 0
def reset():
    global PHASE, _t
    PHASE, _t = "reach", 0
def get_action(obs):
    global PHASE, _t
    eef, cube = obs["robot0_eef_pos"], obs["cube_pos"]
    a = np.zeros(7); a[6] = -1
    if PHASE == "reach":
        tgt = cube + [0, 0, 0.08]
        if np.linalg.norm(tgt - eef) < 0.01: PHASE = "descend"
    if PHASE == "descend":
        tgt = cube + [0, 0, -0.005]
        if np.linalg.norm(tgt - eef) < 0.008: PHASE, _t = "grasp", 0
    if PHASE == "grasp":
        tgt = cube.copy(); a[6] = 1; _t += 1
        if _t > 15: PHASE = "lift"
    if PHASE == "lift":
        tgt = cube + [0, 0, 0.2]; tgt[:2] = eef[:2]; a[6] = 1
    a[:3] = np.clip((tgt - eef) * 10, -1, 1)
    return a
