from sb3_sap.hyperparams import PAPER_HYPERPARAMS
from sb3_sap.sap.policies import ActionParticlePolicy, CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_sap.sap.sap import SAP

__all__ = ["PAPER_HYPERPARAMS", "SAP", "ActionParticlePolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
