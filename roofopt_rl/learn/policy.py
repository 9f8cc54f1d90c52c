"""Asymmetric actor-critic policy for Stable-Baselines3 PPO.

The environment's observation is one flat vector ``[actor part | critic-only part]``
(``venv.get_attr("actor_obs_dim")[0]`` gives the actor part's length). SB3's
``ActorCriticPolicy`` feeds the same features to both networks; here the actor MLP
reads only ``obs[..., :actor_obs_dim]`` and the critic MLP the whole vector, which is
the asymmetric (privileged-critic) setup of rsl_rl / BeyondMimic.

Defaults follow the paper's rsl_rl settings: [512, 256, 128] ELU for both networks,
a state-independent Gaussian std initialised to 1.0 (``log_std_init = 0``). SB3's
orthogonal initialisation is kept (gain sqrt(2) hidden, 0.01 action head, 1 value
head); rsl_rl uses PyTorch's default init instead (a documented difference).

The features extractor is SB3's ``FlattenExtractor`` (identity on a 1-D ``Box``),
shared by both networks, so the split happens in :class:`AsymmetricMlpExtractor`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

DEFAULT_NET = (512, 256, 128)

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU, "leaky_relu": nn.LeakyReLU,
}


def _mlp(in_dim: int, hidden: Sequence[int], activation_fn: type[nn.Module]) -> nn.Sequential:
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, int(width)), activation_fn()]
        last = int(width)
    return nn.Sequential(*layers)


class AsymmetricMlpExtractor(nn.Module):
    """SB3 ``mlp_extractor`` with an actor MLP on the first ``actor_obs_dim`` features
    and a critic MLP on all of them (``latent_dim_pi`` / ``latent_dim_vf`` as SB3 expects)."""

    def __init__(self, feature_dim: int, actor_obs_dim: int, pi: Sequence[int], vf: Sequence[int],
                 activation_fn: type[nn.Module], device: th.device | str = "auto"):
        super().__init__()
        if not 0 < actor_obs_dim <= feature_dim:
            raise ValueError(f"actor_obs_dim {actor_obs_dim} must lie in 1..{feature_dim} (observation size)")
        self.actor_obs_dim = int(actor_obs_dim)
        self.policy_net = _mlp(self.actor_obs_dim, pi, activation_fn)
        self.value_net = _mlp(feature_dim, vf, activation_fn)
        self.latent_dim_pi = int(pi[-1]) if len(pi) else self.actor_obs_dim
        self.latent_dim_vf = int(vf[-1]) if len(vf) else feature_dim

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return self.policy_net(features[..., : self.actor_obs_dim])

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(features)


class AsymmetricActorCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose actor sees only ``obs[..., :actor_obs_dim]``.

    Extra keyword arguments: ``actor_obs_dim`` (required), ``net_arch`` as
    ``dict(pi=[...], vf=[...])`` or one list used for both (default [512, 256, 128]),
    ``activation_fn`` a module class or one of :data:`ACTIVATIONS`' names (default ELU),
    ``log_std_init`` (default 0.0, i.e. std 1.0). Everything else goes to SB3.
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, lr_schedule,
                 actor_obs_dim: int, net_arch: dict | Sequence[int] | None = None,
                 activation_fn: type[nn.Module] | str = nn.ELU, log_std_init: float = 0.0, **kwargs):
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"a flat Box observation space is expected, got {observation_space}")
        if kwargs.get("use_sde"):
            raise ValueError("state-dependent exploration is not supported: the std is state-independent")
        if net_arch is None:
            net_arch = dict(pi=list(DEFAULT_NET), vf=list(DEFAULT_NET))
        elif not isinstance(net_arch, dict):
            net_arch = dict(pi=list(net_arch), vf=list(net_arch))
        else:
            net_arch = dict(pi=list(net_arch.get("pi", DEFAULT_NET)), vf=list(net_arch.get("vf", DEFAULT_NET)))
        if isinstance(activation_fn, str):
            activation_fn = ACTIVATIONS[activation_fn.lower()]
        self.actor_obs_dim = int(actor_obs_dim)
        kwargs.pop("share_features_extractor", None)  # the identity extractor is shared by construction
        super().__init__(observation_space, action_space, lr_schedule, net_arch=net_arch,
                         activation_fn=activation_fn, log_std_init=log_std_init,
                         share_features_extractor=True, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = AsymmetricMlpExtractor(
            self.features_dim, self.actor_obs_dim, self.net_arch["pi"], self.net_arch["vf"],
            self.activation_fn, self.device)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data["actor_obs_dim"] = self.actor_obs_dim
        return data

    # ---- helpers used by export and tests
    def actor_mean(self, normalized_actor_obs: th.Tensor) -> th.Tensor:
        """Deterministic action (the Gaussian mean) from the *normalized* actor part only."""
        return self.action_net(self.mlp_extractor.policy_net(normalized_actor_obs))

    def critic_value(self, normalized_obs: th.Tensor) -> th.Tensor:
        """State value from the full normalized observation."""
        return self.value_net(self.mlp_extractor.forward_critic(self.extract_features(normalized_obs)))
