import warnings

# Drake's deprecation notices are not ours to fix and drown pytest's output.
warnings.filterwarnings("ignore", message=".*Deprecated.*")


import pytest  # noqa: E402

NAILGUN = "data/synthetic/nailgun_17deg"


@pytest.fixture(scope="session")
def nailgun_clip(tmp_path_factory):
    """The shipped synthetic nailgun clip registered (variant A) with its task spec, saved,
    and as a 50 Hz policy reference: (reference, motion_path, spec_path, directory)."""
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import load_annotation, roof_of, run_clip, task_spec_for
    from roofopt_rl.tasks.tracking.reference import build_reference

    out = tmp_path_factory.mktemp("nailgun_clip")
    outs, _ = run_clip(f"{NAILGUN}.txt.gz", out)
    motion = RobotMotion.load(outs.registered)
    spec = task_spec_for(motion, roof_of(motion), load_annotation(f"{NAILGUN}.annotation.json"))
    motion_path, spec_path = motion.save(out / "m.npz"), spec.save(out / "spec.npz")
    return build_reference(motion, spec, name="nailgun_A"), motion_path, spec_path, out


@pytest.fixture(scope="session")
def nailgun_refined(nailgun_clip):
    """The shipped synthetic nailgun clip refined (variant C) as a 50 Hz policy reference."""
    from roofopt.motion import RobotMotion
    from roofopt.pipeline import ground_clip, load_annotation
    from roofopt_rl.tasks.tracking.reference import build_reference

    _, motion_path, _, out = nailgun_clip
    refs, spec, _ = ground_clip(RobotMotion.load(motion_path), load_annotation(f"{NAILGUN}.annotation.json"),
                                on_infeasible="record")
    # saved too: a training config names its clips by file
    refs["C"].save(out / "nailgun_C.npz")
    spec.save(out / "nailgun_C.taskspec.npz")
    return build_reference(refs["C"], spec, name="nailgun_C")
