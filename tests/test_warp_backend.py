"""The MuJoCo Warp backend against the CPU path (Warp's CPU device: no GPU needed)."""

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from roofopt_rl.tasks.tracking.assist import AssistConfig  # noqa: E402
from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingCore  # noqa: E402


@pytest.fixture(scope="module")
def reference(nailgun_clip):
    return nailgun_clip[0]


@pytest.fixture(scope="module", autouse=True)
def fast_cpu_kernels():
    """Warp compiles MuJoCo Warp's kernels for the CPU on a fresh machine: at LLVM's -O0 in
    half the time (37 s against 70 s measured), which ten steps of three worlds do not miss."""
    import warp as wp

    before = (wp.config.optimization_level, wp.config.load_module_max_workers)
    wp.config.optimization_level, wp.config.load_module_max_workers = 0, 2
    yield
    wp.config.optimization_level, wp.config.load_module_max_workers = before


def test_warp_and_cpu_agree_on_a_randomized_rollout(reference):
    # MuJoCo Warp has no no-slip pass: both backends with soft friction only
    cfg = dict(action_mode="reference_residual", assist=AssistConfig(), noslip_iterations=0)
    cpu = TrackingCore([reference], 3, EnvConfig(**cfg), seed=5)
    warp = TrackingCore([reference], 3, EnvConfig(backend="warp", warp_device="cpu", **cfg), seed=5)
    # the same randomized parameters reach the device's batched model fields
    fr = warp.physics.m.geom_friction.numpy()
    assert fr.shape[0] == 3
    assert np.allclose(fr, np.stack([m.geom_friction for m in cpu.models]), atol=1e-6)
    assert not np.allclose(fr[0], fr[1])
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.normal(0.0, 0.2, (3, 29))
        b_cpu, r_cpu, _, f_cpu, *_ = cpu.step(a)
        b_w, r_w, _, f_w, *_ = warp.step(a)
    # float32 on the device, float64 on the CPU: bodies agree to 0.2 mm over 10 policy steps
    # (mujoco-warp 4.2: 1.7e-4 m; 4.1: ~1e-5)
    assert np.abs(b_cpu.body_pos_w - b_w.body_pos_w).max() < 5e-4
    assert np.abs(r_cpu - r_w).max() < 1e-4
    assert (f_cpu == f_w).all()


def test_warp_backend_rejects_depth():
    from roofopt_rl.tasks.tracking.observations import ObservationConfig

    with pytest.raises(ValueError, match="depth"):
        import dataclasses

        from roofopt_rl.tasks.tracking.env import _check_backend_options
        _check_backend_options(EnvConfig(backend="warp", obs=dataclasses.replace(ObservationConfig(),
                                                                                 include_depth=True)))


def test_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="backend"):
        EnvConfig(backend="jax")


def test_warp_backend_refuses_the_no_slip_pass_it_does_not_have():
    from roofopt_rl.tasks.tracking.env import _check_backend_options

    with pytest.raises(ValueError, match="no-slip"):
        _check_backend_options(EnvConfig(backend="warp"))
    _check_backend_options(EnvConfig(backend="warp", noslip_iterations=0))
