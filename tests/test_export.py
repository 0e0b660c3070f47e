"""Exported policies (ONNX, TorchScript) act exactly as model.predict(..., deterministic=True)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from stable_baselines3.common.envs import IdentityEnvBox, SimpleMultiObsEnv

from sb3_sap import SAP
from sb3_sap.export import export_onnx, export_torchscript

ort = pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module", params=[(1, 0), (2, 5)], ids=["one-critic-unrefined", "two-critics-refined"])
def model(request) -> SAP:
    # Asymmetric bounds, so that the rescaling to the env's action space is checked too.
    env = IdentityEnvBox(low=-0.5, high=3.0, ep_length=20)
    n_critics, refine_steps = request.param
    kwargs = dict(
        learning_starts=20, seed=n_critics, policy_kwargs=dict(n_particles=12, n_critics=n_critics, refine_steps=refine_steps)
    )
    sap = SAP("MlpPolicy", env, **kwargs)
    sap.learn(120)
    return sap


def observations(model: SAP, n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(-3, 4, size=(n, *model.observation_space.shape)).astype(np.float32)


@pytest.mark.slow
@pytest.mark.parametrize("batch", [1, 37])
def test_onnx_matches_predict(model, tmp_path, batch):
    path = export_onnx(model, tmp_path / "sap.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = observations(model, batch)
    (actions,) = session.run(None, {"observation": obs})
    expected, _ = model.predict(obs, deterministic=True)
    assert actions.shape == expected.shape
    np.testing.assert_allclose(actions, expected, atol=1e-5)


@pytest.mark.slow
def test_torchscript_loads_without_the_package(model, tmp_path):
    path = export_torchscript(model, tmp_path / "sap.pt")
    obs = observations(model, 9)
    # A fresh interpreter in which sb3_sap, SB3 and gymnasium cannot be imported at all.
    code = (
        "import json, sys\n"
        "for name in ('sb3_sap', 'stable_baselines3', 'gymnasium', 'sb3_sap_zoo_hook'): sys.modules[name] = None\n"
        "import torch\n"
        f"policy = torch.jit.load({str(path)!r})\n"
        "obs = torch.tensor(json.loads(sys.stdin.read()))\n"
        "print(json.dumps(policy(obs).tolist()))\n"
    )
    env = {**os.environ, "SB3_SAP_NO_ZOO_HOOK": "1"}
    result = subprocess.run(
        [sys.executable, "-c", code], input=json.dumps(obs.tolist()), capture_output=True, text=True, env=env, cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(np.array(json.loads(result.stdout)), expected, atol=1e-5)


def test_dict_observations_are_refused(tmp_path):
    model = SAP("MultiInputPolicy", SimpleMultiObsEnv(discrete_actions=False), policy_kwargs=dict(n_particles=4))
    with pytest.raises(ValueError, match="observation_space"):
        export_onnx(model, tmp_path / "dict.onnx")
