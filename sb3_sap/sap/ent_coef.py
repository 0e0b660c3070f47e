"""Learning alpha (``ent_coef="auto"``), beyond the paper: SAC's temperature rule on the particle softmax's entropy."""

import math
import warnings
from typing import Any

import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_sap.sap.critic import ParticleCritic
from sb3_sap.sap.particle_q import ParticleQEvaluator
from sb3_sap.sap.particles import ActionParticles
from sb3_sap.sap.policies import ActionParticlePolicy, softmax_entropy

# target_entropy="auto" aims the particle softmax at this fraction of its largest entropy, log N, so that
# it scales with N.
TARGET_ENTROPY_FRACTION = 0.5
# The range that a learned alpha is kept in. The entropy of the particle softmax cannot fall below log k when k
# particles give the same action, so a target below it is never reached and log alpha would fall at Adam's rate
# until alpha underflows and the soft target turns inf/NaN. Inside these bounds Q / alpha stays finite for any
# finite Q that float32 holds, and the policy at the lower bound is greedy to within float32's resolution.
ENT_COEF_BOUNDS = (1e-6, 1e6)
# alpha's loss needs the acting policy's mean entropy, a B x N evaluation of the online critic: on this many of
# the batch's states it costs a thirty-second of a 256-state batch, and estimates the same mean. SAP's default
# ent_coef_states.
ENTROPY_STATES = 8
# What a model saved before ent_coef_states existed measured the entropy on: it loads with this many states.
LEGACY_ENTROPY_STATES = 32


def spread_states(observations: PyTorchObs, n_states: int) -> PyTorchObs:
    """
    :return: ``n_states`` of a batch of observations, evenly spaced through it (each key's, for a dict): a batch
        may be ordered, as HER's is (real transitions first, relabelled ones after)
    """

    def spread(values: th.Tensor) -> th.Tensor:
        return values[:: max(1, values.shape[0] // n_states)][:n_states]

    if isinstance(observations, dict):
        return {key: spread(value) for key, value in observations.items()}
    return spread(observations)


class LearnedEntCoefMixin:
    """
    SAP's alpha, fixed or learned. With ``ent_coef="auto"``, log alpha is learned as SAC learns its temperature,
    from the entropy of the policy that acts, and kept inside ``ENT_COEF_BOUNDS``. The policy's ``ent_coef_tensor``
    is alpha's one home: it acts and saves with it, and log alpha is derived from it after a load.
    """

    policy: ActionParticlePolicy
    critic: ParticleCritic
    particles: ActionParticles
    logger: Logger
    lr_schedule: Schedule
    device: th.device
    n_particles: int
    target_entropy: float | str
    ent_coef_entropy: str
    target_precision_: str | None
    initial_ent_coef: float
    learn_ent_coef: bool

    def _setup_ent_coef(self) -> None:
        """For ``ent_coef="auto"``: log alpha, its optimizer, and the entropy it aims at."""
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef_optimizer: th.optim.Optimizer | None = None
        self._entropy_evaluator: ParticleQEvaluator | None = None
        self._visited_entropies: list[th.Tensor] | None = None
        if not self.learn_ent_coef:
            return
        max_entropy = math.log(self.n_particles)
        if self.target_entropy == "auto":
            self.target_entropy_value = TARGET_ENTROPY_FRACTION * max_entropy
        else:
            self.target_entropy_value = float(self.target_entropy)
            if not 0.0 <= self.target_entropy_value <= max_entropy:
                raise ValueError(
                    f"target_entropy must lie in [0, log(n_particles)] = [0, {max_entropy:.3f}], got {self.target_entropy!r}"
                )
        self.log_ent_coef = th.full((1,), math.log(self.initial_ent_coef), device=self.device).requires_grad_(True)
        self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.lr_schedule(1))
        self._ent_coef_bound_warned = False
        if self.ent_coef_entropy == "acting":
            # The acting policy's entropy, on the online critic: evaluated as fast as the target.
            self._entropy_evaluator = ParticleQEvaluator(self.critic, self.target_precision_ or "float32")
        elif self.ent_coef_entropy == "visited":
            # Filled by the policy while it acts in the rollouts, emptied by train().
            self._visited_entropies = []

    def _take_visited_entropy(self) -> th.Tensor | None:
        """
        :return: the mean entropy of the softmaxes that the policy acted from since the last call, on the states it
            visited (``ent_coef_entropy="visited"``), or None where it has not acted from its softmax since (warm-up)
        """
        if not self._visited_entropies:
            return None
        entropy = th.cat([entropies.reshape(-1) for entropies in self._visited_entropies]).mean()
        self._visited_entropies.clear()
        return entropy

    def _ent_coef_step(self, entropy: th.Tensor, at_bound: list[th.Tensor]) -> th.Tensor:
        """
        One step of SAC's temperature loss, ``log alpha * (H - target_entropy)``, with the softmax's exact entropy H:
        alpha rises while the entropy is below its target, and falls while it is above.

        :param entropy: the mean entropy that alpha tracks (``ent_coef_entropy``), a scalar without gradient
        :param at_bound: whether the bounds stopped alpha is appended to it (a tensor: reading it would wait)
        :return: the loss
        """
        assert self.log_ent_coef is not None and self.ent_coef_optimizer is not None, "only ent_coef='auto' learns alpha"
        # The loss is linear in log alpha: its gradient, H - target, is set without autograd.
        gap = entropy - self.target_entropy_value
        loss = (self.log_ent_coef.detach() * gap).sum()
        self.log_ent_coef.grad = gap.reshape(self.log_ent_coef.shape)
        self.ent_coef_optimizer.step()
        at_bound.append(self._apply_log_ent_coef())
        return loss

    @th.no_grad()
    def _apply_log_ent_coef(self) -> th.Tensor:
        """
        Clamp log alpha into ``ENT_COEF_BOUNDS`` and copy alpha into the policy, which acts and saves with it.

        :return: whether the clamp moved log alpha (a bool tensor: reading it would wait on the device)
        """
        assert self.log_ent_coef is not None, "only ent_coef='auto' learns log alpha"
        low, high = ENT_COEF_BOUNDS
        clamped = self.log_ent_coef.clamp(math.log(low), math.log(high))
        moved = clamped.ne(self.log_ent_coef).any()
        self.log_ent_coef.copy_(clamped)
        self.policy.log_ent_coef_tensor.copy_(clamped.squeeze(0))
        self.policy.ent_coef_tensor.copy_(clamped.exp().squeeze(0))
        return moved

    @th.no_grad()
    def policy_entropy(self, observations: PyTorchObs) -> th.Tensor:
        """
        The mean entropy of the policy that acts, ``softmax_i(Q(s, a_i) / alpha)`` with the online critic and a
        draw of the online particles, over all N of them, on the states ``s`` of a batch: what
        ``ent_coef="auto"`` drives towards ``target_entropy``, as SAC drives the entropy of its acting policy.

        Not the soft target's softmax (target critic, target particles, on s'), which comes free with the target:
        the constraint is on how the agent explores, the target's softmax lags behind the acting one by the
        Polyak averaging, and with ``target_subset=K`` it spans only K particles, whose entropy cannot reach
        ``0.5 log N`` when K < sqrt(N). The price: one more evaluation per gradient step, which ``train`` makes
        on ``ent_coef_states`` of the batch's states.

        :param observations: a batch of observations
        :return: the mean entropy, a scalar
        """
        assert self._entropy_evaluator is not None, "only ent_coef='auto' evaluates the acting policy on a batch"
        self._entropy_evaluator.sync()
        features = self.critic.extract_features(observations, self.critic.features_extractor)
        actions, _ = self.particles.sample()
        q_values = self._entropy_evaluator(features, actions).mean(dim=0)
        return softmax_entropy(q_values, self.policy.ent_coef_tensor).mean()

    def _record_ent_coef(
        self, entropies: list[th.Tensor], losses: list[th.Tensor], at_bound: list[th.Tensor], tracked: list[th.Tensor]
    ) -> None:
        """
        Log alpha, its loss, the acting entropy and how often the bounds held alpha; warn once when they did.

        :param entropies: the acting policy's entropies that were measured (``ent_coef_entropy="acting"``)
        :param losses: alpha's losses
        :param at_bound: whether the bounds stopped alpha, at each of its steps
        :param tracked: the entropies that alpha tracked
        """
        self.logger.record("train/ent_coef", self.policy.ent_coef_tensor.item())
        if losses:
            self.logger.record("train/ent_coef_loss", th.stack(losses).mean().item())
        if entropies:
            self.logger.record("train/policy_entropy", th.stack(entropies).mean().item())
        if not at_bound:
            return
        fraction = th.stack(at_bound).float().mean().item()
        # The fraction of this call's alpha steps that the bounds stopped: alpha stopped moving there, and why.
        self.logger.record("train/ent_coef_at_bound", fraction)
        if fraction > 0 and not self._ent_coef_bound_warned:
            self._ent_coef_bound_warned = True
            entropy = th.stack(tracked).mean().item()
            warnings.warn(
                f"ent_coef='auto': alpha reached the end of its range {ENT_COEF_BOUNDS} and stays there. The "
                f"policy's entropy ({entropy:.3f} nats) cannot reach target_entropy ({self.target_entropy_value:.3f}): "
                "this happens when several particles give the same action (d_min=0, resampling='none', or means "
                "stacked on a bound of a 1-D action space). train/ent_coef_at_bound shows how often",
                RuntimeWarning,
            )

    def _ent_coef_params(self, params: dict[str, Any]) -> dict[str, Any]:
        """
        :param params: parameters to load (``set_parameters``)
        :return: them with the state of alpha's optimizer where this model has one (kept where they lack it) and
            without it where this model has none
        """
        params = dict(params)
        if self.ent_coef_optimizer is None:
            params.pop("ent_coef_optimizer", None)
        elif "ent_coef_optimizer" not in params:
            params["ent_coef_optimizer"] = self.ent_coef_optimizer.state_dict()
        return params

    @th.no_grad()
    def _sync_ent_coef(self) -> None:
        """After new weights: a fixed alpha is put back in the policy; a learned one goes on from the policy's log alpha."""
        if self.log_ent_coef is None:
            self.policy.ent_coef_tensor.fill_(self.initial_ent_coef)
            self.policy.log_ent_coef_tensor.fill_(math.log(self.initial_ent_coef))
        else:
            self.log_ent_coef.copy_(self.policy.log_ent_coef_tensor.view_as(self.log_ent_coef))
            self._apply_log_ent_coef()
        if self._entropy_evaluator is not None:
            self._entropy_evaluator.sync()
