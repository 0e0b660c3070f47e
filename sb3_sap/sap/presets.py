"""The paper's configuration of SAP, for ``SAP("MlpPolicy", env, **PAPER_HYPERPARAMS)``."""

from typing import Any

from sb3_sap.hyperparams import PAPER_HYPERPARAMS_PATH, load_hyperparams

# The default entry of hyperparams/sap_paper.yml, which says where each value comes from: the authors' HalfCheetah
# settings (they ran Ant with them too) with the paper's N = 128 and its 400-300-300 Q network (Table I). SAP's
# keyword arguments only: the budget and the policy name are rl-zoo3's.
PAPER_HYPERPARAMS: dict[str, Any] = {
    name: value
    for name, value in load_hyperparams("default", PAPER_HYPERPARAMS_PATH).items()
    if name not in ("n_timesteps", "policy")
}
