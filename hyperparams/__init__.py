"""
The package's rl-zoo3 hyperparameter files: ``sap.yml`` (SAP's defaults, what ``--algo sap`` loads) and
``sap_paper.yml`` (the paper's and the authors' settings, for ``--conf-file``). This folder is the package
``sb3_sap.hyperparams`` (``package_dir`` in setup.cfg), so the files that rl-zoo3 users find in the repository's
``hyperparams/`` are the ones that the package ships.
"""

from pathlib import Path
from typing import Any

import yaml

HYPERPARAMS_PATH = Path(__file__).with_name("sap.yml")
PAPER_HYPERPARAMS_PATH = Path(__file__).with_name("sap_paper.yml")


def load_hyperparams(env_id: str, path: Path = HYPERPARAMS_PATH) -> dict[str, Any]:
    """
    The entry of a hyperparameter file for ``env_id`` (or its ``default`` entry), with ``policy_kwargs`` turned
    from rl-zoo3's string form into a dict.

    :param env_id: a Gymnasium environment id
    :param path: the file (``HYPERPARAMS_PATH``: ``sap.yml``; ``PAPER_HYPERPARAMS_PATH``: ``sap_paper.yml``)
    :return: the keyword arguments of :class:`sb3_sap.SAP`, plus ``n_timesteps`` and ``policy``
    """
    table = yaml.safe_load(path.read_text())
    if env_id not in table and "default" not in table:
        raise KeyError(f"No hyperparameters for env_id={env_id!r} in {path}, and no 'default' entry")
    return parse_policy_kwargs(dict(table.get(env_id, table.get("default"))))


def parse_policy_kwargs(params: dict[str, Any]) -> dict[str, Any]:
    """
    rl-zoo3 writes ``policy_kwargs`` as a Python expression (``"dict(net_arch=[64, 64], activation_fn=nn.Tanh)"``);
    evaluate it, with no builtins but ``dict`` and ``torch.nn`` as ``nn`` (as rl-zoo3 has them), in place.

    :param params: one entry of an rl-zoo3 hyperparameter file
    :return: the same dict
    """
    if isinstance(params.get("policy_kwargs"), str):
        from torch import nn

        params["policy_kwargs"] = eval(params["policy_kwargs"], {"__builtins__": {}, "dict": dict, "nn": nn})
    return params


# The default entry of sap_paper.yml, which says where each value comes from: the authors' HalfCheetah settings
# (they ran Ant with them too) with the paper's N = 128 and its 400-300-300 Q network (Table I). SAP's keyword
# arguments only, for SAP("MlpPolicy", env, **PAPER_HYPERPARAMS): the budget and the policy name are rl-zoo3's.
PAPER_HYPERPARAMS: dict[str, Any] = {
    name: value
    for name, value in load_hyperparams("default", PAPER_HYPERPARAMS_PATH).items()
    if name not in ("n_timesteps", "policy")
}
