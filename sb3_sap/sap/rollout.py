"""What SAP changes in SB3's rollout collection: how it acts during the warm-up, and the checks on what enters the buffer."""

from typing import Any, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_sap.sap.checks import check_finite
from sb3_sap.sap.particles import ActionParticles
from sb3_sap.sap.policies import ActionParticlePolicy


class ParticleRolloutMixin(OffPolicyAlgorithm):
    """
    For :class:`~sb3_sap.SAP`. Until ``warmup_steps``, SAP acts by a uniformly picked particle's Gaussian (the
    authors' warm-up) or by uniform actions (SB3's); from there on, by its softmax policy, also before
    ``learning_starts`` when the warm-up is shorter. Rewards and observations are checked to be finite before they
    are stored: a NaN in the buffer would surface much later, as a NaN Q deep inside the policy.
    """

    policy: ActionParticlePolicy
    particles: ActionParticles
    warmup_steps: int | None
    warmup_actions: str
    # Filled by LearnedEntCoefMixin when ent_coef_entropy="visited", None otherwise.
    _visited_entropies: list[th.Tensor] | None

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        warmup_steps = learning_starts if self.warmup_steps is None else self.warmup_steps
        if self.num_timesteps >= warmup_steps:
            # The softmax policy acts from here on, also before learning_starts when the warm-up is shorter. With
            # ent_coef_entropy="visited" it records its softmax's entropies here, and only here (not in predict()).
            self.policy.visited_entropies = self._visited_entropies
            try:
                return super()._sample_action(0, action_noise, n_envs)
            finally:
                self.policy.visited_entropies = None
        if self.warmup_actions == "uniform":
            # SB3's warm-up: uniform actions (and the action noise, if any) until warmup_steps.
            return super()._sample_action(warmup_steps, action_noise, n_envs)
        # Warm-up as in the authors' code: a uniformly picked particle's Gaussian, not a uniform action.
        # The particles are flat: the env gets actions of its own Box shape.
        action_shape = cast(tuple[int, ...], self.action_space.shape)
        scaled_action = self.particles.sample_random_particle(n_envs).cpu().numpy().reshape(n_envs, *action_shape)
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        check_finite("observation", self._last_obs, self.num_timesteps)
        return result

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        check_finite("reward", reward, self.num_timesteps)
        check_finite("observation", new_obs, self.num_timesteps)
        for info in infos:
            check_finite("terminal observation", info.get("terminal_observation"), self.num_timesteps)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
