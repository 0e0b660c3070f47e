"""sb3-sap: the Soft Action Particle method for Stable-Baselines3."""

from sb3_sap.sap import PAPER_HYPERPARAMS, SAP, ActionParticlePolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

__version__ = "0.1.0"

__all__ = ["PAPER_HYPERPARAMS", "SAP", "ActionParticlePolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "__version__"]
