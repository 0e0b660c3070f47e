"""Export a trained SAP policy for an embedded controller: ONNX and TorchScript graphs with the particles baked in.

The graph maps a batch of observations to what ``model.predict(obs, deterministic=True)`` returns, refinement
included, without SB3, gymnasium or this package at run time.
"""

import copy
from pathlib import Path
from typing import cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.vec_env import VecTransposeImage, is_vecenv_wrapped
from torch import nn

from sb3_sap.sap.policies import ActionParticlePolicy
from sb3_sap.sap.refinement import refine_actions
from sb3_sap.sap.sap import SAP


class DeterministicParticleActor(nn.Module):
    """
    A frozen, self-contained copy of SAP's deterministic policy. A refining policy (``refine_steps``) needs a ReLU
    critic, for its hand-made gradient.

    :param policy: the policy to freeze (``model.policy``)
    :param channels_last: take images as ``(B, H, W, C)``, the layout of an environment whose images SB3 transposes
        (``VecTransposeImage``), instead of the policy's own ``(B, C, H, W)``
    """

    def __init__(self, policy: ActionParticlePolicy, channels_last: bool = False) -> None:
        super().__init__()
        if not isinstance(policy.observation_space, spaces.Box):
            raise ValueError(f"export needs a Box observation space, got observation_space={policy.observation_space}")
        # The critic that deterministic acting goes by (``deterministic_critic``).
        critic = copy.deepcopy(policy.acting_critic(deterministic=True)[0]).cpu().eval()
        if policy.refine_steps > 0 and not critic.relu_heads:
            # Refinement needs grad_a Q in the graph: autograd, which other activations use, does not export.
            raise ValueError(
                f"export of a refining policy (refine_steps={policy.refine_steps}) needs a ReLU critic "
                "(activation_fn=nn.ReLU); set model.policy.refine_steps = 0 to export the policy without refinement"
            )
        self.critic = critic
        self.refine_steps, self.refine_step_size = policy.refine_steps, policy.refine_step_size
        action_space = cast(spaces.Box, policy.action_space)  # SAP checks that it is a bounded Box
        self.observation_space = policy.observation_space
        self.channels_last = channels_last
        self.means: th.Tensor
        self.low: th.Tensor
        self.high: th.Tensor
        self.register_buffer("means", policy.particles.means.detach().cpu().clone())
        # Flat, as the particles are; forward gives the actions the action space's shape.
        self.action_shape = tuple(action_space.shape)
        self.register_buffer("low", th.as_tensor(action_space.low, dtype=th.float32).flatten())
        self.register_buffer("high", th.as_tensor(action_space.high, dtype=th.float32).flatten())
        # Frozen: a traced graph does not keep no_grad blocks, so its output would otherwise require a gradient.
        self.requires_grad_(False)

    def forward(self, observation: th.Tensor) -> th.Tensor:
        """:return: the deterministic actions ``(B, *action_shape)`` for observations ``(B, *obs_shape)``"""
        if self.channels_last:
            observation = observation.permute(0, 3, 1, 2)
        preprocessed = preprocess_obs(observation, self.observation_space, self.critic.normalize_images)
        features = self.critic.features_extractor(preprocessed)
        # The mean over the critics, as the policy acts.
        actions = self.means[self.critic.q_particles(features, self.means).mean(dim=0).argmax(dim=1)]
        if self.refine_steps > 0:
            q_and_gradient = self.critic.mean_q_and_gradient(features)
            actions = refine_actions(q_and_gradient, actions, self.refine_steps, self.refine_step_size)
        # Clamped: a mean on the box's surface maps to the bound itself, which the product alone can round past.
        unscaled = th.minimum(th.maximum(self.low + 0.5 * (actions + 1.0) * (self.high - self.low), self.low), self.high)
        return unscaled.reshape((-1, *self.action_shape))


def _actor(model: SAP | ActionParticlePolicy, channels_last: bool | None) -> DeterministicParticleActor:
    policy = model.policy if isinstance(model, SAP) else model
    space = policy.observation_space
    if not (isinstance(space, spaces.Box) and is_image_space(space, check_channels=False)):
        if channels_last:
            raise ValueError(f"channels_last=True is for image observations, got observation_space={space}")
        return DeterministicParticleActor(policy).eval()
    if channels_last is None:
        env = model.get_env() if isinstance(model, SAP) else None
        if env is None:
            channels, height, width = space.shape
            raise ValueError(
                f"export of an image policy needs channels_last: its networks take {space.shape} images (channels first), "
                f"which SB3 transposes from an environment's ({height}, {width}, {channels}) ones. Pass channels_last=True "
                f"for an environment that gives ({height}, {width}, {channels}) images, False for one that gives "
                f"{space.shape}, or export a model that has its environment"
            )
        channels_last = is_vecenv_wrapped(env, VecTransposeImage)
    return DeterministicParticleActor(policy, channels_last=channels_last).eval()


def _example(actor: DeterministicParticleActor, batch: int = 2) -> th.Tensor:
    space = actor.observation_space
    sample = space.sample()[None].repeat(batch, axis=0)
    if actor.channels_last:
        sample = sample.transpose(0, 2, 3, 1)
    # Images in their own dtype (uint8), as the environment gives them; other observations as float32.
    image = isinstance(space, spaces.Box) and is_image_space(space, check_channels=False)
    return th.as_tensor(sample, dtype=th.as_tensor(sample).dtype if image else th.float32)


def export_onnx(
    model: SAP | ActionParticlePolicy, path: str | Path, opset_version: int = 18, channels_last: bool | None = None
) -> Path:
    """
    Write the deterministic policy as an ONNX graph: input ``observation`` ``(batch, *obs_shape)`` (float32, or the
    images' own uint8), output ``action`` ``(batch, *action_shape)``. Needs the ``export`` extra (onnx, onnxscript).

    :param model: a trained SAP model, or its policy
    :param path: where to write the ``.onnx`` file
    :param opset_version: ONNX opset
    :param channels_last: for image observations, whether the graph takes ``(batch, H, W, C)`` images, as an
        environment gives them when SB3 transposes them, or the policy's ``(batch, C, H, W)``. ``None``: the layout of
        the model's environment; a model without one (a policy, a model loaded without env) must say
    :return: the path written
    """
    actor = _actor(model, channels_last)
    path = Path(path)
    batch = th.export.Dim("batch", min=1)
    program = th.onnx.export(
        actor,
        (_example(actor),),
        input_names=["observation"],
        output_names=["action"],
        dynamic_shapes=({0: batch},),
        opset_version=opset_version,
        dynamo=True,
        external_data=False,
        verbose=False,
    )
    assert program is not None, "the dynamo exporter returns its program"
    program.save(str(path))
    return path


def export_torchscript(model: SAP | ActionParticlePolicy, path: str | Path, channels_last: bool | None = None) -> Path:
    """
    Write the deterministic policy as a TorchScript file, for ``torch.jit.load`` alone; its input and output are
    :func:`export_onnx`'s.

    :param model: a trained SAP model, or its policy
    :param path: where to write the TorchScript file
    :param channels_last: as :func:`export_onnx`'s: the image layout the file takes (``None``: the model's environment's)
    :return: the path written
    """
    actor = _actor(model, channels_last)
    path = Path(path)
    with th.no_grad():
        scripted = th.jit.trace(actor, (_example(actor),), check_trace=False)
    scripted.save(str(path))
    return path
