"""RL Zoo hyperparameter files (YAML), shipped inside the package as ``sb3_qfunctional.hyperparams``."""
