"""The actor's observation on the robot: measured joints + IMU + the time-indexed reference.

The deployed actor reads exactly the actor part of the training observation
(:func:`roofopt_rl.tasks.tracking.observations.compute_observations`), built here from what the
G1 measures: joint angles and velocities (rt/lowstate), the pelvis IMU's
orientation and angular velocity, and the previous action. Two things the robot
does not measure are supplied as in the field's deployments:

- no localization: for a policy trained without it (``ObservationConfig.localization``
  False) the pelvis position is taken to be the reference's (the anchor position
  command then reflects the joint configuration only); for one trained with the
  measured position, it is estimated from the stance feet
  (:class:`roofopt_rl.deploy.odometry.LegOdometry`), starting from the reference's
  position at the first policy step, where the operator placed the robot;
- the IMU's yaw is relative to its own start: the robot's yaw is aligned to the
  reference's at the first policy step and kept by that offset afterwards.
"""

from __future__ import annotations

import numpy as np

from roofopt.kinematics import shared_kinematics
from roofopt.robot import contract
from roofopt.spatial import quat_conj, quat_mul, yaw_quat

from roofopt_rl.deploy.odometry import LegOdometry
from roofopt_rl.tasks.tracking import observations as obs_terms
from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS, StepBatch
from roofopt.motion import TrackingReference

class DeployObservation:
    """Stateful builder of the actor observation at 50 Hz (history, yaw alignment)."""

    def __init__(self, ref: TrackingReference, default_joint_pos: np.ndarray, obs_cfg=None,
                 scan_points: int = contract.HEIGHT_SCAN_POINTS):
        self.ref = ref
        self.cfg = obs_cfg or obs_terms.ObservationConfig()
        if self.cfg.include_depth:
            raise NotImplementedError("the deployed perceptive actor needs the onboard depth camera stream, "
                                      "which this runner does not read yet")
        self.default = np.asarray(default_joint_pos, float)
        self.kin = shared_kinematics()
        self.link_idx = [self.kin.body_names.index(b) for b in TRACKED_LINKS]
        self.S = scan_points
        self.history = obs_terms.History(1, self.cfg.history, obs_terms.proprio_dim(len(self.default)))
        self.q_yaw_offset = None
        self.prev_action = np.zeros(len(self.default))
        self.started = False
        self.odometry = LegOdometry(self.kin) if self.cfg.localization else None

    def reset(self):
        self.q_yaw_offset = None
        self.prev_action[:] = 0.0
        self.started = False

    def _root_orientation_W(self, imu_quat_wxyz: np.ndarray, k: int) -> np.ndarray:
        q = np.asarray(imu_quat_wxyz, float) / np.linalg.norm(imu_quat_wxyz)
        if self.q_yaw_offset is None:   # align the IMU's yaw to the reference at the first step
            self.q_yaw_offset = quat_mul(yaw_quat(self.ref.root_quat[k]), quat_conj(yaw_quat(q)))
        return quat_mul(self.q_yaw_offset, q)

    def _stance(self, k: int) -> np.ndarray:
        support = self.ref.support
        return np.ones(2, bool) if support is None else np.asarray(support[k], bool)

    def pelvis_position(self, k: int, q: np.ndarray, imu_quat_wxyz: np.ndarray) -> np.ndarray:
        """The pelvis position in W at frame k: the reference's without localization, else the
        leg odometry's (started at the reference's on the first step after a reset)."""
        k = int(min(k, self.ref.num_frames - 1))
        if self.odometry is None:
            return self.ref.root_pos[k]
        root_q = self._root_orientation_W(imu_quat_wxyz, k)
        if not self.started:
            return self.odometry.reset(self.ref.root_pos[k], root_q, q, self._stance(k))
        return self.odometry.update(root_q, q, self._stance(k))

    def batch(self, k: int, q: np.ndarray, dq: np.ndarray, imu_quat_wxyz: np.ndarray, gyro_b: np.ndarray,
              action: np.ndarray, root_p: np.ndarray | None = None) -> StepBatch:
        """The step batch at frame k for the measured state, the pelvis at ``root_p`` (W, m;
        None: the reference's)."""
        ref = self.ref
        k = int(min(k, ref.num_frames - 1))
        root_q = self._root_orientation_W(imu_quat_wxyz, k)
        root_p = ref.root_pos[k] if root_p is None else np.asarray(root_p, float)
        pos, quat = self.kin.body_poses(np.concatenate([root_p, root_q, q])[None])
        L = len(TRACKED_LINKS)
        zeros3 = np.zeros((1, L, 3))
        hz = np.minimum(k + contract.horizon_offsets(self.cfg.horizon), ref.num_frames - 1)
        J = len(self.default)
        one = lambda x: np.asarray(x, float)[None]
        return StepBatch(
            body_pos_w=pos[:, self.link_idx], body_quat_w=quat[:, self.link_idx],
            body_lin_vel_w=zeros3, body_ang_vel_w=zeros3,
            root_pos_w=one(root_p), root_quat_w=one(root_q), root_ang_vel_b=one(gyro_b),
            joint_pos=one(q), joint_vel=one(dq), action=one(action), prev_action=one(self.prev_action),
            default_joint_pos=self.default, joint_lo=np.full(J, -np.inf), joint_hi=np.full(J, np.inf),
            ref_body_pos_w=one(ref.body_pos_w[k]), ref_body_quat_w=one(ref.body_quat_w[k]),
            ref_body_lin_vel_w=one(ref.body_lin_vel_w[k]), ref_body_ang_vel_w=one(ref.body_ang_vel_w[k]),
            ref_joint_pos=one(ref.joint_pos[k]), ref_joint_vel=one(ref.joint_vel[k]),
            ref_joint_pos_horizon=ref.joint_pos[hz][None], ref_joint_vel_horizon=ref.joint_vel[hz][None],
            work_active=one(ref.work[k]).astype(bool), safety_active=one(ref.safety[k]).astype(bool),
            d_w=one(0.0 if np.isnan(ref.d_w) else ref.d_w), task_hand=ref.task_hand[None],
            hand_gap=np.zeros((1, 2)), hand_mesh_min_gap=np.zeros((1, 2)),
            knee_contact_active=ref.knee[k][None], knee_gap=np.zeros((1, 2)),
            undesired_contact_force=np.zeros((1, 0)), sole_gap=np.zeros((1, 2, 5)),
            height_scan=np.zeros((1, self.S)), dt=contract.CONTROL_DT_S)

    def __call__(self, k: int, q, dq, imu_quat_wxyz, gyro_b) -> np.ndarray:
        """The actor observation (D_actor,) at reference frame k (the previous action is
        the one returned to :meth:`record_action`)."""
        b = self.batch(k, q, dq, imu_quat_wxyz, gyro_b, self.prev_action,
                       self.pelvis_position(k, np.asarray(q, float), imu_quat_wxyz))
        if not self.started:   # a fresh start sees a robot that has been still, as in training
            self.history.reset(np.array([0]), obs_terms.proprio_frame(b))
            self.started = True
        obs, actor_dim = obs_terms.compute_observations(b, self.history, self.cfg, None)
        self.history.push(obs_terms.proprio_frame(b))
        return obs[0, :actor_dim]

    def record_action(self, action: np.ndarray):
        self.prev_action = np.asarray(action, float).copy()
