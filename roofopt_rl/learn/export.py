"""ONNX export of a trained actor, with the observation normalizer folded in (torch side).

The exported graph maps the **raw actor observation** ``obs[..., :actor_obs_dim]`` (before
any normalization; input ``"obs"``, shape (batch, actor_obs_dim), float32) to the
**deterministic action** (the Gaussian mean, before the env's clipping / scaling; output
``"actions"``, shape (batch, 29)). Folded normalizer: ``clip((obs - mean) / sqrt(var + eps),
-clip_obs, clip_obs)`` with VecNormalize's running statistics of the actor slice.

Metadata (``metadata_props``, all strings): the caller's dict must give ``joint_names``
(SDK order), ``action_scale``, ``default_joint_pos``, ``kp``, ``kd`` (29 each) and
``observation_layout`` (a string describing the actor observation's blocks);
``actor_obs_dim`` is taken from the policy (a given value must agree) and
``policy_rate_hz`` defaults to 50. Lists are written comma-separated (BeyondMimic /
mjlab's convention; floats with ``repr`` precision), other values with ``str`` (dicts as
JSON). Extra keys are kept. The schema and the reading side (ONNX Runtime, no torch) are
:mod:`roofopt_rl.deploy.onnx_actor`.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from torch import nn

from roofopt.atomic import atomic_path
from roofopt_rl.deploy.onnx_actor import REQUIRED_KEYS, VECTOR_KEYS, read_metadata  # noqa: F401 (the schema)

NUM_JOINTS = 29
DEFAULT_POLICY_RATE_HZ = 50.0


class NormalizedActor(nn.Module):
    """Raw actor observation -> action mean, normalizer included (float32, on the CPU)."""

    def __init__(self, policy, obs_mean: np.ndarray, obs_var: np.ndarray, epsilon: float, clip_obs: float):
        super().__init__()
        self.actor = copy.deepcopy(policy.mlp_extractor.policy_net).cpu().float()
        self.action_net = copy.deepcopy(policy.action_net).cpu().float()
        self.register_buffer("obs_mean", th.as_tensor(np.asarray(obs_mean, np.float64), dtype=th.float32))
        self.register_buffer("obs_std", th.as_tensor(np.sqrt(np.asarray(obs_var, np.float64) + epsilon),
                                                     dtype=th.float32))
        self.clip_obs = float(clip_obs)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        x = (obs - self.obs_mean) / self.obs_std
        if np.isfinite(self.clip_obs):
            x = th.clamp(x, -self.clip_obs, self.clip_obs)
        return self.action_net(self.actor(x))


def normalized_actor(model, vecnorm) -> NormalizedActor:
    """The folded torch module of an SB3 model with an :class:`AsymmetricActorCriticPolicy`."""
    policy = model.policy
    d = int(policy.actor_obs_dim)
    if vecnorm is not None and vecnorm.norm_obs:
        rms = vecnorm.obs_rms
        mean, var = np.asarray(rms.mean)[:d], np.asarray(rms.var)[:d]
        eps, clip = float(vecnorm.epsilon), float(vecnorm.clip_obs)
    else:  # no normalizer: identity (and no clipping)
        mean, var, eps, clip = np.zeros(d), np.ones(d), 0.0, float("inf")
    module = NormalizedActor(policy, mean, var, eps, clip)
    module.eval()
    return module


def _to_prop(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, Mapping):
        return json.dumps(value, default=str)
    if isinstance(value, (list, tuple, np.ndarray)):
        items = np.asarray(value).tolist() if isinstance(value, np.ndarray) else list(value)
        return ",".join(repr(float(v)) if isinstance(v, (float, np.floating)) else str(v) for v in items)
    if isinstance(value, (np.floating, float)):
        return repr(float(value))
    return str(value)


def build_metadata(metadata: Mapping[str, Any], actor_obs_dim: int, action_dim: int) -> dict[str, str]:
    missing = [k for k in REQUIRED_KEYS if k not in metadata]
    if missing:
        raise ValueError(f"export metadata lacks {missing} (required: {list(REQUIRED_KEYS)})")
    if len(metadata["joint_names"]) != action_dim:
        raise ValueError(f"{len(metadata['joint_names'])} joint names for a {action_dim}-D action")
    for k in VECTOR_KEYS:
        if np.asarray(metadata[k]).shape != (action_dim,):
            raise ValueError(f"metadata {k!r} must have {action_dim} entries, has shape {np.asarray(metadata[k]).shape}")
    if "actor_obs_dim" in metadata and int(metadata["actor_obs_dim"]) != actor_obs_dim:
        raise ValueError(f"metadata says actor_obs_dim {metadata['actor_obs_dim']}, the policy reads {actor_obs_dim}")
    props = {k: _to_prop(v) for k, v in metadata.items()}
    props["actor_obs_dim"] = str(actor_obs_dim)
    props["policy_rate_hz"] = _to_prop(float(metadata.get("policy_rate_hz", DEFAULT_POLICY_RATE_HZ)))
    props.setdefault("input", "obs: raw actor observation obs[:actor_obs_dim], before normalization (folded in)")
    props.setdefault("output", "actions: deterministic action (Gaussian mean), before the env's scaling: "
                               "target = default_joint_pos + action_scale * action")
    props.setdefault("producer", "roofopt_rl.learn.export")
    return props


def export_onnx(model, vecnorm, path: str | Path, metadata: Mapping[str, Any], opset: int | None = None) -> Path:
    """Write the folded actor of ``model`` (+ ``vecnorm`` statistics) to ``path`` with metadata."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = normalized_actor(model, vecnorm)
    d = int(model.policy.actor_obs_dim)
    action_dim = int(np.prod(model.action_space.shape))
    props = build_metadata(metadata, d, action_dim)
    example = th.zeros(2, d, dtype=th.float32)
    kwargs: dict[str, Any] = dict(input_names=["obs"], output_names=["actions"], dynamo=True,
                                  dynamic_shapes=({0: th.export.Dim("batch")},), external_data=False,
                                  verbose=False)
    if opset is not None:
        kwargs["opset_version"] = opset
    with th.no_grad():
        program = th.onnx.export(module, (example,), None, **kwargs)
    proto = program.model_proto
    del proto.metadata_props[:]
    for k, v in props.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = str(k), v
    onnx.checker.check_model(proto)
    with atomic_path(path, suffix=".onnx") as tmp:
        onnx.save_model(proto, str(tmp))
    return path


def export_run(run_dir: str | Path, out_path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
    """Export a training run's newest checkpoint. Metadata: the given dict, else the run's
    ``deploy_metadata.json`` (written by ``train`` when the env exposes ``deploy_metadata``)."""
    from roofopt_rl.learn.learning import load

    run_dir = Path(run_dir)
    if metadata is None:
        meta_file = run_dir / "deploy_metadata.json"
        if not meta_file.exists():
            raise FileNotFoundError(f"{meta_file} not found: pass the deployment metadata "
                                    f"(keys {list(REQUIRED_KEYS)}) explicitly")
        metadata = json.loads(meta_file.read_text())
    model, vecnorm = load(run_dir)
    return export_onnx(model, vecnorm, out_path, metadata)
