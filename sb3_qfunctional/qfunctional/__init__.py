from sb3_qfunctional.common.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_qfunctional.qfunctional.qfunctional import QFunctional

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "QFunctional"]
