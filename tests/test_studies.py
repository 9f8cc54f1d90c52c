"""Every study script at the smoke budget: tables written with every column, jobs idempotent,
failures reported instead of aborting the grid."""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "studies"))

import grid  # noqa: E402


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return tmp_path_factory.mktemp("study_runs")


def _table(path: Path, columns):
    df = pd.read_csv(path)
    assert list(df.columns) == list(columns)
    md = path.with_suffix(".md").read_text()
    assert "SYNTHETIC" in md and "smoke" in md and "Paper" in md
    return df, md


def test_nailgun_ablation_smoke_and_idempotence(runs, tmp_path, capsys):
    import nailgun_ablation

    args = ["--budget", "smoke", "--conditions", "A", "D", "--seeds", "1", "--backend", "serial", "--base", "none",
            "--runs", str(runs), "--out", str(tmp_path), "--json"]
    assert nailgun_ablation.main(args) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    df, md = _table(tmp_path / "nailgun_ablation_smoke.csv",
                    nailgun_ablation.COLUMNS)
    assert set(df["method"]) == {"A-Raw", "D-Complete"}
    assert "E_work 0.531" in md            # the paper's D beside ours
    # a finished job is not retrained: the second run returns the stored results
    result = runs / "nailgun_ablation" / "D_seed1" / "result.json"
    stamp = result.stat().st_mtime_ns
    assert nailgun_ablation.main(args) == 0
    assert result.stat().st_mtime_ns == stamp
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"] == first["rows"]


@pytest.fixture(scope="module")
def ablation_d_run(runs, tmp_path_factory):
    """The smoke ablation's D run (paper actions), trained here unless an earlier test made it
    (the ablation's jobs are idempotent: a finished job is reused, not retrained)."""
    import nailgun_ablation

    args = ["--budget", "smoke", "--conditions", "D", "--seeds", "1", "--backend", "serial", "--base", "none",
            "--runs", str(runs), "--out", str(tmp_path_factory.mktemp("ablation_d"))]
    assert nailgun_ablation.main(args) == 0
    run = runs / "nailgun_ablation" / "D_seed1"
    assert (run / "config.json").exists()
    return run


@pytest.mark.xdist_group("dds")   # DDS on domain 1, as test_runner and test_sim_bridge
def test_sim_trials_rehearse_table_6_on_the_sim_bridge(runs, ablation_d_run, tmp_path):
    """A trained run (the smoke ablation's D, paper actions) through export, the sim bridge and
    the hardware runner's operator sequence; the table is labelled a simulation. The bridge runs
    in real time in its own process: a trial that the watchdog ended before the policy ran (a
    loaded machine) is skipped with the reason."""
    import sim_trials

    run = ablation_d_run
    assert sim_trials.main(["--run", str(run), "--motions", "nailgun", "--trials", "1", "--runs", str(runs),
                            "--hoist", "until-start", "--logs", str(tmp_path / "logs"), "--out", str(tmp_path),
                            "--json"]) == 0
    df = pd.read_csv(tmp_path / "physical_sim_bridge.csv")
    assert list(df["motion"]) == ["nailgun"] and df["sources"][0] == "sim"
    md = (tmp_path / "physical_sim_bridge.md").read_text()
    assert "simulation bridge" in md and "SYNTHETIC" in md and "How each trial ended: nailgun 0:" in md
    # a smoke policy falls: the completion line says none completed
    assert "Trials that completed their reference under the policy: nailgun 0/1 (none completed)." in md
    assert "unitree_mujoco" not in md and "roofopt_rl.deploy.sim_bridge" in md
    from roofopt_rl.deploy.runlog import read_log
    from roofopt_rl.deploy.safety import Mode

    meta, arrays = read_log(tmp_path / "logs" / "nailgun_trial0.log")
    assert meta["source"] == "sim_bridge" and meta["hoist"] == "until-start" and not meta["hoisted"]
    # the operator interpolated to the reference's first pose (where the policy starts in
    # training), not to the default pose, which differs from it by over 0.5 rad
    from roofopt.robot import constants
    from roofopt_rl.tasks.tracking.reference import reference_from_entry

    q0 = reference_from_entry(sim_trials.motion_clip("nailgun", runs).entry()).joint_pos[0]
    ended = md.split("How each trial ended: nailgun 0:")[1].split("\n")[0]
    if (arrays["state"] == int(Mode.POLICY)).sum() == 0 and ("loop overrun" in ended or "stale state" in ended):
        pytest.skip(f"this machine did not keep real time: the trial ended in{ended}")
    assert (arrays["state"] == int(Mode.POLICY)).sum() > 0, ended
    hold = arrays["q_cmd"][arrays["state"] == int(Mode.HOLD)]        # HOLD comes before POLICY
    assert np.abs(hold[-1] - q0).max() < 1e-3
    assert np.abs(hold[-1] - constants.default_joint_pos(meta["joint_names"])).max() > 0.5
    with pytest.raises(SystemExit):
        sim_trials.main(["--run", str(run), "--trials", "0"])


def test_sim_trials_take_one_policy_or_one_per_motion():
    import sim_trials

    assert sim_trials.policy_runs_of(["r"], ["nailgun", "bending"]) == {"nailgun": "r", "bending": "r"}
    assert sim_trials.policy_runs_of(["bending=b", "nailgun=n"], ["nailgun", "bending"]) == {"nailgun": "n",
                                                                                           "bending": "b"}
    for bad in (["nailgun=n"], ["nailgun=n", "kicking=k"], ["n", "b"], ["nailgun="]):
        with pytest.raises(ValueError, match="--run"):
            sim_trials.policy_runs_of(bad, ["nailgun", "bending"])


def test_sim_trials_bridge_physics_is_nominal_or_the_perturbed_set():
    """--physics: the nominal bridge, or SimPhysics.perturbed with the trial's collision geometry;
    anything else is refused before a bridge is built."""
    import sim_trials
    from roofopt_rl.deploy.sim_bridge import SimPhysics

    assert sim_trials.bridge_physics("training", "nominal") == SimPhysics(collision="training")
    pert = sim_trials.bridge_physics("training", "perturbed")
    assert pert.collision == "training" and pert.command_delay_ms == SimPhysics.perturbed().command_delay_ms > 0
    assert pert.dq_noise_std_rads > 0 and pert.friction < 1.0
    # the tables' words come from the physics used, not from a copy of its numbers
    assert f"friction {pert.friction:g}," in sim_trials.physics_note("perturbed")
    assert f"command delay {pert.command_delay_ms} ms" in sim_trials.physics_note("perturbed")
    with pytest.raises(ValueError, match="physics"):
        sim_trials.run_trial(None, None, None, Path("x.log"), {}, seed=0, physics="windy")
    with pytest.raises(SystemExit):
        sim_trials.main(["--run", "r", "--physics", "windy"])


def test_sim_trials_in_lockstep_are_deterministic_and_run_the_policy(runs, ablation_d_run, tmp_path):
    """``--clock lockstep``: the bridge's core stepped by the runner's clock, so the policy runs
    whatever the machine's load, and two trials with the same seed log the same motion: the
    second from the run's policy exported to ONNX beforehand, as a policy is handed over."""
    import sim_trials

    from roofopt_rl.deploy.runlog import read_log
    from roofopt_rl.deploy.safety import Mode
    from roofopt_rl.learn.export import export_run

    exported = export_run(ablation_d_run, tmp_path / "nailgun_D.onnx")
    with pytest.raises(SystemExit):
        sim_trials.main(["--run", str(tmp_path / "missing.onnx"), "--motions", "nailgun", "--runs", str(runs),
                         "--out", str(tmp_path)])
    logs = []
    for k, policy in enumerate((ablation_d_run, exported)):
        out = tmp_path / f"try{k}"
        assert sim_trials.main(["--run", str(policy), "--motions", "nailgun", "--trials", "1",
                                "--runs", str(runs), "--hoist", "until-start", "--clock", "lockstep", "--hold-s", "0.3",
                                "--interpolation-s", "0.4",
                                "--logs", str(out / "logs"), "--out", str(out), "--json"]) == 0
        meta, arrays = read_log(out / "logs" / "nailgun_trial0.log")
        assert meta["clock"] == "lockstep" and meta["hoist"] == "until-start"
        policy = np.flatnonzero(arrays["state"] == int(Mode.POLICY))
        assert len(policy) > 0
        # the operator held the pose 0.3 s (15 ticks) after the tick HOLD was reached, then started
        assert (arrays["state"][:policy[0]] == int(Mode.HOLD)).sum() == 1 + 15
        assert "Lockstep" in (out / "physical_sim_bridge.md").read_text()
        logs.append(arrays)
    assert len(logs[0]["q"]) == len(logs[1]["q"])
    np.testing.assert_array_equal(logs[0]["q"], logs[1]["q"])
    np.testing.assert_array_equal(logs[0]["q_cmd"], logs[1]["q_cmd"])


@pytest.mark.xdist_group("dds")
def test_the_hoist_is_released_when_told_and_not_after_the_trial_stopped():
    import threading

    import sim_trials

    from roofopt.geometry import Roof
    from roofopt_rl.deploy.sim_bridge import SimBridge

    roof = Roof.from_spec({"kind": "platform", "pitch_deg": 17.0})
    for stop_first in (False, True):
        bridge = SimBridge(roof, hoist=True)
        release, stop = threading.Event(), threading.Event()
        thread = sim_trials.release_hoist_on(bridge, release, stop)
        thread.join(0.2)
        assert thread.is_alive() and bridge.core.hoisted          # waits for the operator
        if stop_first:
            stop.set()
        release.set()
        thread.join(5.0)
        assert bridge.core.hoisted is stop_first
        bridge.close()


def test_cross_task_smoke(runs, tmp_path):
    import cross_task

    assert cross_task.main(["--budget", "smoke", "--tasks", "pushing", "--conditions", "D", "--seeds", "1",
                            "--backend", "serial", "--base", "none", "--runs", str(runs), "--out", str(tmp_path),
                            "--note", "one job, a wiring check"]) == 0
    df, md = _table(tmp_path / "cross_task_smoke.csv",
                    ["clip", "method", "seed", "train_steps", "train_wall_s", "hoist_at_end", "completed",
                     "survived_s", "e_foot_cm", "e_work_cm", "mean_hand_gap_cm", "d_handmesh_cm", "success"])
    assert list(df["clip"]) == ["pushing_17deg"]
    assert "pushing_18.5cm D-Complete" in md
    assert "- Note: one job, a wiring check" in md and "A full run of this table: 1 job;" in md


def test_motion_coverage_and_slope_matrix_smoke(runs, tmp_path):
    import motion_coverage

    assert motion_coverage.main(["--budget", "smoke", "--motion-types", "uphill", "--slope-sets", "17",
                                 "--episodes", "2", "--backend", "serial", "--runs", str(runs),
                                 "--out", str(tmp_path)]) == 0
    t1, _ = _table(tmp_path / "motion_coverage_smoke.csv",
                   ["motion", "train_slopes", "seed", "clips", "completed", "mpjpe_b_mm", "mpjpe_w_mm",
                    "paper_mpjpe_b_mm", "paper_mpjpe_w_mm"])
    assert list(t1["motion"]) == ["uphill"] and t1["paper_mpjpe_b_mm"][0] == pytest.approx(22.07)
    t2, _ = _table(tmp_path / "slope_matrix_smoke.csv",
                   ["train_slopes", "eval_slope", "seed", "seen_in_training", "success", "mpjpe_b_mm", "mpjpe_b_std",
                    "mpjpe_w_mm", "mpjpe_w_std", "paper_success", "paper_mpjpe_b_mm"])
    assert sorted(t2["eval_slope"]) == [9, 17, 25]
    assert list(t2[t2["eval_slope"] == 17]["seen_in_training"]) == [True]
    assert all(s.endswith("/2") for s in t2["success"])


def test_failed_job_is_reported_and_the_grid_goes_on(runs, tmp_path):
    from clips import task_clip

    good = task_clip("nailgun", runs)
    bad = grid.Clip("missing", str(tmp_path / "nope.npz"), str(tmp_path / "nope_spec.npz"))
    jobs = [grid.Job("faults", "bad", "C", 1, "smoke", (bad,), (bad,)),
            grid.Job("faults", "good", "C", 1, "smoke", (good,), (good,))]
    results = grid.run_grid(jobs, runs, backend="serial", retries=1)
    assert [r["status"] for r in results] == ["failed", "done"]
    assert results[0]["attempts"] == 2
    assert json.loads((runs / "faults" / "bad" / "error.json").read_text())["error"].startswith("FileNotFoundError")
    assert "bad (FileNotFoundError" in grid.missing_note(results)
    with pytest.raises(ValueError):
        grid.run_grid(jobs + jobs[:1], runs)


def test_physical_table_from_logs(tmp_path):
    import numpy as np
    import physical_table

    from roofopt.g1 import robot_points
    from roofopt_rl.deploy.runlog import LogRecord, RunLogWriter
    from roofopt_rl.deploy.safety import Mode

    names = robot_points().joint_names
    logs = []
    for k, motion in enumerate(["nailgun", "nailgun", "bending"]):
        path = tmp_path / f"trial{k}.log"
        with RunLogWriter(path, {"synthetic": True, "motion": motion}, joint_names=names, rate_hz=50.0) as w:
            for t in range(50):
                q_ref = np.zeros(29)
                q = q_ref + 0.01 * (k + 1)
                w.write(LogRecord(t / 50.0, q, np.zeros(29), q_ref, q_ref, [1, 0, 0, 0], [0, 0, 0],
                                  int(Mode.POLICY), 0, t))
        logs.append(str(path))
    assert physical_table.main(logs + ["--out", str(tmp_path), "--stem", "phys"]) == 0
    df = pd.read_csv(tmp_path / "phys.csv")
    assert list(df["motion"]) == ["nailgun", "bending"] and list(df["trials"]) == [2, 1]
    assert df["mpjpe_b_mm"][0] > 0
    assert "synthetic" in (tmp_path / "phys.md").read_text()
    with pytest.raises(ValueError):
        physical_table.main(["--motion", "broken"])


def test_ray_backend_runs_a_job(runs):
    pytest.importorskip("ray")
    from clips import task_clip

    clip = task_clip("nailgun", runs)
    job = grid.Job("ray", "A_seed1", "A", 1, "smoke", (clip,), (clip,))
    [res] = grid.run_grid([job], runs, backend="ray")
    assert res["status"] == "done" and res["train_steps"] > 0
    assert (runs / "ray" / "A_seed1" / "result.json").exists()


def test_baselines_smoke(runs, tmp_path):
    import baselines

    assert baselines.main(["--budget", "smoke", "--train-types", "uphill", "--seeds", "1", "--episodes", "2",
                           "--backend", "serial", "--runs", str(runs), "--out", str(tmp_path)]) == 0
    df, md = _table(tmp_path / "baselines_smoke.csv",
                    ["baseline", "seed", "train_steps", "eval_clip", "stable_completion", "falls", "survived_s",
                     "local_link_error_mm"])
    zs = df[df["baseline"].str.startswith("zero-shot")].iloc[0]
    assert zs["stable_completion"].endswith("/2") and zs["local_link_error_mm"] > 0
    assert "STANDS IN FOR SONIC" in md
    p, _ = _table(tmp_path / "baselines_smoke_pure_rl.csv",
                  ["baseline", "seed", "train_steps", "eval_clip", "nominal_completion", "task_success", "survived_s",
                   "window_s", "core_link_error_cm", "work_gap_error_cm", "lower_body_joint_acc_rms",
                   "prior_lower_body_joint_acc_rms"])
    row = p.iloc[0]
    assert row["nominal_completion"].endswith("/2") and row["prior_lower_body_joint_acc_rms"] > 0
    assert " +- " in row["core_link_error_cm"]


def test_fine_tune_from_the_committed_base(runs, tmp_path):
    import nailgun_ablation

    base = ROOT / "models" / "base_policy" / "checkpoint"
    if not (base / "state.json").exists():
        pytest.skip("no committed base policy")
    assert nailgun_ablation.main(["--budget", "smoke", "--conditions", "D", "--seeds", "7", "--backend", "serial",
                                  "--base", str(base), "--runs", str(runs / "ft"), "--out", str(tmp_path)]) == 0
    df = pd.read_csv(tmp_path / "nailgun_ablation_smoke.csv")
    res = json.loads((runs / "ft" / "nailgun_ablation" / "D_seed7" / "result.json").read_text())
    from roofopt_rl.learn.learning import read_state

    assert res["base_steps"] == read_state(base)["num_timesteps"] and res["train_steps"] > 0
    assert 0.0 <= df["hoist_at_end"][0] <= 1.0
    assert "FINE-TUNED" in (tmp_path / "nailgun_ablation_smoke.md").read_text()


def test_nailgun_policy_with_a_recipe_smoke(runs, tmp_path):
    """From scratch with a named recipe: the table names it, the controller options reach the
    run's config (and so its evaluation), the curves come from the recipe's own run folders."""
    import nailgun_policy

    assert nailgun_policy.main(["--budget", "smoke", "--recipe", "residual_ff_balance", "--conditions", "D",
                                "--seeds", "3", "--runs", str(runs / "np"), "--out", str(tmp_path), "--json"]) == 0
    stem = tmp_path / "nailgun_policy_residual_ff_balance_smoke_uncapped"
    md = stem.with_suffix(".md").read_text()
    assert "Recipe `residual_ff_balance`" in md and "SYNTHETIC" in md and "wall-clock cap none per run" in md
    assert len(pd.read_csv(stem.with_suffix(".csv"))) == 1
    assert Path(str(stem) + "_curves.png").stat().st_size > 0
    config = json.loads((runs / "np" / "residual_ff_balance_D_seed3" / "config.json").read_text())
    assert config["env"]["balance"] == {} and config["env"]["action_mode"] == "reference_residual"
    with pytest.raises(ValueError, match="unknown recipe"):
        nailgun_policy.main(["--budget", "smoke", "--recipe", "nope", "--runs", str(runs / "np"),
                             "--out", str(tmp_path)])


BUDGETED = ("motion_coverage", "nailgun_ablation", "cross_task", "baselines", "nailgun_policy")
UNBUDGETED = ("reference_ablation", "physical_table", "sim_trials", "work_phases", "strike_edges", "mesh_scenes",
              "distill_policy", "finetune_policy", "nailgun_ablation_distilled", "cross_task_distilled",
              "policy_robustness")


@pytest.mark.parametrize("script", BUDGETED + UNBUDGETED)
def test_readme_says_which_studies_take_a_budget(script, capsys):
    module = __import__(script)
    with pytest.raises(SystemExit):
        module.main(["--help"])
    text = capsys.readouterr().out
    takes = "--budget" in text and "--minutes" in text
    assert takes == (script in BUDGETED), script
    readme = (ROOT / "README.md").read_text()
    assert f"`{script}`" in readme.split("## Studies")[1].split("| table |")[0]


def test_distillation_table_counts_rounds_and_says_when_none_completed(tmp_path):
    import distill_policy

    ev = {"clip": "c", "completed": False, "success": False, "frames": 100, "of_frames": 500, "e_foot_cm": 0.1,
          "e_work_cm": None, "d_handmesh_cm": None, "mpjpe_b_mm": None}
    rnd = {"round": 0, "beta": 1.0, "dataset": 1000, "falls": 3, "mse": 0.01, "validation_mse": 0.02, "wall_s": 60.0,
           "student_evaluation": [ev]}
    report = {"clips": ["c"], "seed": 1, "synthetic": True, "settings": {"rounds": 2},
              "teacher_evaluation": [{**ev, "completed": True, "success": True, "frames": 500}],
              "rounds": [rnd, {**rnd, "round": 1, "beta": 0.5, "dataset": 2000, "wall_s": 120.0,
                                "student_evaluation": [{**ev, "completed": True, "frames": 500, "e_work_cm": 3.5}]}],
              "selected_round": 1}
    s = distill_policy.write_table(report, {"first_frame_share": 1.0}, "t", "test", tmp_path, variant="A")
    assert s["completed_rounds"] == [1] and s["success_rounds"] == []
    assert (tmp_path / "t.md").read_text().startswith("# Distilling the executor into the paper's actor: c "
                                                       "(reference A, tracking rewards), seed 1")
    assert s["first_completion"] == {"round": 1, "samples": 2000, "wall_s": 120.0}
    text = (tmp_path / "t.md").read_text()
    assert text.splitlines()[2].startswith("SYNTHETIC") and "1/2 rounds' students completed" in text
    assert "0/2 also met the success criterion" in text
    report["rounds"] = report["rounds"][:1]
    s = distill_policy.write_table(report, {}, "t", "test", tmp_path)
    assert s["first_completion"] is None and "No round completed the clip." in (tmp_path / "t.md").read_text()


def test_a_multi_clip_distillation_round_completes_only_when_every_clip_does(tmp_path):
    import distill_policy

    ev = {"completed": True, "success": False, "frames": 500, "of_frames": 500, "e_foot_cm": 0.1,
          "e_work_cm": None, "d_handmesh_cm": None, "mpjpe_b_mm": 20.0}
    a, b = {**ev, "clip": "a"}, {**ev, "clip": "b"}
    rnd = {"round": 0, "beta": 1.0, "dataset": 1000, "falls": 0, "mse": 0.01, "validation_mse": 0.02, "wall_s": 60.0,
           "student_evaluation": [a, {**b, "completed": False, "frames": 200}],
           "student_evaluation_delayed": [{**a, "frames": 120}, {**b, "frames": 90}],
           "student_evaluation_held": [a, {**a, "completed": False}, {**b, "completed": False}, b]}
    report = {"clips": ["a", "b"], "seed": 1, "synthetic": True, "settings": {},
              "teacher_evaluation": [a, b], "teacher_evaluation_delayed": [a, {**b, "completed": False}],
              "rounds": [rnd, {**rnd, "round": 1, "student_evaluation": [a, b]}]}
    s = distill_policy.write_table(report, {}, "t", "test", tmp_path)
    assert s["completed_rounds"] == [1] and s["clips"] == ["a", "b"]
    text = (tmp_path / "t.md").read_text()
    assert "1/2 rounds' students completed all 2 clips" in text and "a, b (reference C" in text
    assert "20 ms) late" in text and "b: completed no" in text
    df = pd.read_csv(tmp_path / "t.csv")
    assert list(df["clip"]) == ["a", "b", "a", "b"] and list(df["frames"]) == [500, 200, 500, 500]
    assert list(df["frames_20ms_late"]) == [120, 90, 120, 90]
    assert list(df["held_completed"]) == ["1/2", "1/2", "1/2", "1/2"]   # per clip, of its own held episodes


def test_finetune_study_trains_from_a_distilled_student_and_resumes(nailgun_refined, nailgun_clip, tmp_path, capsys):
    """A tiny distilled student, then two PPO iterations evaluated after each: rows at
    iterations 0, 1, 2 with the PPO samples counted; inside the critic warm-up the actor and
    so its deterministic evaluation stay the student's; a rerun adds nothing."""
    import finetune_policy

    from roofopt_rl.learn import learning
    from roofopt_rl.learn.distill import DistillSettings, distill

    out_dir = nailgun_clip[3]
    config = {"motions": [{"motion": str(out_dir / "nailgun_C.npz"), "spec": str(out_dir / "nailgun_C.taskspec.npz")}],
              "condition": "C", "env": {"nthread": 1, "episode_s": 1.0}}
    settings = DistillSettings(num_envs=2, rounds=1, steps_per_round=12, updates_per_round=20, batch_size=16)
    distill(config, learning.SMOKE, 3, tmp_path / "student", settings)
    args = ["--from-run", str(tmp_path / "student"), "--iterations", "2", "--every", "1", "--env", '{"first_frame_share": 0.5}',
            "--evaluate-held", "2", "--runs", str(tmp_path / "runs"), "--out", str(tmp_path), "--json"]
    assert finetune_policy.main(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    df = pd.read_csv(tmp_path / "finetune_nailgun_D_seed3.csv")
    assert list(df.columns) == finetune_policy.COLUMNS
    assert list(df["iteration"]) == [0, 1, 2]
    assert list(df["ppo_samples"]) == [0, learning.SMOKE.steps_per_iteration, 2 * learning.SMOKE.steps_per_iteration]
    assert df["frames"].nunique() == 1                       # the critic warms up alone
    assert all(h in ("0/2", "1/2", "2/2") for h in df["held_completed"])    # from held starts
    assert df["held_completed"].nunique() == 1                             # the same draws each time
    assert summary["ppo_samples"] == 2 * learning.SMOKE.steps_per_iteration
    md = (tmp_path / "finetune_nailgun_D_seed3.md").read_text()
    assert "SYNTHETIC" in md.splitlines()[2] and "KL weight 1" in md
    run = tmp_path / "runs" / "finetune_nailgun_D_seed3"
    assert (learning.latest_checkpoint(run) / learning.ANCHOR_FILE).exists()
    record = json.loads((run / "finetune.json").read_text())
    assert record["env"] == {"nthread": 1, "episode_s": 1.0, "first_frame_share": 0.5}   # laid over the student's
    assert json.loads((run / "config.json").read_text())["env"]["first_frame_share"] == 0.5
    model, _ = learning.load(run)
    assert np.allclose(model.policy.log_std.exp().detach().numpy(), finetune_policy.DEFAULT_STD)   # not the student's
    assert "action std 0.02." in md
    lc = record["latency_check"]
    assert lc["iteration"] == 2 and lc["delay_steps"] == 1 and 0 < lc["frames"] <= lc["of_frames"]
    assert "- Latency check: with every action applied one policy step (20 ms) late, the policy of iteration 2" in md
    assert finetune_policy.main(args) == 0
    assert len(pd.read_csv(tmp_path / "finetune_nailgun_D_seed3.csv")) == 3
    with pytest.raises(SystemExit):
        finetune_policy.main(["--from-run", str(tmp_path / "runs")])
    with pytest.raises(SystemExit):                        # a name, not a path out of --runs
        finetune_policy.main(["--from-run", str(tmp_path / "student"), "--name", "../elsewhere"])


def _finetune_record(runs: Path, cond: str, seed: int, last_it: int, e_work: float, task: str = "nailgun"):
    """A finished fine-tuning job's record as finetune_policy writes it (its final row only)."""
    import nailgun_ablation_distilled as nad

    d = nad.finetune_dir(runs, cond, seed, task)
    d.mkdir(parents=True)
    row = {"iteration": last_it, "ppo_samples": 1536 * last_it, "wall_s": 300.0, "learning_rate": 1e-5,
           "frames": 570, "of_frames": 571, "completed": True, "success": e_work <= 3.0, "e_foot_cm": 0.07,
           "e_work_cm": e_work, "d_handmesh_cm": 12.0, "mpjpe_b_mm": 20.0}
    (d / "finetune.json").write_text(json.dumps({"condition": nad.rewards_of(cond), "teacher_samples": 1000,
                                                 "distill_wall_s": 800.0, "synthetic": True, "rows": [row],
                                                 **({"std": 0.02} if seed == 42 else {}),
                                                 "latency_check": {"iteration": last_it, "delay_steps": 1, "frames": 160,
                                                                   "of_frames": 571, "completed": False,
                                                                   "success": False}}))


def test_distilled_cross_task_table_keeps_tasks_apart(tmp_path):
    import cross_task_distilled as ctd

    _finetune_record(tmp_path, "D", 42, 200, 0.8, "hammering")
    _finetune_record(tmp_path, "C", 42, 200, 3.4, "hammering")
    _finetune_record(tmp_path, "D", 42, 200, 2.0, "nailgun")         # another table's job
    assert ctd.main(["--tasks", "hammering", "pushing", "--seeds", "42", "--runs", str(tmp_path),
                     "--out", str(tmp_path), "--json"]) == 0
    df = pd.read_csv(tmp_path / "cross_task_distilled_cpu.csv")
    assert list(df.columns) == ctd.COLUMNS
    assert sorted(zip(df["task"], df["condition"], df["success"])) == [("hammering", "C", False),
                                                                        ("hammering", "D", True)]
    md = (tmp_path / "cross_task_distilled_cpu.md").read_text()
    assert md.splitlines()[2].startswith("SYNTHETIC") and "hammering D: 1/1 seeds complete with success" in md
    assert ("Not run: hammering D seed 123, hammering D seed 456, hammering C seed 123, hammering C seed 456, "
            "pushing D seed 42, pushing D seed 123, pushing D seed 456, pushing C seed 42," in md)
    assert "hammering D 3/3 (E_work 0.256 cm)" in md                  # the paper's, from paper_numbers.json


def test_distilled_ablation_tabulates_finished_jobs_and_names_the_rest(tmp_path):
    import nailgun_ablation_distilled as nad

    _finetune_record(tmp_path, "D", 42, 200, 2.4)
    _finetune_record(tmp_path, "D", 123, 200, 3.2)
    _finetune_record(tmp_path, "C", 42, 100, 2.0)        # unfinished at 200 iterations: not a row
    rows = nad.rows_of(tmp_path, ["D", "C"], [42, 123], 200)
    assert [(r["condition"], r["seed"], r["success"]) for r in rows] == [("D", 42, True), ("D", 123, False)]
    assert rows[0]["wall_s"] == 1100.0 and rows[0]["reference"] == "C" and rows[0]["rewards"] == "D"
    s = nad.write_table(rows, ["D", "C"], [42, 123], tmp_path)
    assert s["conditions"]["D"] == {"jobs": 2, "completed": 2, "success": 1}
    # the rest of the table's grid, the paper's seeds included though this run asked for two
    assert s["missing"] == ["C seed 42", "C seed 123", "C seed 456", "D seed 456",
                            "A (every seed)", "M (every seed)", "B (every seed)"]
    md = (tmp_path / "nailgun_ablation_distilled_cpu.md").read_text()
    assert md.splitlines()[2].startswith("SYNTHETIC") and "D: 1/2 seeds complete with success" in md
    assert "Not run: C seed 42, C seed 123, C seed 456, D seed 456, A (every seed)" in md
    assert "exploring with action std 0.02 / the student's)" in md
    df = pd.read_csv(tmp_path / "nailgun_ablation_distilled_cpu.csv")
    assert list(df.columns) == nad.COLUMNS and list(df["frames_20ms_late"]) == [160, 160]
    assert nad.variant_of("D") == "C" and nad.variant_of("B") == "B" and nad.rewards_of("A") == "C"


def test_a_distilled_table_keeps_the_rows_whose_runs_are_elsewhere(tmp_path):
    """Re-tabulating with some jobs' runs absent keeps those jobs' committed rows (and says
    so); a job whose run is here replaces its old row."""
    import nailgun_ablation_distilled as nad

    first, again = tmp_path / "first", tmp_path / "again"
    _finetune_record(first, "D", 42, 200, 2.4)
    _finetune_record(first, "D", 123, 200, 3.2)
    nad.write_table(nad.rows_of(first, ["D"], [42, 123], 200), ["D"], [42, 123], tmp_path)
    _finetune_record(again, "D", 123, 200, 1.5)
    _finetune_record(again, "A", 42, 200, 9.0)
    s = nad.write_table(nad.rows_of(again, ["D", "A"], [42, 123], 200), ["D", "A"], [42, 123], tmp_path)
    df = pd.read_csv(tmp_path / "nailgun_ablation_distilled_cpu.csv")
    assert list(zip(df["condition"], df["seed"], df["e_work_cm"])) == [("A", 42, 9.0), ("D", 42, 2.4), ("D", 123, 1.5)]
    assert s["conditions"]["D"] == {"jobs": 2, "completed": 2, "success": 2} and s["missing"][0] == "A seed 123"
    md = (tmp_path / "nailgun_ablation_distilled_cpu.md").read_text()
    assert "Kept as tabulated before (their runs are not on the machine that made this table): D seed 42." in md
    assert md.splitlines()[2].startswith("SYNTHETIC")


def test_policy_robustness_refuses_what_is_not_a_run(tmp_path):
    import policy_robustness

    with pytest.raises(SystemExit, match="not a run folder"):
        policy_robustness.main(["--run", str(tmp_path)])
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(SystemExit, match="noise levels"):
        policy_robustness.main(["--run", str(tmp_path), "--noise", "-0.1"])
    with pytest.raises(SystemExit, match="hold-tilt"):
        policy_robustness.main(["--run", str(tmp_path), "--hold-tilt", "tilted"])
    with pytest.raises(SystemExit, match="hold-tilt"):
        policy_robustness.main(["--run", str(tmp_path), "--hold-tilt", "-0.03"])


def test_execution_table_keeps_other_variants_rows_with_their_provenance(tmp_path):
    import execution

    old = pd.DataFrame([{"clip": c, "variant": v, "completed": True, "e_work_cm": np.nan if c == "b" else 1.0}
                        for c in ("a", "b") for v in ("C", "E")])
    old.to_csv(tmp_path / "execution_library.csv", index=False)
    (tmp_path / "execution_library.md").write_text("# t\n\n- Machine: vm (2 cores), commit abc123, then\n")
    kept, note = execution.kept_rows(tmp_path, "execution_library", ["E"])
    assert [(r["clip"], r["variant"]) for r in kept] == [("a", "C"), ("b", "C")]
    assert kept[1]["e_work_cm"] is None                          # empty cells stay empty, not NaN
    assert note == ["Rows of C: kept as tabulated before, not rerun for this table "
                    "(there: Machine: vm (2 cores), commit abc123, then)"]
    new = [{"clip": "b", "variant": "E"}, {"clip": "a", "variant": "E"}, {"clip": "z", "variant": "E"}]
    merged = execution._merged(kept, new, "clip")
    assert [(r["clip"], r["variant"]) for r in merged] == [("a", "C"), ("a", "E"), ("b", "C"), ("b", "E"), ("z", "E")]
    # a table that had kept those rows itself passes their provenance on, not its own machine line
    (tmp_path / "execution_library.md").write_text("# t\n\n- Machine: vm, commit new1, now\n- " + note[0] + "\n")
    assert execution.kept_rows(tmp_path, "execution_library", ["E"])[1] == note
    assert execution.kept_rows(tmp_path, "execution_library", ["C", "E"]) == ([], [])
    assert execution.kept_rows(tmp_path, "execution_tasks", ["E"]) == ([], [])      # no table there
    with pytest.raises(SystemExit, match="robustness"):
        execution.main(["robustness", "--keep-other-variants", "--out", str(tmp_path)])
