"""target_precision="auto": the rule that picks the soft target's precision, and its persistence."""

import pytest
import torch as th
from conftest import sap_kwargs
from stable_baselines3.common.envs import IdentityEnvBox

from sb3_sap import SAP
from sb3_sap.sap import fast as precision

SMALL = dict(learning_starts=10, batch_size=16, policy_kwargs=dict(net_arch=[32, 32], n_particles=8), seed=0)


def small_sap(**kwargs) -> SAP:
    return SAP("MlpPolicy", IdentityEnvBox(low=-1.0, high=1.0, ep_length=20), **sap_kwargs(SMALL, kwargs))


def fake_amx(monkeypatch: pytest.MonkeyPatch, available: bool) -> None:
    monkeypatch.setattr(th.cpu, "_is_amx_tile_supported", lambda: available)


@pytest.mark.parametrize("amx, expected", [(False, "float32"), (True, "bfloat16")])
def test_auto_follows_the_cpu_capability(monkeypatch, amx, expected):
    fake_amx(monkeypatch, amx)
    if amx:
        # bfloat16 also needs oneDNN's fused kernel; fake it too, so that the test runs on any CPU.
        monkeypatch.setattr(precision, "fused_linear_relu_available", lambda device: True)
    model = small_sap()
    assert model.target_precision == "auto" and model.target_precision_ == expected
    assert model.target_evaluator.precision == expected


def test_auto_keeps_a_critic_that_is_not_relu_in_float32(monkeypatch):
    fake_amx(monkeypatch, True)
    monkeypatch.setattr(precision, "fused_linear_relu_available", lambda device: True)
    model = small_sap(policy_kwargs=dict(net_arch=[32, 32], activation_fn=th.nn.Tanh))
    assert model.target_precision_ == "float32"
    model.learn(40)
    with pytest.raises(ValueError, match="ReLU critics only"):
        small_sap(policy_kwargs=dict(net_arch=[32, 32], activation_fn=th.nn.Tanh), target_precision="bfloat16")


@pytest.mark.parametrize("bf16, expected", [(False, "float32"), (True, "bfloat16")])
def test_auto_follows_the_cuda_capability(monkeypatch, bf16, expected):
    monkeypatch.setattr(th.cuda, "is_bf16_supported", lambda *args, **kwargs: bf16)
    monkeypatch.setattr(th.cuda, "get_device_name", lambda *args, **kwargs: "a fake GPU")
    resolved, reason = precision.resolve_precision("auto", th.device("cuda"))
    assert resolved == expected and "a fake GPU" in reason


@pytest.mark.parametrize("forced", ["float32", "bfloat16"])
def test_explicit_precisions_are_kept_whatever_the_hardware(monkeypatch, forced):
    fake_amx(monkeypatch, forced == "float32")
    assert small_sap(target_precision=forced).target_precision_ == forced


def test_auto_says_what_it_chose(capsys):
    model = small_sap(verbose=1)
    assert f"runs in {model.target_precision_}" in capsys.readouterr().out


def test_a_saved_auto_model_keeps_its_resolved_precision(monkeypatch, tmp_path):
    # The rule sees AMX; the evaluator runs the bfloat16 path that this CPU has.
    monkeypatch.setattr(precision, "fast_bfloat16", lambda device: (True, "CPU with AMX"))
    model = small_sap()
    model.learn(30)
    assert model.target_precision_ == "bfloat16"
    model.save(tmp_path / "auto.zip")
    # Loaded where the rule would pick float32, it still runs as it was trained.
    monkeypatch.setattr(precision, "fast_bfloat16", lambda device: (False, "CPU without AMX"))
    assert small_sap().target_precision_ == "float32"
    loaded = SAP.load(tmp_path / "auto.zip", env=model.get_env())
    assert loaded.target_precision == "auto" and loaded.target_precision_ == "bfloat16"
    assert loaded.target_evaluator.precision == "bfloat16"
    loaded.learn(20, reset_num_timesteps=False)
