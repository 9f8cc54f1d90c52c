"""Batched physics on a GPU for the tracking environment: MuJoCo Warp (``mujoco-warp``).

Selected by ``EnvConfig(backend="warp")``; the CPU path (``mujoco.rollout``) stays the
default and nothing else in the environment changes: the host keeps the authoritative
state (qpos, qvel) and the numpy reward / observation / termination terms. Per policy
step this backend uploads the state, the PD targets and the hoist wrench, runs the 4
physics substeps in MJWarp (``nworld`` = number of environments), recomputes kinematics
of the final state on the device and downloads the state and the link / site poses.

Domain randomization: the per-environment friction, actuator gains, link masses and
inertias and torso COM of the randomized CPU models become MJWarp's batched model fields
(``put_model(batch_sizes=...)``), so both backends simulate the same parameters.

Differences from the CPU path, measured by ``benchmarks/bench_warp.py``: MJWarp computes
in float32 (the CPU path in float64), and its contact and solver code is its own, so
trajectories agree closely for a few steps and then drift apart as any two simulators
do. Depth rendering is not supported on this backend (``ValueError``). Without CUDA the
same code runs on Warp's CPU device: correct, slow (kernels compile for ~1 min once,
then are cached under ~/.cache/warp), used by the tests.
"""

from __future__ import annotations

import mujoco
import numpy as np

BATCHED_FIELDS = ("geom_friction", "actuator_gainprm", "actuator_biasprm", "body_mass", "body_inertia",
                  "body_ipos", "body_invweight0", "dof_invweight0")


def available() -> bool:
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except ImportError:
        return False
    return True


class WarpPhysics:
    """``nworld`` copies of one scene in MJWarp, with per-world randomized parameters."""

    def __init__(self, model: mujoco.MjModel, models: list[mujoco.MjModel], device: str | None = None,
                 nconmax: int | None = None, njmax: int | None = None):
        try:
            import mujoco_warp as mjw
            import warp as wp
        except ImportError as e:
            raise ImportError("backend='warp' needs mujoco-warp (pip install 'mujoco-warp>=4,<5')") from e
        self.wp, self.mjw = wp, mjw
        wp.init()
        self.device = device or ("cuda" if wp.is_cuda_available() else "cpu")
        self.nworld = len(models)
        self.nu, self.nbody = model.nu, model.nbody
        varied = any(m is not model for m in models)
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(model, batch_sizes={f: self.nworld for f in BATCHED_FIELDS} if varied else None)
            if varied:
                for f in BATCHED_FIELDS:
                    getattr(self.m, f).assign(np.stack([getattr(mm, f) for mm in models]).astype(np.float32))
            d = mujoco.MjData(model)
            mujoco.mj_forward(model, d)
            # ~20 contacts and ~80 constraint rows per G1 on the roof; allocate with margin
            self.d = mjw.put_data(model, d, nworld=self.nworld, nconmax=nconmax or 48, njmax=njmax or 256)
        self._zero_xfrc = np.zeros((self.nworld, self.nbody, 6), np.float32)

    def step(self, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray, xfrc: np.ndarray | None,
             nstep: int) -> tuple[np.ndarray, np.ndarray]:
        """Advance every world ``nstep`` substeps from (qpos, qvel) with constant ``ctrl`` (N, nu)
        and ``xfrc`` (N, nbody * 6 or N, nbody, 6; world-frame wrenches, None: none).
        Returns the new (qpos, qvel) as float64; :meth:`poses` then holds their kinematics."""
        wp, mjw, d = self.wp, self.mjw, self.d
        with wp.ScopedDevice(self.device):
            d.qpos.assign(np.asarray(qpos, np.float32))
            d.qvel.assign(np.asarray(qvel, np.float32))
            d.ctrl.assign(np.asarray(ctrl, np.float32))
            d.xfrc_applied.assign(self._zero_xfrc if xfrc is None else
                                  np.asarray(xfrc, np.float32).reshape(self.nworld, self.nbody, 6))
            for _ in range(nstep):
                mjw.step(self.m, d)
            mjw.kinematics(self.m, d)     # poses of the final state (step's own are one substep old)
            return d.qpos.numpy().astype(np.float64), d.qvel.numpy().astype(np.float64)

    def poses(self) -> dict[str, np.ndarray]:
        """World poses of the last :meth:`step`'s final state: xpos (N, nbody, 3), xquat (N, nbody, 4)
        wxyz, xmat (N, nbody, 3, 3), site_xpos (N, nsite, 3)."""
        from roofopt.spatial import quat_to_matrix

        d = self.d
        xquat = d.xquat.numpy().astype(np.float64)
        # mujoco-warp 4.2 keeps body orientations as quaternions only (no Data.xmat)
        xmat = (d.xmat.numpy().astype(np.float64).reshape(self.nworld, self.nbody, 3, 3) if hasattr(d, "xmat")
                else quat_to_matrix(xquat / np.linalg.norm(xquat, axis=-1, keepdims=True)))
        return {"xpos": d.xpos.numpy().astype(np.float64), "xquat": xquat, "xmat": xmat,
                "site_xpos": d.site_xpos.numpy().astype(np.float64)}
