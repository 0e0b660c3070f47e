"""sb3-sap: the Soft Action Particle method for Stable-Baselines3."""

from sb3_sap.sap import SAP, ActionParticlePolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

__version__ = "0.1.0"

__all__ = ["SAP", "ActionParticlePolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "__version__"]
