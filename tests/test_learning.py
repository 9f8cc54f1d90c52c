"""Learning stage: asymmetric policy, adaptive lr, training / checkpoints / resume, ONNX export.

Runs against a fake VecEnv with the TrackingVecEnv contract (flat [actor | critic-only]
observation, ``actor_obs_dim`` attribute, 29-D unbounded actions, ``reward_terms`` infos,
``TimeLimit.truncated`` endings, ``set_eval``), so it needs neither MuJoCo nor the env.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from roofopt_rl.learn import learning
from roofopt_rl.learn.learning import SMOKE, kl_adapted_lr

ACTOR_DIM, PRIV_DIM, ACT_DIM = 10, 4, 29


class FakeTrackingVecEnv(VecEnv):
    """x' = 0.9 x + 0.1 B a + w: the actor sees [x (6), reference (4)], the critic also a
    per-episode hidden drift c (4). Rewards: tracking exp(-|x[:4] - ref|^2), action rate.
    Episodes end on |x| > 4 (termination) or after ``horizon`` steps (time-out)."""

    def __init__(self, num_envs: int, seed: int, horizon: int = 30, fail_after_steps: int | None = None):
        obs_space = spaces.Box(-np.inf, np.inf, (ACTOR_DIM + PRIV_DIM,), np.float32)
        act_space = spaces.Box(-np.inf, np.inf, (ACT_DIM,), np.float32)
        self.render_mode = None
        super().__init__(num_envs, obs_space, act_space)
        self.actor_obs_dim = ACTOR_DIM
        self.rng = np.random.default_rng(seed)
        self.B = np.random.default_rng(0).normal(size=(6, ACT_DIM)) / np.sqrt(ACT_DIM)
        self.horizon, self.fail_after_steps = horizon, fail_after_steps
        self.eval_mode, self.steps = False, 0
        self.x = np.zeros((num_envs, 6))
        self.ref = np.zeros((num_envs, 4))
        self.c = np.zeros((num_envs, 4))
        self.t = np.zeros(num_envs, int)
        self.prev_a = np.zeros((num_envs, ACT_DIM))
        self.deploy_metadata = {
            "joint_names": [f"joint_{i}" for i in range(ACT_DIM)], "action_scale": [0.25] * ACT_DIM,
            "default_joint_pos": [0.1 * i for i in range(ACT_DIM)], "kp": [40.0] * ACT_DIM, "kd": [2.5] * ACT_DIM,
            "observation_layout": "x:6,ref:4"}

    def _reset_env(self, i):
        self.x[i] = self.rng.normal(scale=0.5, size=6)
        self.ref[i] = self.rng.normal(scale=0.5, size=4)
        self.c[i] = 0.0 if self.eval_mode else self.rng.normal(scale=0.05, size=4)
        self.t[i] = 0
        self.prev_a[i] = 0.0

    def _obs(self):
        return np.concatenate([self.x, self.ref, self.c], axis=1).astype(np.float32)

    def reset(self):
        for i in range(self.num_envs):
            self._reset_env(i)
        return self._obs()

    def step_async(self, actions):
        self.actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self):
        self.steps += 1
        if self.fail_after_steps is not None and self.steps > self.fail_after_steps:
            raise RuntimeError("simulated crash")
        a = np.clip(self.actions, -3, 3)
        self.x = 0.9 * self.x + 0.1 * a @ self.B.T
        self.x[:, :4] += self.c
        self.t += 1
        track = np.exp(-np.sum((self.x[:, :4] - self.ref) ** 2, axis=1))
        rate = -0.01 * np.sum((a - self.prev_a) ** 2, axis=1)
        self.prev_a = a
        rewards = (track + rate).astype(np.float32)
        terminated = np.abs(self.x).max(axis=1) > 4.0
        truncated = (self.t >= self.horizon) & ~terminated
        dones = terminated | truncated
        obs = self._obs()
        infos = []
        for i in range(self.num_envs):
            info = {"reward_terms": {"track": float(track[i]), "action_rate": float(rate[i])}}
            if dones[i]:
                info["terminal_observation"] = obs[i].copy()
                info["TimeLimit.truncated"] = bool(truncated[i])
                self._reset_env(i)
            infos.append(info)
        return self._obs(), rewards, dones, infos

    def set_eval(self, flag: bool):
        self.eval_mode = bool(flag)

    def close(self):
        pass

    def _idx(self, indices):
        return list(range(self.num_envs)) if indices is None else ([indices] if isinstance(indices, int) else list(indices))

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._idx(indices)]

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        out = getattr(self, method_name)(*args, **kwargs)
        return [out for _ in self._idx(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._idx(indices)]


def make_fake_vec_env(config: dict, num_envs: int, seed: int) -> FakeTrackingVecEnv:
    return FakeTrackingVecEnv(num_envs, seed, horizon=int(config.get("horizon", 30)),
                              fail_after_steps=config.get("fail_after_steps"))


CONFIG = {"motion": "fake.npz", "condition": "D"}


def _train(out, iterations, config=CONFIG, **kw):
    budget = dataclasses.replace(SMOKE, iterations=iterations)
    return learning.train(config, budget, seed=42, out_dir=out, progress=False, env_factory=make_fake_vec_env, **kw)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    result = learning.train(CONFIG, "smoke", seed=42, out_dir=out, progress=False, env_factory=make_fake_vec_env)
    return out, result


# --------------------------------------------------------------------------- policy
def test_actor_reads_only_actor_part_critic_reads_all(smoke_run):
    out, _ = smoke_run
    model, _ = learning.load(out)
    policy = model.policy
    assert policy.actor_obs_dim == ACTOR_DIM
    assert [m.out_features for m in policy.mlp_extractor.policy_net if isinstance(m, th.nn.Linear)] == [512, 256, 128]
    assert [m.out_features for m in policy.mlp_extractor.value_net if isinstance(m, th.nn.Linear)] == [512, 256, 128]
    assert all(isinstance(m, (th.nn.Linear, th.nn.ELU)) for m in policy.mlp_extractor.policy_net)
    obs = th.randn(8, ACTOR_DIM + PRIV_DIM)
    obs2 = obs.clone()
    obs2[:, ACTOR_DIM:] += 5.0 * th.randn(8, PRIV_DIM)  # change only critic-only entries
    with th.no_grad():
        a1 = policy.get_distribution(obs).distribution.mean
        a2 = policy.get_distribution(obs2).distribution.mean
        v1, v2 = policy.predict_values(obs), policy.predict_values(obs2)
    assert th.equal(a1, a2)
    assert not th.allclose(v1, v2)
    obs3 = obs.clone()
    obs3[:, 0] += 1.0  # an actor entry changes the action
    with th.no_grad():
        assert not th.allclose(policy.get_distribution(obs3).distribution.mean, a1)


def test_initial_std_is_one():
    from stable_baselines3.common.utils import FloatSchedule

    from roofopt_rl.learn.policy import AsymmetricActorCriticPolicy

    env = FakeTrackingVecEnv(2, 0)
    pol = AsymmetricActorCriticPolicy(env.observation_space, env.action_space, FloatSchedule(1e-3),
                                      actor_obs_dim=ACTOR_DIM)
    assert th.allclose(th.exp(pol.log_std), th.ones(ACT_DIM))
    assert pol.log_std.shape == (ACT_DIM,)  # state-independent
    with pytest.raises(ValueError):
        AsymmetricActorCriticPolicy(env.observation_space, env.action_space, FloatSchedule(1e-3),
                                    actor_obs_dim=ACTOR_DIM + PRIV_DIM + 1)


# --------------------------------------------------------------------------- adaptive lr
def test_kl_rule():
    assert kl_adapted_lr(1e-3, 0.05) == pytest.approx(1e-3 / 1.5)       # KL > 2 * 0.01: lower
    assert kl_adapted_lr(1e-3, 0.001) == pytest.approx(1.5e-3)          # KL < 0.01 / 2: raise
    assert kl_adapted_lr(1e-3, 0.01) == 1e-3                            # in the band: keep
    assert kl_adapted_lr(1e-3, 0.02) == 1e-3                            # boundaries are inside the band
    assert kl_adapted_lr(1e-3, 0.005) == 1e-3
    assert kl_adapted_lr(1e-3, 0.0) == 1e-3                             # rsl_rl: raise only for KL > 0
    assert kl_adapted_lr(1e-3, float("nan")) == 1e-3
    assert kl_adapted_lr(1.2e-5, 1.0) == 1e-5                           # floor
    assert kl_adapted_lr(8e-3, 1e-4) == 1e-2                            # ceiling


def test_ppo_settings_are_the_papers(smoke_run):
    out, _ = smoke_run
    model, _ = learning.load(out)
    assert (model.n_steps, model.n_epochs, model.gamma, model.gae_lambda) == (24, 5, 0.99, 0.95)
    assert model.batch_size == SMOKE.num_envs * 24 // 4
    assert (model.ent_coef, model.vf_coef, model.max_grad_norm) == (0.005, 1.0, 1.0)
    assert model.clip_range(1.0) == 0.2 and model.clip_range_vf(1.0) == 0.2
    assert model.target_kl is None and model.adaptive_lr
    assert learning.PAPER.num_envs == 4096 and learning.PAPER.iterations == 30_000
    assert learning.PAPER.total_timesteps == 4096 * 24 * 30_000
    assert learning.CPU.time_limit_s <= 3600


# --------------------------------------------------------------------------- training
def test_smoke_training_writes_checkpoints_and_logs(smoke_run):
    out, result = smoke_run
    assert result.iterations == SMOKE.iterations
    assert result.num_timesteps == SMOKE.total_timesteps
    assert result.stopped_by == "iterations"
    ck = Path(result.checkpoint)
    assert ck == learning.latest_checkpoint(out)
    assert {p.name for p in ck.iterdir()} == {"model.zip", "vecnormalize.pkl", "state.json"}
    state = json.loads((ck / "state.json").read_text())
    assert state["num_timesteps"] == result.num_timesteps and state["iterations"] == 2
    assert state["learning_rate"] == pytest.approx(result.learning_rate)
    assert state["wall_clock_s"] > 0
    assert not list((out / "checkpoints").glob(".*"))  # no temporary leftovers
    assert list((out / "logs" / "tensorboard").glob("events.out.tfevents.*"))
    rows = list(csv.DictReader(open(out / "logs" / "progress_000.csv")))
    assert rows
    assert {"reward_terms/track", "reward_terms/action_rate", "episode/length_mean"} <= set(rows[0])
    assert any(r["reward_terms/track"] for r in rows)
    assert json.loads((out / "deploy_metadata.json").read_text())["observation_layout"] == "x:6,ref:4"
    # the adaptive rule acted (the per-minibatch KL of a first update is outside the band)
    assert any(r.get("train/lr_changes") not in (None, "", "0") for r in rows)


def test_resume_continues_after_a_kill(tmp_path):
    steps = SMOKE.steps_per_iteration
    full = _train(tmp_path / "full", 4)
    assert full.num_timesteps == 4 * steps

    run = tmp_path / "killed"
    with pytest.raises(RuntimeError, match="simulated crash"):  # dies in its third rollout
        _train(run, 4, config={**CONFIG, "fail_after_steps": 2 * 24 + 5})
    ck = learning.latest_checkpoint(run)
    state = learning.read_state(ck)
    assert state["iterations"] == 2 and state["num_timesteps"] == 2 * steps
    model, _ = learning.load(run)
    assert model.num_timesteps == 2 * steps
    assert model.current_lr == pytest.approx(state["learning_rate"])
    assert model.learning_rate == pytest.approx(state["learning_rate"])
    assert model.lr_schedule(1.0) == pytest.approx(state["learning_rate"])

    (run / "checkpoints" / ".iter_000003.partial").mkdir()  # a save the kill interrupted
    # the env config must stay the same to resume: drop the crash switch by rewriting config.json
    (run / "config.json").write_text(json.dumps(CONFIG))
    resumed = _train(run, 4)
    assert resumed.resumed_from_iteration == 2
    assert resumed.num_timesteps == full.num_timesteps == 4 * steps
    assert learning.read_state(resumed.checkpoint)["segment"] == 1
    assert not list((run / "checkpoints").glob(".*"))
    rows = list(csv.DictReader(open(run / "logs" / "progress_001.csv")))
    first_lr = next(float(r["train/learning_rate"]) for r in rows if r.get("train/learning_rate"))
    assert first_lr == pytest.approx(state["learning_rate"])  # the resumed update started from the saved lr
    # resuming a finished run does nothing more
    again = _train(run, 4)
    assert again.num_timesteps == 4 * steps and again.checkpoint == resumed.checkpoint
    # another env config in the same run dir is refused
    with pytest.raises(ValueError, match="another env config"):
        _train(run, 5, config={**CONFIG, "condition": "C"})


def test_time_limit_stops_between_iterations(tmp_path):
    budget = dataclasses.replace(SMOKE, iterations=1000, time_limit_s=0.0)
    r = learning.train(CONFIG, budget, seed=1, out_dir=tmp_path / "a", progress=False, env_factory=make_fake_vec_env)
    assert r.stopped_by == "time_limit" and r.iterations == 0 and r.num_timesteps == 0
    budget = dataclasses.replace(SMOKE, iterations=100_000, time_limit_s=2.0, checkpoint_every=1000)
    r = learning.train(CONFIG, budget, seed=1, out_dir=tmp_path / "b", progress=False, env_factory=make_fake_vec_env)
    assert r.stopped_by == "time_limit" and 0 < r.iterations < 100_000
    assert r.num_timesteps == r.iterations * SMOKE.steps_per_iteration  # no half-collected rollout counted
    assert r.wall_clock_s < 2.5
    assert learning.read_state(r.checkpoint)["iterations"] == r.iterations  # saved on the way out


def test_policy_fn_is_deterministic(smoke_run):
    out, _ = smoke_run
    model, vecnorm = learning.load(out)
    act = learning.policy_fn(model, vecnorm)
    obs = np.random.default_rng(0).normal(size=(5, ACTOR_DIM + PRIV_DIM)).astype(np.float32)
    a1, a2 = act(obs), act(obs)
    assert a1.shape == (5, ACT_DIM) and np.array_equal(a1, a2)
    assert act(obs[0]).shape == (ACT_DIM,)


# --------------------------------------------------------------------------- export
def test_onnx_export_matches_torch_and_carries_metadata(smoke_run, tmp_path):
    from roofopt_rl.deploy.onnx_actor import onnx_actor, read_metadata
    from roofopt_rl.learn.export import export_onnx

    out, _ = smoke_run
    model, vecnorm = learning.load(out)
    rng = np.random.default_rng(3)
    # non-trivial statistics, so that folding the normalizer matters
    vecnorm.obs_rms.mean = rng.normal(size=ACTOR_DIM + PRIV_DIM)
    vecnorm.obs_rms.var = rng.uniform(0.1, 4.0, size=ACTOR_DIM + PRIV_DIM)
    meta = json.loads((out / "deploy_metadata.json").read_text())
    path = export_onnx(model, vecnorm, tmp_path / "actor.onnx", meta)
    actor = onnx_actor(path)
    obs = rng.normal(scale=2.0, size=(64, ACTOR_DIM + PRIV_DIM)).astype(np.float32)
    obs[:3, :ACTOR_DIM] = 40.0  # beyond the normalizer's clip
    torch_actions = learning.policy_fn(model, vecnorm)(obs)
    onnx_actions = actor(obs[:, :ACTOR_DIM])
    np.testing.assert_allclose(onnx_actions, torch_actions, atol=1e-5, rtol=0)
    np.testing.assert_allclose(actor(obs[0, :ACTOR_DIM]), torch_actions[0], atol=1e-5, rtol=0)

    m = read_metadata(path)
    assert m["joint_names"] == meta["joint_names"]
    np.testing.assert_array_equal(m["action_scale"], meta["action_scale"])
    np.testing.assert_array_equal(m["default_joint_pos"], meta["default_joint_pos"])
    np.testing.assert_array_equal(m["kp"], meta["kp"])
    np.testing.assert_array_equal(m["kd"], meta["kd"])
    assert m["actor_obs_dim"] == ACTOR_DIM and m["policy_rate_hz"] == 50.0
    assert m["observation_layout"] == "x:6,ref:4"
    assert actor.metadata["joint_names"] == meta["joint_names"]
    with pytest.raises(ValueError, match="lacks"):
        export_onnx(model, vecnorm, tmp_path / "bad.onnx", {k: v for k, v in meta.items() if k != "kp"})


# --------------------------------------------------------------------------- CLI
def test_cli_train_and_export(tmp_path, capsys):
    from roofopt_rl import cli

    run = tmp_path / "run"
    (tmp_path / "m.npz").write_bytes(b"")          # the fake env reads neither file
    (tmp_path / "m.taskspec.npz").write_bytes(b"")
    factory = f"{__name__}:make_fake_vec_env"
    rc = cli.main(["train", "--motion", str(tmp_path / "m.npz"), "--condition", "C", "--budget", "smoke", "--seed", "7",
                   "--out", str(run), "--json", "--iterations", "1", "--env-factory", factory])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["iterations"] == 1 and res["num_timesteps"] == SMOKE.steps_per_iteration
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["condition"] == "C"
    assert cfg["motions"] == [{"motion": str(tmp_path / "m.npz"), "spec": str(tmp_path / "m.taskspec.npz")}]
    rc = cli.main(["export", "--run", str(run), "--out", str(tmp_path / "a.onnx"), "--json"])
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["metadata"]["policy_rate_hz"] == "50.0"
    rc = cli.main(["train", "--motion", str(tmp_path / "m.npz"), "--condition", "C", "--seed", "7", "--out", str(run),
                   "--json", "--iterations", "1", "--no-resume", "--env-factory", factory])
    assert rc == 0 and json.loads(capsys.readouterr().out)["resumed_from_iteration"] is None
    assert list(run.glob("checkpoints.old-*"))


def test_cli_train_takes_a_recipes_env_and_ppo_settings(tmp_path, capsys):
    from roofopt.cli import main
    from roofopt_rl.learn.recipes import RECIPES

    run = tmp_path / "run"
    (tmp_path / "m.npz").write_bytes(b"")
    (tmp_path / "m.taskspec.npz").write_bytes(b"")
    rc = main(["rl", "train", "--motion", tmp_path / "m.npz", "--condition", "C", "--recipe", "residual_ff_balance",
               "--seed", "7", "--out", run, "--json", "--iterations", "1",
               "--env-factory", f"{__name__}:make_fake_vec_env"])
    assert rc == 0
    capsys.readouterr()
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["recipe"] == "residual_ff_balance" and cfg["env"] == RECIPES["residual_ff_balance"][0]
    model, _ = learning.load(run)
    # the recipe's initial action std (log -1.2), not the paper's (log 0): one PPO step moves it by < 0.1
    assert float(model.policy.log_std.mean()) == pytest.approx(-1.2, abs=0.1)
    with pytest.raises(SystemExit):
        main(["rl", "train", "--motion", tmp_path / "m.npz", "--condition", "C", "--recipe", "nope", "--out", run])


def test_cli_evaluate_forwards_its_arguments(monkeypatch):
    from roofopt.cli import main
    from roofopt_rl.learn import evaluation

    seen = {}
    monkeypatch.setattr(evaluation, "main", lambda argv, prog: seen.update(argv=argv, prog=prog) or 0)
    assert main(["rl", "evaluate", "--run", "x", "--episodes", "2"]) == 0
    assert seen == {"argv": ["--run", "x", "--episodes", "2"], "prog": "roofopt rl evaluate"}


# --------------------------------------------------------------------------- anchored fine-tuning
def test_anchor_kl_is_the_gaussian_divergence(smoke_run):
    """KL(pi || pi_anchor) for two Gaussians of one std whose means differ by delta in every
    action dimension is n * delta^2 / (2 std^2)."""
    model, _ = learning.load(smoke_run[0])
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(5, model.observation_space.shape[0])), dtype=th.float32)
    model.set_anchor(1.0)
    assert model.anchor_kl(obs).item() == pytest.approx(0.0, abs=1e-9)
    delta, std = 0.03, float(th.exp(model.policy.log_std[0]).detach())
    with th.no_grad():
        model.policy.action_net.bias += delta
    n = model.action_space.shape[0]
    assert model.anchor_kl(obs).item() == pytest.approx(n * delta ** 2 / (2 * std ** 2), rel=2e-3)
    model.set_anchor(0.0)
    assert model.anchor is None


def test_fine_tuning_starts_with_its_settings_and_keeps_its_anchor(tmp_path):
    """A run started from an iteration-0 checkpoint takes the call's lr (not the saved one);
    the anchor is the starting policy, saved with each checkpoint and the same after a resume;
    a strong anchor keeps the actor nearer its start than none does."""
    seed_ckpt = _train(tmp_path / "seed", 0).checkpoint    # a policy at iteration 0
    model, _ = learning.load(tmp_path / "seed")
    start_actor = [p.detach().clone() for p in model.policy.mlp_extractor.policy_net.parameters()]

    def drift(run):
        tuned, _ = learning.load(run)
        return sum(float((a - b.detach()).pow(2).sum())
                   for a, b in zip(start_actor, tuned.policy.mlp_extractor.policy_net.parameters()))

    runs = {}
    for coef in (0.0, 100.0):
        run = tmp_path / f"anchor{coef:g}"
        learning.start_from_checkpoint(run, seed_ckpt)
        settings = dataclasses.replace(learning.PAPER_PPO, learning_rate=3e-3, adaptive_lr=False, anchor_coef=coef)
        _train(run, 2, settings=settings)
        rows = list(csv.DictReader(max((run / "logs").glob("progress_*.csv")).read_text().splitlines()))
        assert float(next(r["train/learning_rate"] for r in rows if r.get("train/learning_rate"))) == pytest.approx(3e-3)
        runs[coef] = run
    anchored = runs[100.0]
    saved = th.load(learning.latest_checkpoint(anchored) / learning.ANCHOR_FILE, weights_only=True)
    for a, (name, b) in zip(start_actor, ((k, v) for k, v in saved.items() if k.startswith("mlp_extractor.policy_net"))):
        assert th.equal(a, b), name
    assert not (learning.latest_checkpoint(runs[0.0]) / learning.ANCHOR_FILE).exists()
    assert drift(anchored) < drift(runs[0.0])
    # the std a restart explores with, where asked
    run = tmp_path / "std"
    learning.start_from_checkpoint(run, seed_ckpt)
    frozen = dataclasses.replace(learning.PAPER_PPO, restart_std=0.02, critic_warmup_iterations=5)
    _train(run, 1, settings=frozen)
    tuned, _ = learning.load(run)
    assert np.allclose(th.exp(tuned.policy.log_std).detach().numpy(), 0.02)
    # resumed, the anchor is still the starting policy, not the checkpoint's own
    _train(anchored, 3, settings=dataclasses.replace(learning.PAPER_PPO, anchor_coef=100.0))
    resumed = th.load(learning.latest_checkpoint(anchored) / learning.ANCHOR_FILE, weights_only=True)
    assert all(th.equal(saved[k], resumed[k]) for k in saved)
