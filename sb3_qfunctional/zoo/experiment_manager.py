"""
RL Zoo's ``ExperimentManager`` with runs that survive being killed; ``python -m sb3_qfunctional.zoo train`` uses it.

With ``--save-freq N``, a run saves, every N steps, a checkpoint to resume from (``zoo.checkpoints``: the model
with its optimizers and entropy coefficient, the replay buffer, the ``VecNormalize`` statistics, the random states,
the evaluations so far), besides the zoo's own ``rl_model_<steps>_steps.zip`` snapshots. Running the same command
again after the process was killed (SIGKILL included) resumes the newest run folder of that env from its last
complete checkpoint, when that checkpoint was saved by the same command line with the same YAML entry for the env
and the same training version (``zoo.run_identity``; editing another env's entry changes nothing): the
step counter goes on from the checkpoint, the run ends at the requested number of steps, and ``evaluations.npz`` and
the monitor files hold each evaluation and episode once, on one clock. Otherwise a new run folder starts, and the old
one and its checkpoint are left alone. A run that finishes removes its checkpoint.

Not restored: the episode in progress at the checkpoint (the env is reset), the env's own random state, and the
``best_model.zip`` of an evaluation made after the checkpoint by the killed attempt (it stays on disk). TensorBoard
logs of the steps between the checkpoint and the kill are written again by the resumed run. Runs with ``--uuid``,
``-i``/``--trained-agent``, ``--optimize`` or ARS do not resume.

Every run, with or without ``--save-freq``, writes the CPU time at each evaluation (``zoo.evaluation_clock``).
"""

import json
import sys
import time
from pathlib import Path
from typing import Any

from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_qfunctional.zoo.checkpoints import (
    Checkpoint,
    ResumableCheckpointCallback,
    find_checkpoint,
    remove_checkpoints,
    restore,
    truncate_monitor_files,
)
from sb3_qfunctional.zoo.evaluation_clock import EvaluationClock
from sb3_qfunctional.zoo.run_identity import resumable, run_identity


class ResumableExperimentManager(ExperimentManager):
    """``ExperimentManager`` that checkpoints with ``--save-freq`` and resumes a killed run (see the module)."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.command = list(sys.argv[1:])
        self.resumed_from: Checkpoint | None = None
        # With --uuid every run gets a folder of its own name: there is nothing to resume.
        self._may_resume = self.save_freq > 0 and not (
            self.optimize_hyperparameters or self.continue_training or kwargs.get("uuid_str") or self.algo == "ars"
        )

    def run_identity(self) -> dict[str, Any]:
        """This run's ``run_identity``."""
        return run_identity(self.command, getattr(self, "config", None), self.env_name.gym_id)

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[Any, ...]:
        # The zoo reads n_timesteps (when -n is not given) and monitor_kwargs from the YAML here; the run to resume is
        # looked for right after, before the log folder, the callbacks and the envs are made.
        processed = super()._preprocess_hyperparams(hyperparams)
        if self._may_resume:
            self._find_run_to_resume()
        return processed

    def _find_run_to_resume(self) -> None:
        from rl_zoo3.utils import get_latest_run_id

        latest = get_latest_run_id(self.log_path, self.env_name)
        if latest == 0:
            return
        folder = f"{self.log_path}{self.env_name}_{latest}"
        checkpoint = find_checkpoint(folder)
        if checkpoint is None:
            return
        identity = self.run_identity()
        if not resumable(checkpoint, identity):
            saved = checkpoint.state.get("metadata", {})
            changed = [key for key, value in identity.items() if saved.get(key) != value]
            print(f"Not resuming {folder}: its checkpoint was saved with another {', '.join(changed)}; starting a new run")
            return
        if checkpoint.num_timesteps >= self.n_timesteps:
            print(f"Not resuming {folder}: its checkpoint is at step {checkpoint.num_timesteps} >= {self.n_timesteps}")
            return
        print(f"Resuming {folder} from its checkpoint at step {checkpoint.num_timesteps}")
        self.resumed_from = checkpoint
        self.save_path = folder
        self.params_path = f"{self.save_path}/{self.env_name}"
        # The zoo's continue-training path loads the model, its replay buffer and the VecNormalize statistics that
        # lie beside ``trained_agent``.
        self.trained_agent = str(checkpoint.model_path)
        self.continue_training = True
        truncate_monitor_files(checkpoint, folder)
        self.monitor_kwargs = {**self.monitor_kwargs, "override_existing": False}

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> VecEnv:
        env = super().create_envs(n_envs, eval_env=eval_env, no_log=no_log)
        if self.resumed_from is not None and not (eval_env or no_log):
            # The monitors append to the killed attempt's files: keep their clock (each file's header t_start), so
            # that the episode times go on increasing and SB3's load_results keeps the episodes in order.
            for index in range(env.num_envs):
                path = Path(self.save_path) / f"{index}.monitor.csv"
                if path.exists():
                    with open(path) as handle:
                        t_start = json.loads(handle.readline().lstrip("#"))["t_start"]
                    env.env_method("set_wrapper_attr", "t_start", t_start, indices=[index])
        return env

    def create_callbacks(self) -> None:
        super().create_callbacks()
        if self.optimize_hyperparameters:
            return
        eval_callbacks = [callback for callback in self.callbacks if isinstance(callback, EvalCallback)]
        elapsed = (0.0, 0.0)
        if self.resumed_from is not None:
            elapsed = (self.resumed_from.state["cpu_seconds"], self.resumed_from.state["wall_seconds"])
        # the CPU time at each evaluation (after the evaluation callback, so that its evaluation of a step is done)
        clock = EvaluationClock(eval_callbacks[0], self.save_path, elapsed[0]) if eval_callbacks else None
        if clock is not None:
            self.callbacks.append(clock)
        if self.save_freq > 0:
            self.callbacks.append(
                ResumableCheckpointCallback(
                    save_freq=self.save_freq,  # already divided by n_envs by the zoo
                    save_path=self.save_path,
                    eval_callback=eval_callbacks[0] if eval_callbacks else None,
                    vecnormalize_folder=str(self.env_name),
                    metadata={**self.run_identity(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")},
                    elapsed=elapsed,
                    evaluation_clock=clock,
                    verbose=self.verbose,
                )
            )

    def setup_experiment(self) -> tuple[BaseAlgorithm, dict[str, Any]] | None:
        results = super().setup_experiment()
        if results is not None and self.resumed_from is not None:
            model = results[0]
            callbacks: list[BaseCallback] = list(self.callbacks)
            restore(self.resumed_from, model, callbacks, model.n_envs)
        return results

    def learn(self, model: BaseAlgorithm) -> None:
        """The zoo's ``learn``; a resumed run trains only the steps left, and keeps counting from the checkpoint."""
        if self.resumed_from is None:
            super().learn(model)
            return
        # As the zoo's learn, with reset_num_timesteps=False and the steps left.
        kwargs: dict[str, Any] = {}
        if self.log_interval > -1:
            kwargs["log_interval"] = self.log_interval
        elif self.log_interval < -1:
            kwargs["log_interval"] = None
        if self.callbacks:
            kwargs["callback"] = self.callbacks
        try:
            model.learn(self.n_timesteps - model.num_timesteps, reset_num_timesteps=False, **kwargs)
        except KeyboardInterrupt:
            pass  # the zoo saves the model when training is interrupted
        finally:
            if self.callbacks:
                self.callbacks[0].on_training_end()
            try:
                assert model.env is not None
                model.env.close()
            except EOFError:
                pass

    def save_trained_model(self, model: BaseAlgorithm) -> None:
        super().save_trained_model(model)
        if model.num_timesteps >= self.n_timesteps:  # finished (not stopped early with Ctrl-C): nothing to resume
            remove_checkpoints(self.save_path)
