"""A replay buffer that a model loaded without an environment allocates only when it first needs it."""

import io
import pathlib

from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer


class DeferredReplayBufferMixin(OffPolicyAlgorithm):
    """
    For an :class:`OffPolicyAlgorithm` subclass (list it first among the bases). SB3 allocates the whole
    replay buffer when a model is built, also when it is loaded without an env only to act (rl-zoo3's
    enjoy, a deployed controller): with ``buffer_size=1e6`` that is gigabytes for nothing. Such a model
    builds the buffer of ``buffer_size`` at the first use of ``replay_buffer`` (``learn()``, ``save_replay_buffer()``,
    a caller adding transitions), so that whatever reaches the buffer is kept. A ``HerReplayBuffer`` cannot be built
    without the env whose rewards it recomputes: until ``set_env()`` its first use raises a ``ValueError``.
    """

    _replay_buffer_deferred: bool = False

    @property
    def replay_buffer(self) -> ReplayBuffer | None:
        """The replay buffer; a model loaded without an env builds it here, at the first use."""
        if self._replay_buffer_deferred:
            self._materialize_replay_buffer()
        return self.__dict__.get("_replay_buffer")

    @replay_buffer.setter
    def replay_buffer(self, replay_buffer: ReplayBuffer | None) -> None:
        self.__dict__["_replay_buffer"] = replay_buffer

    def _setup_model(self) -> None:
        deferred = self.env is None and self.replay_buffer is None
        buffer_size = self.buffer_size
        if deferred:
            # SB3 builds a buffer here; a one-slot one, never handed out, stands in until the first use.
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
        self._replay_buffer_deferred = deferred

    def _materialize_replay_buffer(self) -> None:
        """Replace the stand-in by a replay buffer of ``buffer_size``, built as SB3 builds it."""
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

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        # The loaded buffer takes the stand-in's place: nothing is built first.
        self._replay_buffer_deferred = False
        super().load_replay_buffer(path, truncate_last_traj)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_replay_buffer", "_replay_buffer_deferred"]
