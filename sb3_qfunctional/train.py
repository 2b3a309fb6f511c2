"""
Train a Q-functional agent on a Gymnasium task, save it, and evaluate its deterministic policy.

    python -m sb3_qfunctional.train --algo qfunctional_td3 --env Pendulum-v1 --timesteps 20000

Hyperparameters are the class defaults unless given on the command line: the paper's Table 2, except that
QFunctionalTD3 takes learning rate 1e-3 and 5000 random warm-up steps (the paper: 1e-4 and 10,000), the
sample-efficiency study's choice. ``sb3_qfunctional.paper.hyperparams()`` holds the paper's exact settings.
"""

import argparse
import time
from typing import cast

from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_qfunctional.common.off_policy import BaseQFunctional
from sb3_qfunctional.qfunctional import QFunctional
from sb3_qfunctional.qfunctional_td3 import QFunctionalTD3

ALGOS: dict[str, type[BaseQFunctional]] = {"qfunctional": QFunctional, "qfunctional_td3": QFunctionalTD3}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", choices=sorted(ALGOS), default="qfunctional_td3")
    parser.add_argument("--env", default="Pendulum-v1", help="a Gymnasium id with a bounded Box action space")
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=1)
    parser.add_argument(
        "--learning-rate", type=float, default=None, help="default: 1e-3 (qfunctional_td3), 1e-4 (qfunctional, paper)"
    )
    parser.add_argument(
        "--learning-starts", type=int, default=None, help="default: 5000 (qfunctional_td3), 10000 (qfunctional, paper)"
    )
    parser.add_argument("--eval-freq", type=int, default=5000, help="evaluate every this many steps (0: only at the end)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--save-path", default=None, help="default: logs/<algo>_<env>")
    parser.add_argument("--tensorboard-log", default=None)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--no-progress-bar", action="store_true")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> float:
    """Train, save and evaluate; returns the mean evaluation return."""
    args = parse_args(argv)
    overrides = {
        key: value
        for key, value in (("learning_rate", args.learning_rate), ("learning_starts", args.learning_starts))
        if value is not None
    }
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed)
    eval_env = make_vec_env(args.env, n_envs=1, seed=args.seed + 1000)
    model = ALGOS[args.algo](
        "QFPolicy", env, seed=args.seed, verbose=1, tensorboard_log=args.tensorboard_log, device=args.device, **overrides
    )
    save_path = args.save_path or f"logs/{args.algo}_{args.env}"
    callback = None
    if args.eval_freq > 0:
        callback = EvalCallback(
            eval_env,
            eval_freq=max(args.eval_freq // args.n_envs, 1),
            n_eval_episodes=args.eval_episodes,
            best_model_save_path=save_path,
            log_path=save_path,
        )
    start = time.perf_counter()
    model.learn(args.timesteps, callback=callback, progress_bar=not args.no_progress_bar)
    elapsed = time.perf_counter() - start
    model.save(f"{save_path}/final_model")
    mean_return, std_return = cast(
        tuple[float, float], evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True)
    )
    print(
        f"{args.algo} on {args.env}: {args.timesteps} steps in {elapsed:.0f} s ({args.timesteps / elapsed:.0f} steps/s); "
        f"deterministic return over {args.eval_episodes} episodes: {mean_return:.1f} +/- {std_return:.1f}; "
        f"model saved to {save_path}/final_model.zip"
    )
    return float(mean_return)


if __name__ == "__main__":
    main()
