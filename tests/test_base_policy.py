"""The base policy's committed state: a segment commits, the next continues from it."""

import json
import shutil
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "studies"))


def test_segments_continue_from_the_committed_state(tmp_path):
    import base_policy

    from roofopt_rl.learn.learning import MODEL_FILE, latest_checkpoint, read_state

    runs, committed = tmp_path / "runs", tmp_path / "committed"
    # one PPO iteration per segment, however loaded the machine (the minutes only cap it)
    kw = dict(num_envs=2, progress=False, eval_clips=1, runs=runs, committed=committed,
              names=["uphill_17deg_rep1"], iterations=1)
    first = base_policy.train(10.0, **kw)
    assert first["segment"] == 0 and not first["started_from_committed"] and first["steps"] > 0
    state = read_state(committed / "checkpoint")
    # Adam's moments are not committed: the committed model is smaller than the run's
    run_ck = latest_checkpoint(runs)
    assert (committed / "checkpoint" / MODEL_FILE).stat().st_size < 0.6 * (run_ck / MODEL_FILE).stat().st_size
    # a fresh run directory (another machine, a later session) continues from the committed state;
    # its clip cache is copied over, so that only the training state has to come from the commit
    elsewhere = tmp_path / "elsewhere"
    for cache in ("library_logs", "references"):
        shutil.copytree(runs / cache, elsewhere / cache)
    assert latest_checkpoint(elsewhere) is None
    second = base_policy.train(10.0, **{**kw, "runs": elsewhere})
    assert second["started_from_committed"] and second["segment"] == 1
    assert second["total_steps"] == state["num_timesteps"] + second["steps"]
    record = json.loads((committed / "record.json").read_text())
    assert [s["segment"] for s in record["segments"]] == [0, 1]
    assert record["held_out_clip"] == "uphill_17deg_rep3"
    assert {"criterion", "evaluation"} <= set(record["segments"][1])
    curve = pd.read_csv(committed / "curve.csv")
    assert curve["time/total_iterations"].is_monotonic_increasing
    assert read_state(committed / "checkpoint")["iterations"] == 2
    assert curve["time/total_iterations"].iloc[-1] == 2


def test_a_segment_that_logged_no_iteration_keeps_the_curve(tmp_path):
    """SB3 leaves an empty progress CSV when a run ends before its first log row."""
    import base_policy

    runs, committed = tmp_path / "runs", tmp_path / "committed"
    (runs / "logs").mkdir(parents=True)
    committed.mkdir()
    (runs / "logs" / "progress_0.csv").write_text("")
    base_policy._append_curve(runs, committed, wall0=0.0)
    assert pd.read_csv(committed / "curve.csv").empty           # written, with its header

    rows = pd.DataFrame({"time/total_iterations": [1, 2], "time/total_timesteps": [10, 20],
                         "time/wall_clock_s": [5.0, 9.0]})
    rows.to_csv(runs / "logs" / "progress_0.csv", index=False)
    base_policy._append_curve(runs, committed, wall0=0.0)
    (runs / "logs" / "progress_1.csv").write_text("")               # the next segment logged nothing
    base_policy._append_curve(runs, committed, wall0=9.0)
    curve = pd.read_csv(committed / "curve.csv")
    assert curve["time/total_iterations"].tolist() == [1, 2]
    assert curve["time/wall_clock_s"].tolist() == [5.0, 9.0]
