"""Q-functionals for value-based continuous control (He, Lobel et al., AAAI 2023), as a Stable-Baselines3 plugin."""

import os

import sb3_qfunctional.envs  # noqa: F401  (registers BimodalBandit-v0)
from sb3_qfunctional import paper
from sb3_qfunctional.common.bases import FourierBasis, LegendreBasis, PolynomialBasis
from sb3_qfunctional.common.policies import QFunctionalPolicy
from sb3_qfunctional.qfunctional import QFunctional
from sb3_qfunctional.qfunctional_td3 import QFunctionalTD3

# Read version from file
version_file = os.path.join(os.path.dirname(__file__), "version.txt")
with open(version_file) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = [
    "FourierBasis",
    "LegendreBasis",
    "PolynomialBasis",
    "QFunctional",
    "QFunctionalPolicy",
    "QFunctionalTD3",
    "__version__",
    "paper",
]
