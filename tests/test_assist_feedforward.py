"""The training hoist, the feedforward residual base and the multi-roof VecEnv."""


import mujoco
import numpy as np
import pytest

from roofopt_rl.tasks.tracking.assist import AssistConfig, hoist_wrench, next_scale
from roofopt_rl.tasks.tracking.env import EnvConfig, MultiRoofVecEnv, TrackingCore, make_vec_env, split_envs
from roofopt_rl.tasks.tracking.feedforward import feedforward_offsets
from roofopt_rl.sim.randomization import RandomizationConfig


@pytest.fixture(scope="module")
def reference(nailgun_clip):
    return nailgun_clip[0]


def _q_z(angle):
    return np.array([[np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]])


def test_hoist_wrench_by_hand():
    cfg = AssistConfig(kp_n_per_m=1000.0, kd_n_s_per_m=100.0, kr_nm_per_rad=50.0, dr_nm_s_per_rad=5.0)
    p, v, w = np.zeros((1, 3)), np.array([[0.0, 0.2, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    p_ref = np.array([[0.1, 0.0, 0.0]])
    # pelvis yawed 0.3 rad, reference at 0.1: the error rotation is -0.2 rad about z
    wrench = hoist_wrench(p, v, _q_z(0.3), w, p_ref, np.zeros((1, 3)), _q_z(0.1), np.zeros((1, 3)), cfg, 0.5)
    expected = 0.5 * np.array([1000 * 0.1, -100 * 0.2, 0.0, 0.0, 0.0, 50 * -0.2 - 5 * 1.0])
    assert np.allclose(wrench[0], expected)


def test_curriculum_fades_strengthens_and_stays_off():
    cfg = AssistConfig(lower_below=0.05, raise_above=0.25, step=0.1, off_below=0.05)
    assert next_scale(1.0, 0.0, cfg) == pytest.approx(0.9)
    assert next_scale(0.5, 1.0, cfg) == pytest.approx(0.6)
    assert next_scale(0.5, 0.1, cfg) == pytest.approx(0.5)     # between the thresholds: unchanged
    assert next_scale(1.0, 1.0, cfg) == 1.0
    assert next_scale(0.12, 0.0, cfg) == 0.0                   # 0.02 < off_below: gone
    assert next_scale(0.0, 5.0, cfg) == 0.0                    # and it does not come back


def test_feedforward_holds_a_horizontal_link_by_hand():
    # a free base with a hinge carrying a 2 kg point mass 0.5 m out, horizontal: the hinge
    # must supply m g l whatever the support force is
    xml = """<mujoco><option gravity="0 0 -9.81"/><worldbody>
      <body name="base" pos="0 0 1"><freejoint/><geom type="box" size=".1 .1 .1" mass="5"/>
        <site name="foot" pos="0 0 -0.1"/>
        <body name="arm"><joint name="hinge" type="hinge" axis="0 1 0"/>
          <geom type="sphere" pos="0.5 0 0" size="0.01" mass="2"/></body></body></worldbody>
      <actuator><position joint="hinge" kp="100" kv="2"/></actuator></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "foot")
    qpos = np.array([[0, 0, 1, 1, 0, 0, 0, 0.0]])
    off = feedforward_offsets(m, qpos, np.zeros((1, 7)), np.zeros((1, 7)), [np.array([site])],
                              np.array([6]), np.array([100.0]), np.array([2.0]), np.array([50.0]))
    # +y hinge axis: the arm along +x falls toward -z, i.e. about +y: holding it needs -m g l
    assert off[0, 0] == pytest.approx(-2 * 9.81 * 0.5 / 100.0, rel=1e-6)
    # clipped at the motor's torque: effort 5 N m / kp 100
    off = feedforward_offsets(m, qpos, np.zeros((1, 7)), np.zeros((1, 7)), [np.array([site])],
                              np.array([6]), np.array([100.0]), np.array([2.0]), np.array([5.0]))
    assert off[0, 0] == pytest.approx(-0.05)


def _standing_error(reference, **cfg):
    c = EnvConfig(action_mode="reference_residual", nthread=1, dr=RandomizationConfig(enabled=False),
                  first_frame_share=1.0, **cfg)
    core = TrackingCore([reference], 1, c, seed=0)
    core.reset([0])
    err = []
    for _ in range(25):
        b, *_ = core.step(np.zeros((1, 29)))
        err.append(np.abs(b.joint_pos - b.ref_joint_pos).mean())
    return float(np.mean(err)), core


def test_feedforward_and_hoist_hold_the_reference_better(reference):
    plain, _ = _standing_error(reference, feedforward=False)
    ff, _ = _standing_error(reference)
    hoisted, core = _standing_error(reference, assist=AssistConfig())
    # the shipped nailgun clip's first frame: 0.043 against 0.053 rad mean joint error (0.82; with
    # the reference retargeted before the pelvis followed the hips, under 0.8)
    assert ff < 0.9 * plain
    assert hoisted < ff
    assert core.assist_active
    core.set_evaluation(True)
    assert not core.assist_active       # never in evaluation


def test_multi_roof_env_splits_and_concatenates(nailgun_clip, tmp_path):
    from roofopt.motion import RobotMotion

    _, motion_path, spec_path, _ = nailgun_clip
    m = RobotMotion.load(motion_path)
    m.meta = {**m.meta, "roof": {**m.meta["roof"], "pitch_deg": 9.0}}
    other = m.save(tmp_path / "m9.npz")
    config = {"motions": [{"motion": str(motion_path), "spec": str(spec_path)},
                          {"motion": str(other), "spec": str(spec_path)}],
              "condition": "C", "env": {"assist": {}}}
    env = make_vec_env(config, 5, seed=0)
    assert isinstance(env, MultiRoofVecEnv)
    assert [g.num_envs for g in env.groups] == [3, 2]
    assert sorted(g.core.roof.spec["pitch_deg"] for g in env.groups) == [9.0, 17.0]
    obs = env.reset()
    assert obs.shape == (5, env.observation_space.shape[0])
    obs, rew, done, infos = env.step(np.zeros((5, 29), np.float32))
    assert obs.shape[0] == rew.shape[0] == done.shape[0] == len(infos) == 5
    scales = env.env_method("update_assist")   # one hoist for every roof
    assert len(scales) == 5 and len(set(scales)) == 1
    assert {g.core.assist_scale for g in env.groups} == {scales[0]}
    assert env.get_attr("actor_obs_dim")[0] == env.groups[0].actor_obs_dim
    assert split_envs(7, 3) == [3, 2, 2]
    with pytest.raises(ValueError):
        split_envs(2, 3)
