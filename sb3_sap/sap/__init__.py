from sb3_sap.sap.policies import ActionParticlePolicy, CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_sap.sap.sap import SAP

__all__ = ["SAP", "ActionParticlePolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
