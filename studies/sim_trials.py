"""Table 6 rehearsed on the MuJoCo sim bridge: the physical protocol, run logs, the table.

The paper's Table 6 comes from trials on a real G1 (hoisted, on the lab platform). This
script runs the same chain in simulation so that every link before the robot is
exercised with a trained policy: export the run's actor to ONNX (or take an exported one), start the sim bridge
(DDS over loopback, hoisted like the physical tests) at each reference's first pose, and
drive the hardware runner (roofopt_rl.deploy.runner.PolicyRunner, the default safety layer; the
bridge in its own process, as the robot is its own computer)
through the operator's sequence (interpolate to the start pose -> HOLD -> start the
policy -> stop when the reference ends); one run log per trial; then the table by
``studies/physical_table.py`` from those logs. Its numbers are SIMULATED on SYNTHETIC
references: a rehearsal of the protocol, never evidence for the paper's physical figures.

Motions (the paper's four, mapped to the synthetic clips): uphill walking -> the library
uphill clip at 17 deg, nailgun / hammering -> the task clips, bending -> the library
stooping clip at 17 deg; all refined (C).

Usage: python studies/sim_trials.py --run POLICY | MOTION=POLICY ... [--motions nailgun ...] [--trials N]
       [--hoist on|off|until-start] [--hold-s S] [--start reference|default] [--collision full|training]
       [--physics nominal|perturbed]
       [--clock real|lockstep] [--out paper_tables] [--json]
(POLICY: a training run folder or an exported .onnx; the paper's trial counts by default: uphill 1,
the others 5.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import grid  # noqa: E402
import numpy as np  # noqa: E402

# paper motion -> (its synthetic clip: a task or a library clip name, trials in the paper)
MOTIONS = {
    "uphill_walking": ("uphill_17deg_rep1", 1),
    "nailgun": ("nailgun", 5),
    "hammering": ("hammering", 5),
    "bending": ("stooping_17deg_rep1", 5),
}
HOIST_MODES = ("on", "off", "until-start")
PHYSICS = ("nominal", "perturbed")
HOIST_NOTE = {"on": "hoisted", "off": "free-standing",
              "until-start": "hoisted until the policy starts, free-standing under the policy"}
SETTLE_TICKS = 3          # state flowing before the operator asks for the default pose
COMPLETED = "reference completed"   # how a trial whose policy ran to the reference's end ends
STOP_TICKS = 10           # HOLD after the policy is stopped, logged


def motion_clip(motion: str, runs: Path):
    from clips import clip_named

    return clip_named(MOTIONS[motion][0], runs)


def release_hoist_on(bridge, release, stop):
    """Unhook ``bridge``'s hoist once ``release`` is set (unless ``stop`` is set first); the
    waiting thread, started."""
    import threading

    def slacken():
        release.wait()
        if not stop.is_set():
            bridge.core.set_hoist(False)

    thread = threading.Thread(target=slacken, daemon=True)
    thread.start()
    return thread


def bridge_physics(collision: str, physics: str):
    """The bridge's SimPhysics: ``physics`` "nominal" or "perturbed", with ``collision``'s geometry."""
    from roofopt_rl.deploy.sim_bridge import SimPhysics

    base = SimPhysics.perturbed() if physics == "perturbed" else SimPhysics()
    return dataclasses.replace(base, collision=collision)


def physics_note(physics: str) -> str:
    """The bridge physics a table ran under, in words, read from the SimPhysics it used."""
    p = bridge_physics("training", physics)
    return (f"{physics} physics (friction {p.friction:g}, joint friction {p.joint_friction_nm:g} N m, command delay "
            f"{p.command_delay_ms} ms, noise std q {p.q_noise_std_rad:g} rad / dq {p.dq_noise_std_rads:g} rad/s / "
            f"gyro {p.gyro_noise_std_rads:g} rad/s, mass scale {p.mass_scale}"
            + ("; drawn per trial)" if physics == "perturbed" else ")"))


def serve_bridge(roof_spec: dict, pose: tuple, hoist: str, seed: int, ready, stop, release,
                 collision: str = "full", physics: str = "nominal") -> None:
    """The sim bridge in its own process (as on the lab's machine the robot is its own
    computer), placed at ``pose`` = (p_W, quat_W, joints), real time until ``stop`` is set.
    ``hoist``: "on" held by the hoist throughout, "off" free-standing, "until-start" held
    until ``release`` is set (the operator slackens the rope as the policy starts).
    ``collision``: the bridge's contact geometry, "full" (Unitree's meshes) or "training"."""
    from roofopt.geometry import Roof
    from roofopt_rl.deploy.sim_bridge import SimBridge

    bridge = SimBridge(Roof.from_spec(roof_spec), physics=bridge_physics(collision, physics), hoist=hoist != "off",
                       seed=seed)
    bridge.set_base_pose(*pose)
    if hoist == "until-start":
        release_hoist_on(bridge, release, stop)
    bridge.start()
    ready.set()
    try:
        stop.wait()
    finally:
        release.set()
        bridge.close()


class _LockstepBridge:
    """The sim bridge's core stepped by the runner's own clock (:class:`LockstepIO`), in this
    process: the same robot, physics and hoist as :func:`serve_bridge`'s, with no DDS and no
    wall clock, so a loaded machine cannot make the policy late."""

    def __init__(self, roof_spec: dict, pose: tuple, hoist: str, seed: int, collision: str, physics: str):
        from roofopt.geometry import Roof
        from roofopt_rl.deploy.sim_bridge import BridgeCore, LockstepIO

        self.core = BridgeCore(Roof.from_spec(roof_spec), physics=bridge_physics(collision, physics),
                               hoist=hoist != "off", seed=seed)
        self.core.set_base_pose(*pose)
        self.io = LockstepIO(self.core)
        self.hoist = hoist

    def release(self) -> None:
        if self.hoist == "until-start":
            self.core.set_hoist(False)

    def runner_clock(self) -> dict:
        return {"clock": self.io.clock, "sleep": self.io.sleep}

    def close(self) -> None:
        pass


class _ServedBridge:
    """The sim bridge in its own process (:func:`serve_bridge`), real time, DDS over loopback."""

    def __init__(self, roof_spec: dict, pose: tuple, hoist: str, seed: int, collision: str, physics: str):
        import multiprocessing as mp

        from roofopt_rl.deploy.runner import DdsIO

        ctx = mp.get_context("spawn")
        ready, self._stop, self._release = ctx.Event(), ctx.Event(), ctx.Event()
        self._proc = ctx.Process(target=serve_bridge,
                                 args=(roof_spec, pose, hoist, seed, ready, self._stop, self._release, collision, physics),
                                 daemon=True)
        self._proc.start()
        if not ready.wait(60.0):
            self._proc.terminate()
            raise RuntimeError("the sim bridge process did not start within 60 s")
        self.io = DdsIO(1)
        try:
            self.io.wait_for_state(3.0)
        except BaseException:
            self.close()
            raise

    def release(self) -> None:
        self._release.set()

    def runner_clock(self) -> dict:
        return {}

    def close(self) -> None:
        self.io.close()
        self._stop.set()
        self._proc.join(10.0)
        if self._proc.is_alive():
            self._proc.terminate()


CLOCKS = {"real": _ServedBridge, "lockstep": _LockstepBridge}


def run_trial(actor, deploy, ref, log_path: Path, meta: dict, seed: int, hoist: str = "on",
              start: str = "reference", collision: str = "full", clock: str = "real", hold_s: float = 0.0,
              interpolation_s: float | None = None, physics: str = "nominal") -> dict:
    """One trial on a fresh sim bridge; returns how it ended. The operator:
    interpolate after SETTLE_TICKS (to the reference's first pose with ``start="reference"``,
    where the tracking policy was trained to begin; to the robot's default pose with
    ``"default"``), start the policy ``hold_s`` after HOLD is reached (releasing the hoist
    there with ``hoist="until-start"``), stop it when the reference ends. Unhoisted, HOLD's
    joint PD does not balance the robot: it tips within about 1 s on the roof, so the hold
    is for a hoisted robot to come to rest after the interpolation. ``clock="real"``: the bridge in
    its own process at real time over DDS, as the robot is its own computer; ``"lockstep"``:
    the bridge's core stepped by the runner's clock in this process (deterministic)."""
    if hoist not in HOIST_MODES:
        raise ValueError(f"hoist must be one of {HOIST_MODES}, got {hoist!r}")
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {tuple(CLOCKS)}, got {clock!r}")
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
    from roofopt.robot.contract import CONTROL_DT_S
    from roofopt_rl.deploy.runlog import RunLogWriter
    from roofopt_rl.deploy.runner import PolicyRunner
    from roofopt_rl.deploy.safety import Mode, SafetyConfig

    safety = SafetyConfig.for_g1()
    if interpolation_s is not None:
        safety = dataclasses.replace(safety, interpolation_s=float(interpolation_s))
    if start == "reference":
        safety = dataclasses.replace(safety, default_q_rad=np.asarray(ref.joint_pos[0], float))
    elif start != "default":
        raise ValueError(f"start must be 'reference' or 'default', got {start!r}")
    pose = (np.asarray(ref.root_pos[0]), np.asarray(ref.root_quat[0]), np.asarray(ref.joint_pos[0]))
    bridge = CLOCKS[clock](ref.roof_spec, pose, hoist, seed, collision, physics)
    script = {"ticks": 0, "started": False, "stopped_at": None, "end": None, "hold_at": None}
    hold_ticks = round(hold_s / CONTROL_DT_S)

    def operator(runner, report):
        script["ticks"] += 1
        mode = runner.monitor.mode
        if script["ticks"] == SETTLE_TICKS:
            runner.operator("interpolate")
        elif mode is Mode.HOLD and not script["started"]:
            if script["hold_at"] is None:
                script["hold_at"] = script["ticks"]
            if script["ticks"] - script["hold_at"] < hold_ticks:
                return
            script["started"] = runner.operator("start")
            if script["started"]:
                bridge.release()
        elif mode is Mode.POLICY and runner.k >= ref.num_frames - 1:
            runner.operator("stop")
            script["stopped_at"], script["end"] = script["ticks"], COMPLETED
        elif mode is Mode.DAMPING and script["end"] is None:      # latched: the trial is over
            why = next((tr.reason for tr in reversed(runner.monitor.transitions) if tr.target is mode), "")
            where = "" if script["started"] else " before the policy started"
            script["stopped_at"], script["end"] = script["ticks"], f"damping{where} ({why})"
        if script["stopped_at"] is not None and script["ticks"] >= script["stopped_at"] + STOP_TICKS:
            raise StopIteration

    seconds = safety.interpolation_s + hold_s + ref.num_frames / ref.fps + 3.0
    try:
        with RunLogWriter(log_path, {**meta, "clock": clock}) as log:
            runner = PolicyRunner(actor, ref, deploy, bridge.io, log, safety=safety, **bridge.runner_clock())
            try:
                runner.run(seconds, on_tick=operator)
            except StopIteration:
                pass
            finally:
                runner.shutdown(seconds=0.2)
            transitions = [f"{t.source.name}->{t.target.name}: {t.reason}" for t in runner.monitor.transitions]
    finally:
        bridge.close()
    if script["end"] is None:
        script["end"] = "policy never started" if not script["started"] else "time limit"
    return {"log": str(log_path), "end": script["end"], "transitions": transitions}


def policy_runs_of(items: list[str], motions) -> dict[str, str]:
    """motion -> run folder from ``--run``: one folder for every motion, or ``MOTION=RUN`` items
    naming one for each of ``motions``."""
    if len(items) == 1 and "=" not in items[0]:
        return {m: items[0] for m in motions}
    runs = {}
    for item in items:
        motion, sep, run = item.partition("=")
        if not sep or motion not in MOTIONS or not run:
            raise ValueError(f"--run: give one run folder, or MOTION=RUN items with MOTION in {list(MOTIONS)}; "
                             f"got {item!r}")
        runs[motion] = run
    missing = [m for m in motions if m not in runs]
    if missing:
        raise ValueError(f"--run names no policy for {missing}")
    return {m: runs[m] for m in motions}


def load_actor(policy: str | Path, export_to: Path):
    """The deployable actor of ``policy``: an exported ONNX file as it is (its metadata inside),
    or a training run folder's newest checkpoint, exported to ``export_to`` (an .onnx path)."""
    from roofopt_rl.deploy.onnx_actor import onnx_actor
    from roofopt_rl.learn.export import export_run

    policy = Path(policy)
    if policy.suffix == ".onnx":
        if not policy.is_file():
            raise FileNotFoundError(f"{policy}: no such exported policy")
        return onnx_actor(policy)
    if not policy.is_dir():
        raise FileNotFoundError(f"{policy}: neither a training run folder nor an exported .onnx policy")
    return onnx_actor(export_run(policy, export_to))


def main(argv=None) -> int:
    import physical_table

    from roofopt_rl.deploy.runner import DeployConfig
    from roofopt_rl.tasks.tracking.reference import reference_from_entry

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, nargs="+",
                    help="a policy for every motion, or MOTION=POLICY per motion; a policy is a training run "
                         "folder or an exported .onnx file (paper actions: the runner refuses residual ones)")
    ap.add_argument("--motions", nargs="+", default=list(MOTIONS), choices=list(MOTIONS))
    ap.add_argument("--trials", type=int, default=None, help="trials per motion (default: the paper's)")
    ap.add_argument("--hoist", default="on", choices=HOIST_MODES,
                    help="on: hoisted throughout (the paper's physical tests); off: free-standing from the "
                         "start; until-start: hoisted through interpolation and HOLD, released as the policy starts")
    ap.add_argument("--interpolation-s", type=float, default=None,
                    help="seconds the operator's interpolation to the start pose takes (default: the safety layer's)")
    ap.add_argument("--hold-s", type=float, default=0.0,
                    help="seconds in HOLD before the policy starts (the robot comes to rest after the interpolation)")
    ap.add_argument("--start", default="reference", choices=("reference", "default"),
                    help="the pose the operator interpolates to before starting the policy: the reference's "
                         "first frame (where the tracking policy begins in training) or the robot's default pose")
    ap.add_argument("--collision", default="full", choices=("full", "training"),
                    help="the bridge's contact geometry: Unitree's meshes with self-collision, or the training env's")
    ap.add_argument("--physics", default="nominal", choices=PHYSICS,
                    help="the bridge's physics: nominal, or perturbed (lower friction, joint friction, a 2 ms "
                         "command delay, sensor noise, masses; seeded per trial)")
    ap.add_argument("--clock", default="real", choices=tuple(CLOCKS),
                    help="real: the bridge in its own process at real time over DDS (as the robot); lockstep: "
                         "the bridge stepped by the runner's clock, in-process, deterministic on a loaded machine")
    ap.add_argument("--runs", default=str(grid.ROOT / "runs" / "studies"))
    ap.add_argument("--logs", default=None, help="where the run logs go (default <runs>/sim_trials)")
    ap.add_argument("--out", default=str(grid.ROOT / "paper_tables"))
    ap.add_argument("--stem", default="physical_sim_bridge")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        ap.error("--trials must be at least 1")
    if not args.hold_s >= 0:
        ap.error("--hold-s must be >= 0")
    if args.interpolation_s is not None and not args.interpolation_s > 0:
        ap.error("--interpolation-s must be > 0")
    t0 = time.time()
    runs, logs = Path(args.runs), Path(args.logs or Path(args.runs) / "sim_trials")
    logs.mkdir(parents=True, exist_ok=True)
    try:
        policy_runs = policy_runs_of(args.run, args.motions)
    except ValueError as e:
        ap.error(str(e))
    actors = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, run in enumerate(sorted(set(policy_runs.values()))):
            try:
                actors[run] = load_actor(run, Path(tmp) / f"actor{k}.onnx")
            except FileNotFoundError as e:
                ap.error(str(e))
    trials, groups = [], {}
    for motion in args.motions:
        run = policy_runs[motion]
        actor = actors[run]
        deploy = DeployConfig.from_metadata(actor.metadata)
        clip = motion_clip(motion, runs)
        ref = reference_from_entry(clip.entry())
        paths = []
        for k in range(args.trials or MOTIONS[motion][1]):
            path = logs / f"{motion}_trial{k}.log"
            path.unlink(missing_ok=True)
            meta = {"motion": motion, "reference": clip.name, "policy": run, "sim": True,
                    "source": "sim_bridge", "synthetic_reference": True, "hoisted": args.hoist == "on", "hoist": args.hoist,
                    "start_pose": args.start, "collision": args.collision, "physics": args.physics, "trial": k}
            trials.append({"motion": motion, "trial": k,
                           **run_trial(actor, deploy, ref, path, meta, seed=k, hoist=args.hoist,
                                        start=args.start, collision=args.collision, clock=args.clock,
                                        hold_s=args.hold_s, interpolation_s=args.interpolation_s,
                                        physics=args.physics)})
            paths.append(str(path))
        groups[motion] = paths
    done = {m: sum(t["end"] == COMPLETED for t in trials if t["motion"] == m) for m in groups}
    tries = {m: sum(t["motion"] == m for t in trials) for m in groups}
    notes = ["- Trials that completed their reference under the policy: "
             + ", ".join(f"{m} {done[m]}/{tries[m]}" for m in groups)
             + (" (none completed)." if not any(done.values()) else "."),
             f"- Rehearsal on the MuJoCo sim bridge (SIMULATED, SYNTHETIC references), not the real robot; "
             f"policies {', '.join(f'{m} {r}' for m, r in policy_runs.items())}, {HOIST_NOTE[args.hoist]}, "
             "interpolated to the "
             f"{'reference first' if args.start == 'reference' else 'default'} pose before the policy starts, "
             f"{args.collision} collision geometry on the bridge, {physics_note(args.physics)}; "
             f"{len(trials)} trials, wall-clock {time.time() - t0:.0f} s "
             f"(`python studies/sim_trials.py --run {' '.join(args.run)} --hoist {args.hoist} --start {args.start} "
             f"--collision {args.collision} --physics {args.physics} --clock {args.clock} --hold-s {args.hold_s:g}"
             + (f" --interpolation-s {args.interpolation_s:g}" if args.interpolation_s is not None else "") + "`).",
             "- How each trial ended: " + "; ".join(f"{t['motion']} {t['trial']}: {t['end']}" for t in trials) + ".",
             ("- The sim bridge runs in its own process, DDS over loopback, at real time on the same "
              f"{os.cpu_count()}-core machine as the runner" if args.clock == "real" else
              "- Lockstep: the sim bridge's core (the same robot, 1 kHz PD and physics) is stepped by the runner's "
              "own clock in its process, with no DDS and no wall clock, so no tick is late"
              + ("; with the nominal physics (no noise) a policy's trials from the same start repeat one another "
                 "exactly: they count as one run, not as independent trials" if args.physics == "nominal" else ""))
             + "; the safety layer is the robot's, unrelaxed."]
    md, df = physical_table.write_table(groups, Path(args.out), args.stem, notes)
    print(json.dumps({"table": str(md), "rows": df.to_dict("records"), "trials": trials}, default=float)
          if args.json else md.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
