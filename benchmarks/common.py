"""Shared helpers of the benchmark scripts: the machine description, the one results writer and the peers'
rl-zoo3 settings."""

import platform
import re
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch as th
import yaml

from sb3_sap.hyperparams import parse_policy_kwargs

Model = TypeVar("Model")

RESULTS = Path(__file__).resolve().parent / "results"


def machine_description() -> str:
    """
    :return: CPU model (and whether it has AMX), logical CPUs, torch and its thread count, Python, numpy
    """
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        lines = cpuinfo.read_text().splitlines()
        names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
        flags = next((line for line in lines if line.startswith("flags")), "")
        amx = " (AMX)" if "amx_bf16" in flags else ""
        cpu = f"{names[0] if names else cpu}{amx}, {len(names)} logical CPUs"
    return (
        f"{cpu}; torch {th.__version__}, {th.get_num_threads()} intra-op threads; "
        f"Python {platform.python_version()}; numpy {np.__version__}"
    )


def shown(path: Path) -> str:
    """:return: ``path`` from the repository root when it lies inside, so that committed reports hold no local paths"""
    root = Path(__file__).resolve().parents[1]
    return str(path.resolve().relative_to(root)) if path.resolve().is_relative_to(root) else str(path)


def command_line() -> str:
    """:return: the command that started this process, as a user would type it (quoted for a POSIX shell)"""
    argv = list(sys.argv)
    module = getattr(sys.modules.get("__main__"), "__spec__", None)
    if module is not None and module.name:
        # ``python -m benchmarks.x`` leaves the file's path in argv[0]; show the module, as typed.
        return shlex.join(["python", "-m", module.name.removesuffix(".__main__"), *argv[1:]])
    return shlex.join(["python", *argv])


def provenance(extra: str = "") -> list[str]:
    """
    The lines that open every results section: the command, the machine and what else the caller says.

    :param extra: more about the measurement (budget, seeds, threads), appended after the machine
    :return: Markdown lines (each but the last ends in a hard line break)
    """
    lines = [f"Command: `{command_line()}`  ", f"Machine: {machine_description()}"]
    if extra:
        lines[-1] += "  "
        lines.append(extra)
    return lines


def marked(name: str, lines: list[str]) -> list[str]:
    """:return: ``lines`` between the markers ``<!-- name -->`` and ``<!-- /name -->``"""
    return [f"<!-- {name} -->", *lines, f"<!-- /{name} -->"]


def marked_sections(text: str) -> dict[str, str]:
    """
    :param text: a Markdown document
    :return: the text between each pair of markers ``<!-- name -->`` and ``<!-- /name -->``, by name
    """
    return {m.group(1): m.group(2) for m in re.finditer(r"<!-- ([\w.+-]+) -->\n(.*?)<!-- /\1 -->", text, flags=re.S)}


def replace_section(text: str, name: str, body: str) -> str:
    """
    :param text: a Markdown document holding the markers of ``name``
    :param name: the section's name
    :param body: its new content (ending in a newline)
    :return: ``text`` with the section's content replaced
    """
    begin, end = f"<!-- {name} -->\n", f"<!-- /{name} -->"
    return re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: begin + body + end, text, flags=re.S)


def write_results(
    path: Path, lines: list[str], section: str | None = None, title: str | None = None, heading: str | None = None
) -> None:
    """
    Write a results file, whole or one section of it.

    :param path: the Markdown file
    :param lines: its content; with ``section``, the content of that section (markers added here)
    :param section: replace only the section of this name, keeping the rest of the file (added at the end
        if the file has no such section yet)
    :param title: the heading of a new file, when ``section`` is given and the file does not exist
    :param heading: the heading put before a new section, outside its markers (so that a copy of the section
        elsewhere, as in the README, does not bring the heading along)
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    if section is None:
        text = "\n".join(lines) + "\n"
    else:
        text = path.read_text() if path.exists() else f"# {title or path.stem}\n"
        body = "\n".join(lines) + "\n"
        if f"<!-- {section} -->" in text:
            text = replace_section(text, section, body)
        else:
            head = [heading, ""] if heading else []
            text = text.rstrip("\n") + "\n\n" + "\n".join([*head, *marked(section, lines)]) + "\n"
    path.write_text(text)
    print(text if section is None else "\n".join(lines))


def zoo_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """rl-zoo3's own entry for ``algo`` on ``env_id``, turned into keyword arguments of the SB3 class."""
    import rl_zoo3
    from stable_baselines3.common.noise import NormalActionNoise

    path = Path(rl_zoo3.__file__).parent / "hyperparams" / f"{algo}.yml"
    params = dict(yaml.safe_load(path.read_text())[env_id])
    params.pop("n_timesteps", None)
    policy = params.pop("policy")
    parse_policy_kwargs(params)
    noise_type, noise_std = params.pop("noise_type", None), params.pop("noise_std", None)
    if noise_type == "normal":
        # HalfCheetah's action space has 6 dimensions.
        params["action_noise"] = NormalActionNoise(np.zeros(6), noise_std * np.ones(6))
    return {"policy": policy, **params}


def timed_rounds(models: dict[str, Model], rounds: int, timer: Callable[[Model], float]) -> dict[str, list[float]]:
    """
    Time every model once per round, in turn, so that a slow phase of the machine falls on all of them.

    :param models: the models, by name
    :param rounds: how many rounds
    :param timer: one timed measurement of a model (steps/s)
    :return: each model's measurements, one per round
    """
    rates: dict[str, list[float]] = {name: [] for name in models}
    for round_index in range(rounds):
        for name, model in models.items():
            rates[name].append(timer(model))
        print(f"round {round_index + 1}: " + ", ".join(f"{n} {r[-1]:.1f}" for n, r in rates.items()), flush=True)
    return rates
