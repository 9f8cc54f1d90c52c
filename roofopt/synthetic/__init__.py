"""SYNTHETIC human roofing demonstrations, written in the real PICO log format.

The paper's VR recordings (one 1.84 m demonstrator on a 9/17/25 deg platform)
are not public. This package generates stand-ins: a procedural 24-joint SMPL
skeleton of a 1.84 m human performs the paper's motions on the paper's roofs,
and the capture errors that the refinement exists to fix are injected on top.
Every file written says ``"synthetic": true`` in its header and annotation, with
the generator version and seed; the same seed gives byte-identical files.

Collections (paper, "Whole-body Human Motion Data Collection"):

- multi-slope library: 9 motion types x {9, 17, 25} deg x 3 repetitions = 81
  clips, 11.9-27 s (356-809 frames at 30 Hz): ``generate_library``.
- task-semantic collection: nailgun, hammering, pushing, bending, kneeling at
  17 deg with the paper's native frame counts (822, 971, 1184, 842, 944) at
  72 or 90 Hz: ``generate_task_collection``.

Frames and conventions (see ``roofopt.motion``):

- W: Z-up world of the roof (``roofopt.geometry.Roof``, lower edge at x = 0,
  rising along +x). The clean motion is built in W.
- C: the synthetic headset's capture frame (Z-up, as ``write_pico_log`` expects):
  W yawed by a random angle, origin at the headset's position at the first
  frame, so the floor sits near z = -1.73 m. The log is written in C; nothing in
  it says where the roof is, exactly as in a real recording.
- Joint world orientations: R_W of each joint is identity when the body stands
  in the rest pose facing +x (x forward, y left, z up, arms horizontal along
  +-y, palms down). Quaternions are wxyz.
- Time: seconds from the first frame; timestamps in the log are Unix ns.

Error model (all seeded per clip; magnitudes in ``ErrorModel``):

1. no metric registration: the body is in C (random yaw, headset origin);
2. a rigid tracking offset: the body solver's constant height bias 1-3 cm (random
   sign, body only: the devices do not share it) + a slow drift of body and devices,
   vertical 1-3 cm peak and horizontal 0.5-2.5 cm peak, so stance feet sit a few cm
   into or above the surface;
3. per-joint tracking jitter 3-8 mm (low-passed, tau 50 ms), 0.6 deg orientation
   jitter, and 1-3 short jumps of 1-3 cm on one limb;
4. hand heights that miss the task clearance: the demonstrated nailgun hand
   centre is ~11 cm above the roof (target 25), hammer strikes ~7 cm (target 12),
   pushing ~14 cm (target 18.5). This is in the demonstrated motion itself (the
   ground truth), so the annotation's target is what the refinement must impose;
5. native rate 72 or 90 Hz (PICO display rates) with sub-ms timestamp jitter.

Ground truth (``Demonstration.truth``): the registered, noise-free trajectory in
W from which the log was made, the C->W transform, the injected offsets, the
stance and knee-contact masks. Tests and benchmarks use it; a pipeline must not.
"""

from .catalog import (GENERATOR, GENERATOR_VERSION, LIBRARY_PITCHES_DEG, MOTION_TYPES, PAPER_TASK_FRAMES,
                      TARGET_CLEARANCE_M, TASK_PITCH_DEG, TASKS)
from .capture_errors import ERROR_MODEL, ErrorModel
from .demonstration import Demonstration, GroundTruth
from .generate import (generate_clip, generate_library, generate_task_clip, generate_task_collection,
                       library_clip_name, main, task_clip_name)
from .skeleton import (DEMONSTRATOR_HEIGHT_M, LEFT, RIGHT, Skeleton, arm_ik, bone_lengths, demonstrator_skeleton,
                       flat_foot_pose, forward_kinematics, leg_ik, sole_points_W, two_link_ik)

__all__ = [
    "GENERATOR", "GENERATOR_VERSION", "DEMONSTRATOR_HEIGHT_M", "MOTION_TYPES", "TASKS",
    "LIBRARY_PITCHES_DEG", "TASK_PITCH_DEG", "TARGET_CLEARANCE_M", "PAPER_TASK_FRAMES", "LEFT", "RIGHT",
    "Skeleton", "demonstrator_skeleton", "bone_lengths", "forward_kinematics", "two_link_ik", "leg_ik", "arm_ik",
    "flat_foot_pose", "sole_points_W", "ErrorModel", "ERROR_MODEL",
    "GroundTruth", "Demonstration", "generate_clip", "generate_task_clip",
    "generate_library", "generate_task_collection", "library_clip_name", "task_clip_name", "main",
]
