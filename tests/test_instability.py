"""Naming the joint and body that went unstable: pure tests on MuJoCo-shaped arrays."""

from __future__ import annotations

import numpy as np

from roboscribe_mcp.sim import instability

_JOINTS = ["robot0_joint1", "gripper0_right_finger_joint1", "gripper0_right_finger_joint2", "Milk_joint0"]
_BODIES = ["robot0_link1", "gripper0_right_leftfinger", "gripper0_right_rightfinger", "Milk_main"]
_QPOSADR = np.array([0, 1, 2, 3])  # the free joint takes qpos 3..9
_DOF_JNTID = np.array([0, 1, 2, 3, 3, 3, 3, 3, 3])


def test_a_joint_running_away_before_the_unstable_step_is_named_with_its_body():
    qvel = np.array([0.1, 300.0, -2.0, 0, 0, 0, 0, 0, 0])
    text = instability.unstable_joint(57, joint_names=_JOINTS, joint_bodies=_BODIES, jnt_qposadr=_QPOSADR,
                                      dof_jntid=_DOF_JNTID, warnings={"mjWARN_BADQACC": 0}, qvel_before=qvel)
    assert text == ("step 57: the simulation went unstable; joint 'gripper0_right_finger_joint1' (body "
                    "'gripper0_right_leftfinger') was running away, at 300 per s at the start of the step (next "
                    "fastest 'gripper0_right_finger_joint2' at 2)")


def test_without_a_runaway_the_joint_mujoco_flagged_is_named_with_a_caveat():
    qvel = np.array([0.1, 0.2, -0.3, 0, 0, 0, 0, 0, 0])
    text = instability.unstable_joint(57, joint_names=_JOINTS, joint_bodies=_BODIES, jnt_qposadr=_QPOSADR,
                                      dof_jntid=_DOF_JNTID, warnings={"mjWARN_BADQACC": 5}, qvel_before=qvel)
    assert text == ("step 57: the simulation went unstable; MuJoCo first found a non-finite or huge acceleration at "
                    "joint 'Milk_joint0' (body 'Milk_main') and reset the state (joints coupled to a failing one fail "
                    "with it, so the cause may be a neighbour); at the start of the step the fastest joint was "
                    "'gripper0_right_finger_joint2' at 0.3 per s")


def test_a_non_finite_position_without_a_warning_names_the_object_it_belongs_to():
    qpos = np.zeros(10)
    qpos[6] = np.nan
    text = instability.unstable_joint(3, joint_names=_JOINTS, joint_bodies=_BODIES, jnt_qposadr=_QPOSADR,
                                      dof_jntid=_DOF_JNTID, qpos=qpos)
    assert text == ("step 3: the simulation went unstable; the position of joint 'Milk_joint0' (body 'Milk_main') "
                    "became non-finite")
