"""The paper's Table I (trained parameters on HalfCheetah: observation 17, action 6), counted from models.

Usage: ``python -m benchmarks.params [--out benchmarks/results/params.md]``

Every figure is counted from an instantiated model's ``named_parameters()``; the paper's own figures stand
beside them, and each difference is worked out from the two.
"""

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from benchmarks.common import RESULTS, marked, provenance, write_results
from sb3_sap import PAPER_HYPERPARAMS, SAP

ENV_ID = "HalfCheetah-v4"
# Kang, Lee and Oh, IROS 2019, Table I: pi, Q, V, total (None: the paper has no such network).
PAPER = {
    "SAP": (1_536, 220_201, None, 221_737),
    "DDPG": (129_306, 130_201, None, 259_507),
    "TD3": (129_306, 260_402, None, 389_708),
    "SAC": (131_112, 260_402, 127_801, 519_315),
}
# Where a parameter's top-level module puts it. Targets (critic_target, actor_target) are left out, as in
# the paper: they are copies, not trained by a gradient.
GROUPS = {"actor": "pi", "particles": "pi", "action_net": "pi", "log_std": "pi", "critic": "Q", "value_net": "V"}
EXTRACTOR_GROUPS = {"policy_net": "pi", "value_net": "V"}


def count_parameters(model: BaseAlgorithm) -> dict[str, int]:
    """
    Trained parameters of a model's policy, by role.

    :param model: an SB3 (or sb3-contrib, or SAP) model
    :return: ``pi`` (actor, particles, or the policy head of an on-policy net), ``Q`` (critics), ``V``
        (value net), ``other`` (shared layers) and ``total``; target networks are not counted
    """
    counts = {"pi": 0, "Q": 0, "V": 0, "other": 0}
    for name, parameter in model.policy.named_parameters():
        parts = name.split(".")
        if any(part.endswith("_target") for part in parts):
            continue
        group = GROUPS.get(parts[0], "other")
        if parts[0] == "mlp_extractor" and len(parts) > 1:
            group = EXTRACTOR_GROUPS.get(parts[1], "other")
        counts[group] += parameter.numel()
    counts["total"] = sum(counts.values())
    return counts


def table_models() -> dict[str, tuple[str, BaseAlgorithm]]:
    """:return: the models of the table by row name, with the networks each row describes"""
    env = gym.make(ENV_ID)
    # The replay buffer does not change a parameter count; a small one keeps this quick.
    small = {"buffer_size": 1, "learning_starts": 0, "device": "cpu"}
    # The paper's configuration (N = 128, a 400-300-300 Q, one critic) is SAP's PAPER_HYPERPARAMS.
    sap_params = {"policy": "MlpPolicy", **PAPER_HYPERPARAMS, **small}

    def paper() -> dict[str, Any]:
        # A new dict for each model: DDPG writes n_critics=1 into the policy_kwargs it is given.
        return {"policy_kwargs": {"net_arch": [400, 300]}}

    sap = SAP(env=env, **sap_params)
    sap_default = SAP("MlpPolicy", env, **small)
    described: dict[str, tuple[str, BaseAlgorithm]] = {
        "SAP": (f"N = {sap.n_particles}, Q {sap_net_arch(sap)} (paper, PAPER_HYPERPARAMS)", sap),
        "DDPG": ("400-300 (paper)", DDPG("MlpPolicy", env, **small, **paper())),
        "TD3": ("400-300 (paper)", TD3("MlpPolicy", env, **small, **paper())),
        "SAC": ("400-300 (paper)", SAC("MlpPolicy", env, **small, **paper())),
    }
    described["SAP, default"] = (
        f"N = {sap_default.n_particles}, {sap_default.n_critics} x Q {sap_net_arch(sap_default)} (SAP's defaults)",
        sap_default,
    )
    for algo in (DDPG, TD3, SAC):
        model = algo("MlpPolicy", env, **small)
        described[f"{algo.__name__}, SB3 default"] = (f"{'-'.join(map(str, model.policy.net_arch))} (SB3's default)", model)
    return described


def sap_net_arch(model: SAP) -> str:
    """:return: the hidden layer sizes of a SAP model's Q network, as ``400-300-300``"""
    return "-".join(map(str, model.policy.net_arch))


def fmt(value: int | None) -> str:
    return "-" if value is None else f"{value:,}"


def table_rows(counts: dict[str, dict[str, int]], networks: dict[str, str]) -> list[str]:
    """
    :param counts: :func:`count_parameters` of each row's model
    :param networks: what each row's networks are
    :return: the Markdown table, ours beside the paper's
    """
    rows = [
        "| algorithm | networks | pi | Q | V | total | paper pi | paper Q | paper V | paper total |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, count in counts.items():
        paper = PAPER.get(name, (None, None, None, None))
        ours = [count["pi"], count["Q"], count["V"] or None, count["total"]]
        rows.append(f"| {name} | {networks[name]} | " + " | ".join(map(fmt, [*ours, *paper])) + " |")
    return rows


def differences(counts: dict[str, dict[str, int]], models: dict[str, BaseAlgorithm]) -> list[str]:
    """:return: each difference from the paper, worked out from the counts"""
    sap, sac, sac_default = counts["SAP"], counts["SAC"], counts["SAC, SB3 default"]
    n_particles, action_dim = models["SAP"].n_particles, models["SAP"].action_space.shape[0]
    q_gap = sap["Q"] - PAPER["SAP"][1]
    widths = sap_net_arch(models["SAP"]).split("-")
    lines = [
        f"- **SAP's pi** is the particle set: {n_particles} particles x {action_dim} dimensions x (mean, std) = "
        f"{sap['pi']:,}, as in the paper.",
        f"- **SAP's Q**: {sap['Q']:,} here against the paper's {PAPER['SAP'][1]:,}, {q_gap:,} fewer in the paper. "
        f"A {'-'.join(widths)} MLP on (s, a) has {len(widths) + 1} weight matrices and {len(widths) + 1} bias "
        f"vectors; {q_gap:,} is the size of one bias vector of a {q_gap}-unit hidden layer (layers "
        f"{', '.join(str(i + 1) for i, w in enumerate(widths) if int(w) == q_gap)} have {q_gap} units), so the paper "
        "leaves out one of those hidden biases. The totals differ by the same amount.",
        f"- **DDPG and TD3** match the paper to the parameter with 400-300 networks, which are also SB3's defaults "
        f"for both. TD3's Q is two critics ({counts['TD3']['Q']:,} = 2 x {counts['DDPG']['Q']:,}).",
        f"- **SAC's pi and Q** match the paper ({sac['pi']:,}: the 400-300 body, then a mean and a log-std head). "
        f"The paper's SAC also has a state-value network V ({PAPER['SAC'][2]:,}), from the 2018 version of SAC; "
        f"SB3's SAC (the later version with two Q networks and no V) has none, so its total is {sac['total']:,} "
        f"against the paper's {PAPER['SAC'][3]:,}. SB3's learned entropy coefficient (one number, outside the "
        "policy) is not counted.",
        f"- **SB3's default SAC** is 256-256: {sac_default['total']:,} parameters.",
        f"- **SAP's defaults** are not the paper's (see `SAP`'s docstring): {counts['SAP, default']['total']:,} "
        f"parameters, {counts['SAP, default']['total'] / sac_default['total']:.1%} of SB3's default SAC.",
        "- **Target networks** (every algorithm's target critic, DDPG's and TD3's target actor, SAP's target "
        "particles) are not counted, here as in the paper: they are Polyak copies, not trained by a gradient.",
        "",
        f"SAP's share of SAC's parameters: paper {PAPER['SAP'][3] / PAPER['SAC'][3]:.1%}; here "
        f"{sap['total'] / sac['total']:.1%} of SB3's SAC with 400-300 networks and {sap['total'] / sac_default['total']:.1%} "
        "of SB3's default SAC.",
    ]
    return lines


def build() -> tuple[dict[str, dict[str, int]], dict[str, BaseAlgorithm], list[str]]:
    """:return: the counts by row, the models, and the marked table section"""
    described = table_models()
    models = {name: model for name, (_, model) in described.items()}
    counts = {name: count_parameters(model) for name, model in models.items()}
    table = table_rows(counts, {name: networks for name, (networks, _) in described.items()})
    return counts, models, marked("params", table)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """
    :param argv: command-line arguments
    :return: the counts by row
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=RESULTS / "params.md")
    args = parser.parse_args(argv)
    counts, models, section = build()
    lines = [
        "# Table I: trained parameters on HalfCheetah (observation 17, action 6)",
        "",
        *provenance(f"Counted from the models' named_parameters() on {ENV_ID}; target networks not counted."),
        "",
        *section,
        "",
        "## Differences from the paper",
        "",
        *differences(counts, models),
    ]
    write_results(args.out, lines)
    return counts


if __name__ == "__main__":
    main()
