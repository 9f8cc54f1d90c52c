"""The off-policy learners of the sample-efficiency comparison (roofopt_rl.learn.offpolicy)."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from roofopt_rl.learn import offpolicy


class _Recorder(gym.Env):
    """Keeps every action it is stepped with."""
    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    seen: list = []

    def reset(self, seed=None, options=None):
        return np.zeros(1, np.float32), {}

    def step(self, action):
        _Recorder.seen.append(np.array(action))
        return np.zeros(1, np.float32), 0.0, False, False, {}


class _Counter(gym.Env):
    """obs = [t, t+1, ..., t+5]; the episode ends after 3 steps."""
    observation_space = gym.spaces.Box(-np.inf, np.inf, (6,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)

    def reset(self, seed=None, options=None):
        self.t = 0
        return self._obs(), {}

    def _obs(self):
        return np.arange(self.t, self.t + 6, dtype=np.float32)

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, self.t >= 3, False, {}


def test_actor_observation_slices_observations_and_terminal_observations():
    venv = offpolicy.ActorObservation(DummyVecEnv([_Counter, _Counter]), 4)
    assert venv.observation_space.shape == (4,)
    np.testing.assert_array_equal(venv.reset(), [[0, 1, 2, 3]] * 2)
    for _ in range(2):
        venv.step(np.zeros((2, 2)))
    obs, _, done, infos = venv.step(np.zeros((2, 2)))
    assert done.all()
    np.testing.assert_array_equal(obs, [[0, 1, 2, 3]] * 2)                 # already reset
    np.testing.assert_array_equal(infos[0]["terminal_observation"], [3, 4, 5, 6])
    with pytest.raises(ValueError, match="actor_dim"):
        offpolicy.ActorObservation(DummyVecEnv([_Counter]), 7)


def test_bounded_actions_declare_the_box_and_pass_actions_through():
    venv = offpolicy.BoundedActions(DummyVecEnv([_Recorder]), 0.5)
    assert np.all(venv.action_space.low == -0.5) and np.all(venv.action_space.high == 0.5)
    venv.reset()
    _Recorder.seen.clear()
    action = np.array([[0.25, -0.4]], np.float32)
    venv.step(action)
    np.testing.assert_array_equal(_Recorder.seen[-1], action[0])   # unscaled, unclipped


def test_settings_are_checked():
    with pytest.raises(ValueError, match="unknown off-policy algorithm"):
        offpolicy.OffPolicySettings(algo="ddpg")
    with pytest.raises(ValueError, match="action_bound"):
        offpolicy.OffPolicySettings(action_bound=0.0)
    assert offpolicy.OffPolicySettings(num_envs=16, gradient_steps=1).updates_per_sample == pytest.approx(1 / 16)


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_learner_trains_on_the_tracking_env_and_acts_on_full_observations(nailgun_clip, algo):
    from roofopt_rl.tasks.tracking.env import EnvConfig, TrackingVecEnv

    ref = nailgun_clip[0]
    settings = offpolicy.settings_for(algo, num_envs=2, learning_starts=8, batch_size=8, net=(16,),
                                      buffer_size=1_000, action_bound=0.5, torch_threads=1)
    env = TrackingVecEnv([ref], 2, EnvConfig(action_mode="reference_residual"), seed=0)
    run = offpolicy.start(env, settings, seed=0)
    try:
        offpolicy.train_for(run, 60.0, max_steps=24)
        assert run.num_timesteps == 24 and run.wall_clock_s > 0
        offpolicy.train_for(run, 0.0, max_steps=24)             # no time left: nothing happens
        assert run.num_timesteps == 24
        assert run.model.replay_buffer.observations.shape[-1] == env.actor_obs_dim   # never the privileged part
        assert run.model._n_updates > 0                    # it learned, not only collected
        full = np.zeros((3, env.observation_space.shape[0]), np.float32)
        a = offpolicy.policy_fn(run.model, run.vecnorm)(full)
        assert a.shape == (3, 29) and np.all(np.abs(a) <= 0.5)
    finally:
        run.vecnorm.close()
