"""The committed nailgun D actor (models/nailgun_D_held) stays deployable: the runner's
contract accepts it (joint order, rate, observation layout, action mode, default pose), so
a change to the observation or the action contract cannot leave it silently stale."""

from pathlib import Path

import numpy as np

from roofopt_rl.deploy.onnx_actor import onnx_actor
from roofopt_rl.deploy.runner import DeployConfig

ACTOR = Path(__file__).resolve().parents[1] / "models" / "nailgun_D_held" / "actor.onnx"


def test_the_committed_actor_meets_the_runners_contract():
    actor = onnx_actor(ACTOR)
    deploy = DeployConfig.from_metadata(actor.metadata)
    assert len(deploy.joint_names) == 29
    obs = np.random.default_rng(0).normal(size=(3, actor.actor_obs_dim)).astype(np.float32)
    action = np.asarray(actor(obs))
    assert action.shape == (3, 29) and np.all(np.isfinite(action))
    # the actor is a function of its input, not a constant
    assert np.abs(action[0] - action[1]).max() > 1e-3
