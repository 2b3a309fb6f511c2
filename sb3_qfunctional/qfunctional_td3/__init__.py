from sb3_qfunctional.common.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_qfunctional.qfunctional_td3.qfunctional_td3 import QFunctionalTD3

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "QFunctionalTD3"]
