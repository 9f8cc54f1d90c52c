"""The one 50 Hz reference type: built for a policy, saved and loaded in one place, read by the env."""

import numpy as np
import pytest

from roofopt.motion import TrackingReference
from roofopt_rl.tasks.tracking.batch import TRACKED_LINKS
from roofopt_rl.tasks.tracking.reference import command_reference, reference_from_entry, standing_reference


def test_policy_reference_round_trips_with_its_task_semantics(nailgun_clip, tmp_path):
    ref = nailgun_clip[0]
    assert ref.body_names == TRACKED_LINKS and ref.has_task
    # the root is the pelvis column of the body arrays
    np.testing.assert_array_equal(ref.root_pos, ref.body_pos_w[:, 0])
    back = TrackingReference.load(ref.save(tmp_path / "ref.npz"))
    assert back.name == ref.name and back.roof_spec == ref.roof_spec and back.meta == ref.meta
    for k in TrackingReference._ARRAYS + TrackingReference._TASK_ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(ref, k))
    assert back.work.dtype == bool and back.knee.shape == (ref.num_frames, 2)
    assert np.isnan(back.d_w) == np.isnan(ref.d_w) and (np.isnan(ref.d_w) or back.d_w == ref.d_w)
    # a config entry can name the saved file instead of motion + spec
    entry = reference_from_entry({"reference": str(tmp_path / "ref.npz"), "name": "saved"})
    assert entry.name == "saved"
    np.testing.assert_array_equal(entry.support, ref.support)


def test_a_full_body_reference_has_no_task_and_the_env_refuses_it(nailgun_clip, tmp_path):
    from roofopt.kinematics import to_tracking_reference
    from roofopt.motion import RobotMotion
    from roofopt_rl.tasks.tracking.env import TrackingCore

    _, motion_path, _, _ = nailgun_clip
    full = to_tracking_reference(RobotMotion.load(motion_path))
    assert not full.has_task and len(full.body_names) > len(TRACKED_LINKS)
    back = TrackingReference.load(full.save(tmp_path / "full.npz"))
    assert not back.has_task and back.body_names == full.body_names
    with pytest.raises(ValueError, match="no task masks"):
        TrackingCore([full], 1)
    with pytest.raises(ValueError, match="no task masks"):
        reference_from_entry({"reference": str(tmp_path / "full.npz")})
    with pytest.raises(KeyError, match="no body"):
        full.select_bodies(["pelvis", "tail_link"])


def test_half_given_task_semantics_and_wrong_shapes_are_errors(nailgun_clip):
    ref = nailgun_clip[0]
    from dataclasses import replace

    with pytest.raises(ValueError, match="without knee"):
        replace(ref, knee=None)
    with pytest.raises(ValueError, match="body_pos_w has shape"):
        replace(ref, body_pos_w=ref.body_pos_w[:, :3])


def test_standing_and_command_references_keep_root_and_bodies_together(nailgun_clip):
    ref = nailgun_clip[0]
    stand = standing_reference(ref, duration_s=1.0, frame=5)
    assert stand.num_frames == 51
    np.testing.assert_array_equal(stand.root_pos, np.repeat(ref.root_pos[5:6], 51, axis=0))
    np.testing.assert_array_equal(stand.root_lin_vel, 0.0)
    cmd = command_reference(ref, [0.2, 0.0, 0.0], duration_s=1.0, d_w=0.3)
    # 1 s at 0.2 m/s: the pelvis (and every link) 0.2 m further along x at the end
    np.testing.assert_allclose(cmd.root_pos[-1] - cmd.root_pos[0], [0.2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(cmd.body_pos_w[-1] - cmd.body_pos_w[0], [[0.2, 0, 0]] * len(TRACKED_LINKS), atol=1e-12)
    np.testing.assert_array_equal(cmd.root_lin_vel, [[0.2, 0, 0]] * cmd.num_frames)
    assert cmd.work.all() and cmd.d_w == 0.3 and list(cmd.task_hand) == [False, True]
