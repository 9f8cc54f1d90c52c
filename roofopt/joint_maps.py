"""Joint-name maps from common skeletons to the SMPL24 names roofopt uses.

A joint map is ``{source name: SMPL24 name}``. Named presets cover the skeletons people
have: ``smpl`` / ``smplx`` (SMPL, SMPL-H and SMPL-X body joints, lower case with
underscores) and ``mixamo`` / ``motionbuilder`` (Autodesk HumanIK / Mixamo names: Hips,
LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase, Spine, Spine1, Spine2, Neck, Head,
LeftShoulder, LeftArm, LeftForeArm, LeftHand, ...; a namespace prefix such as
``mixamorig:`` is ignored). Any other map is a JSON file holding one object.

Why these correspondences: SMPL's "collar" is the clavicle and its "shoulder" the
glenohumeral joint, so HumanIK's LeftShoulder (clavicle) is Left_Collar and LeftArm
(upper arm) is Left_Shoulder; HumanIK's foot joint is the ankle, its toe base the ball
of the foot (SMPL's "foot"); the three spine joints above the hips are SMPL's
Spine1..Spine3 (a HumanIK skeleton with more spine joints maps its first three).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping

from .motion import SMPL24_JOINTS

_SMPL = {name.lower(): name for name in SMPL24_JOINTS}

_HUMANIK = {
    "Hips": "Pelvis",
    "LeftUpLeg": "Left_Hip", "RightUpLeg": "Right_Hip",
    "LeftLeg": "Left_Knee", "RightLeg": "Right_Knee",
    "LeftFoot": "Left_Ankle", "RightFoot": "Right_Ankle",
    "LeftToeBase": "Left_Foot", "RightToeBase": "Right_Foot",
    "Spine": "Spine1", "Spine1": "Spine2", "Spine2": "Spine3",
    "Neck": "Neck", "Head": "Head",
    "LeftShoulder": "Left_Collar", "RightShoulder": "Right_Collar",
    "LeftArm": "Left_Shoulder", "RightArm": "Right_Shoulder",
    "LeftForeArm": "Left_Elbow", "RightForeArm": "Right_Elbow",
    "LeftHand": "Left_Wrist", "RightHand": "Right_Wrist",
    "LeftHandMiddle1": "Left_Hand", "RightHandMiddle1": "Right_Hand",
}

PRESETS: dict[str, dict[str, str]] = {
    "smpl": _SMPL, "smplx": _SMPL, "smplh": _SMPL,
    "mixamo": _HUMANIK, "motionbuilder": _HUMANIK, "humanik": _HUMANIK,
}


def strip_namespace(name: str) -> str:
    """``mixamorig:LeftArm`` / ``mixamorig_LeftArm`` / ``Character1_LeftArm`` -> ``LeftArm``
    when the stem is a HumanIK name; otherwise the name unchanged."""
    for sep in (":", "|"):
        if sep in name:
            name = name.rsplit(sep, 1)[1]
    if name not in _HUMANIK and "_" in name:
        stem = name.split("_", 1)[1]
        if stem in _HUMANIK:
            return stem
    return name


def load_joint_map(spec) -> dict[str, str] | None:
    """A joint map from a preset name, a JSON file path, or a mapping (returned as a dict)."""
    if spec is None:
        return None
    if isinstance(spec, Mapping):
        return {str(k): str(v) for k, v in spec.items()}
    key = str(spec).lower()
    if key in PRESETS:
        return dict(PRESETS[key])
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"--joint-map {spec!r}: neither a preset ({', '.join(sorted(PRESETS))}) "
                         "nor a JSON file")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
        raise ValueError(f"{path}: a joint map is one JSON object {{source name: SMPL24 name}}")
    return {str(k): v for k, v in data.items()}


def map_source_names(src_names, joint_map: Mapping[str, str] | None) -> list[str]:
    """The source names as the map sees them: namespaces stripped where that makes a name
    the map knows (so a preset matches ``mixamorig:LeftArm``)."""
    if not joint_map:
        return list(src_names)
    return [s if s in joint_map else (strip_namespace(s) if strip_namespace(s) in joint_map else s)
            for s in src_names]
