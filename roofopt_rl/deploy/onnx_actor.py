"""The exported actor on the robot side: ONNX Runtime, no torch.

An actor exported by :mod:`roofopt_rl.learn.export` maps the raw actor observation (input
``"obs"``, (batch, actor_obs_dim) float32, before normalization: the normalizer is folded
into the graph) to the deterministic action (output ``"actions"``, (batch, 29)). Its
``metadata_props`` (all strings) carry what the runner needs to turn actions into motor
targets: ``joint_names`` (SDK order), ``action_scale``, ``default_joint_pos``, ``kp``,
``kd`` (29 each), ``observation_layout``, ``actor_obs_dim``, ``policy_rate_hz``. Lists are
comma-separated (BeyondMimic / mjlab's convention). This module owns that schema: the
export writes it, :func:`parse_metadata` reads it back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

REQUIRED_KEYS = ("joint_names", "action_scale", "default_joint_pos", "kp", "kd", "observation_layout")
VECTOR_KEYS = ("action_scale", "default_joint_pos", "kp", "kd")

_PARSERS = {
    "joint_names": lambda s: s.split(","),
    "actor_obs_dim": int,
    "policy_rate_hz": float,
    **{k: (lambda s: np.array([float(x) for x in s.split(",")])) for k in VECTOR_KEYS},
}


def parse_metadata(raw: Mapping[str, str]) -> dict[str, Any]:
    """The known keys parsed (joint_names -> list, the four vectors -> arrays,
    actor_obs_dim -> int, policy_rate_hz -> float); other keys stay strings."""
    return {k: (_PARSERS[k](v) if k in _PARSERS else v) for k, v in raw.items()}


def read_metadata(path_or_proto, parse: bool = True) -> dict[str, Any]:
    """An exported model's metadata: raw strings, or parsed (:func:`parse_metadata`)."""
    import onnx

    proto = onnx.load(str(path_or_proto)) if isinstance(path_or_proto, (str, Path)) else path_or_proto
    raw = {p.key: p.value for p in proto.metadata_props}
    return parse_metadata(raw) if parse else raw


class OnnxActor:
    """Callable around an onnxruntime session: raw actor observation (D,) or (N, D) ->
    action (29,) or (N, 29). ``.metadata`` holds the parsed metadata."""

    def __init__(self, path: str | Path, providers: list[str] | None = None):
        import onnxruntime as ort

        self.path = Path(path)
        self.session = ort.InferenceSession(str(self.path), providers=providers or ["CPUExecutionProvider"])
        self.input_name = self.session.get_inputs()[0].name
        self.metadata = parse_metadata(self.session.get_modelmeta().custom_metadata_map)
        self.actor_obs_dim = int(self.metadata.get("actor_obs_dim", self.session.get_inputs()[0].shape[-1]))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        if obs.shape[-1] != self.actor_obs_dim:
            raise ValueError(f"expected the {self.actor_obs_dim}-D actor observation, got shape {obs.shape}")
        out = self.session.run(None, {self.input_name: obs[None] if single else obs})[0]
        return out[0] if single else out


def onnx_actor(path: str | Path) -> OnnxActor:
    """Load an exported actor with onnxruntime; returns a callable obs -> action."""
    return OnnxActor(path)
