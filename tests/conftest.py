import math
import random

import numpy as np
import pytest
import torch as th
from torch import nn


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    # One thread per pytest-xdist worker: the formula tests compare small tensors, quick and deterministic on 2 cores,
    # and two workers of 2 threads each on 2 cores would contend. Session-wide, so that it holds in module and session
    # fixtures too (they are set up before any function's fixture).
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


@pytest.fixture(autouse=True)
def _seeded():
    # Each test starts from the same global random state, whatever ran before it on its worker: a test that does
    # not seed its model draws the same particles and batches on every run, so a failure reproduces.
    random.seed(0)
    np.random.seed(0)
    th.manual_seed(0)


def sap_kwargs(*parts: dict) -> dict:
    """SAP's keyword arguments from several dicts, a later one over an earlier one, their ``policy_kwargs`` merged alike."""
    merged: dict = {}
    policy_kwargs: dict = {}
    for part in parts:
        merged.update(part)
        policy_kwargs.update(part.get("policy_kwargs") or {})
    if policy_kwargs:
        merged["policy_kwargs"] = policy_kwargs
    return merged


def softmax_entropy_by_hand(q_values: th.Tensor, alpha: float) -> list[float]:
    """:return: for each state (row), ``-sum_i p_i log p_i`` with ``p = softmax_i(q_i / alpha)``, in plain Python"""
    entropies = []
    for row in q_values.double().tolist():
        top = max(row)
        weights = [math.exp((q - top) / alpha) for q in row]
        probs = [w / sum(weights) for w in weights]
        entropies.append(-sum(p * math.log(p) for p in probs if p > 0))
    return entropies


def adam_first_step(gradient, lr: float, eps: float = 1e-8):
    """The change that Adam's first step (from zero moments) makes to a parameter of gradient ``gradient`` (a float or
    a tensor): the bias corrections leave ``-lr * g / (|g| + eps)``."""
    return -lr * gradient / (abs(gradient) + eps)


def joint_layer(critic, index: int) -> nn.Linear:
    """The first layer of Q_k as one Linear on the concatenation [s; a], rebuilt from its split state and action parts."""
    state_layer, action_layer = critic.state_layers[index], critic.action_layers[index]
    joint = nn.Linear(
        state_layer.in_features + action_layer.in_features, state_layer.out_features, dtype=state_layer.weight.dtype
    )
    with th.no_grad():
        joint.weight.copy_(th.cat([state_layer.weight, action_layer.weight], dim=1))
        joint.bias.copy_(state_layer.bias)
    return joint


def q_concat(critic, index: int, obs: th.Tensor, action: th.Tensor, joint: nn.Linear | None = None) -> th.Tensor:
    """Q_k(s, a) as a plain MLP on the concatenation [s; a], its first layer ``joint`` (by default rebuilt)."""
    joint = joint_layer(critic, index) if joint is None else joint
    features = critic.extract_features(obs, critic.features_extractor)
    return critic.heads[index](joint(th.cat([features, action], dim=-1))).squeeze(-1)
