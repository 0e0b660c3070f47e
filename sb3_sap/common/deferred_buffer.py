"""A replay buffer that a model loaded without an environment allocates only when it first needs it."""

import io
import pathlib
from typing import Any

from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer


class DeferredReplayBufferMixin(OffPolicyAlgorithm):
    """
    For an :class:`OffPolicyAlgorithm` subclass (list it first among the bases). SB3 allocates the whole
    replay buffer when a model is built, also when it is loaded without an env only to act (rl-zoo3's
    enjoy, a deployed controller): with ``buffer_size=1e6`` that is gigabytes for nothing. Such a model
    gets a one-slot placeholder, and the buffer of ``buffer_size`` at ``learn()``, ``save_replay_buffer()``
    or ``load_replay_buffer()``. A ``HerReplayBuffer`` cannot be built without the env whose rewards it
    recomputes, so its placeholder is a one-slot ``DictReplayBuffer``, and the real buffer waits for ``set_env()``.
    """

    _replay_buffer_deferred: bool = False

    def _setup_model(self) -> None:
        self._replay_buffer_deferred = self.env is None and self.replay_buffer is None
        buffer_size = self.buffer_size
        if self._replay_buffer_deferred:
            self.buffer_size = 1
            if self.replay_buffer_class is not None and issubclass(self.replay_buffer_class, HerReplayBuffer):
                assert isinstance(self.observation_space, spaces.Dict), "HerReplayBuffer stores Dict observations"
                self.replay_buffer = DictReplayBuffer(
                    1, self.observation_space, self.action_space, device=self.device, n_envs=self.n_envs
                )
        try:
            super()._setup_model()
        finally:
            self.buffer_size = buffer_size

    def _materialize_replay_buffer(self) -> None:
        """Replace the placeholder by a replay buffer of ``buffer_size``, built as SB3 builds it."""
        if not self._replay_buffer_deferred:
            return
        replay_buffer_kwargs = dict(self.replay_buffer_kwargs)
        assert self.replay_buffer_class is not None, "_setup_model() chooses the class before any buffer exists"
        if issubclass(self.replay_buffer_class, HerReplayBuffer):
            if self.env is None:
                raise ValueError(
                    "replay_buffer_class=HerReplayBuffer needs an environment to build its buffer: pass env to load() "
                    "or call set_env() first"
                )
            replay_buffer_kwargs["env"] = self.env
        self.replay_buffer = self.replay_buffer_class(
            self.buffer_size,
            self.observation_space,
            self.action_space,
            device=self.device,
            n_envs=self.n_envs,
            optimize_memory_usage=self.optimize_memory_usage,
            **replay_buffer_kwargs,
        )
        self._replay_buffer_deferred = False

    def _setup_learn(self, *args: Any, **kwargs: Any) -> tuple[int, BaseCallback]:
        self._materialize_replay_buffer()
        return super()._setup_learn(*args, **kwargs)

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        self._materialize_replay_buffer()
        super().save_replay_buffer(path)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        super().load_replay_buffer(path, truncate_last_traj)
        self._replay_buffer_deferred = False

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_replay_buffer_deferred"]
