"""Pelvis position from the stance feet: contact-aided leg odometry.

The G1 measures no position. A policy trained with the measured pelvis position (the
tracking env's ``ObservationConfig.localization=True``) gets, on the robot, the estimate a
legged robot without external localization makes: a foot in stance does not move, so the
pelvis is where that foot is minus the foot's offset from the pelvis, which forward
kinematics gives from the measured joints and the IMU's orientation. A foot's world
position is fixed when its stance begins (from the estimate of that moment) and held
while it lasts; with both feet in stance the two estimates are averaged; with none the
estimate stays where it was. The stance schedule is the reference's planned support (the
robot has no foot force sensors). Errors: a stance foot that slips or rocks onto its toes
or heel moves the estimate by as much; they accumulate over the steps of a clip.
"""

from __future__ import annotations

import numpy as np

from roofopt.kinematics import shared_kinematics

FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")


class LegOdometry:
    """Stateful estimate of the pelvis position in the reference's world frame W (m)."""

    def __init__(self, kin=None):
        self.kin = kin or shared_kinematics()
        names = self.kin.body_names
        self._pelvis = names.index("pelvis")
        self._feet = [names.index(b) for b in FOOT_BODIES]
        self.p_W_pelvis: np.ndarray | None = None
        self.p_W_feet = np.full((2, 3), np.nan)    # held stance positions (NaN: in swing)

    def _foot_offsets(self, q_W_root: np.ndarray, q_joints: np.ndarray) -> np.ndarray:
        """(2, 3) feet positions minus the pelvis position, in W, at this posture."""
        pos, _ = self.kin.body_poses(np.concatenate([np.zeros(3), q_W_root, q_joints])[None])
        return pos[0, self._feet] - pos[0, self._pelvis]

    def reset(self, p_W_pelvis: np.ndarray, q_W_root: np.ndarray, q_joints: np.ndarray,
              stance: np.ndarray) -> np.ndarray:
        """Start from a known pelvis position (where the robot was placed); the feet in
        ``stance`` (left, right) are held where that puts them."""
        self.p_W_pelvis = np.asarray(p_W_pelvis, float).copy()
        feet = self.p_W_pelvis + self._foot_offsets(q_W_root, q_joints)
        self.p_W_feet = np.where(np.asarray(stance, bool)[:, None], feet, np.nan)
        return self.p_W_pelvis.copy()

    def update(self, q_W_root: np.ndarray, q_joints: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """The pelvis position after a new measurement (orientation wxyz in W, joints rad)
        with the feet in ``stance`` (2,) bool."""
        if self.p_W_pelvis is None:
            raise RuntimeError("LegOdometry.update before reset: the start position is unknown")
        offsets = self._foot_offsets(q_W_root, q_joints)
        stance = np.asarray(stance, bool)
        held = ~np.isnan(self.p_W_feet[:, 0])
        going_on = stance & held
        if going_on.any():
            self.p_W_pelvis = np.mean(self.p_W_feet[going_on] - offsets[going_on], axis=0)
        # a foot whose stance begins now is held where this estimate puts it
        begins = stance & ~held
        self.p_W_feet[begins] = self.p_W_pelvis + offsets[begins]
        self.p_W_feet[~stance] = np.nan
        return self.p_W_pelvis.copy()
