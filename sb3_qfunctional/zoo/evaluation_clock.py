"""
The CPU clock of a run's evaluations: the training process's CPU time when each evaluation finished, written to the
run's folder as ``evaluation_cpu_seconds.json`` (``EVALUATION_CLOCK_FILE``): ``{"timesteps": [...], "cpu_seconds":
[...]}``, one entry per evaluation of ``evaluations.npz``.

CPU time counts from the process's start (imports and env creation included, as the compare tool's total of the
process does; the CPU time of env subprocesses, with ``--vec-env subproc``, is in the compare tool's total only),
plus the CPU time of a resumed run's earlier attempts up to their last checkpoint (the work an attempt did after it
is done again, and counted once). The checkpoints (``zoo.checkpoints``) save the clock of the
evaluations they hold, and ``restore`` brings it back. The compare tool archives the file with the evaluations, for
returns against CPU time (``compare.runs.Run.evaluation_cpu_seconds``).
"""

import json
import os
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

EVALUATION_CLOCK_FILE = "evaluation_cpu_seconds.json"


def empty_clock() -> dict[str, list[Any]]:
    """A clock of no evaluations."""
    return {"timesteps": [], "cpu_seconds": []}


class EvaluationClock(BaseCallback):
    """
    Record the process's CPU time after each evaluation of ``eval_callback`` (which must come before this callback in
    the callback list, so that its evaluation of a step is done when this one runs).

    :param eval_callback: the run's evaluation callback (with a ``log_path``, which keeps its evaluations)
    :param save_path: the run's folder, where ``EVALUATION_CLOCK_FILE`` is written after each evaluation
    :param elapsed_cpu_seconds: CPU seconds spent before this process started (a resumed run's earlier attempts)
    """

    def __init__(self, eval_callback: EvalCallback, save_path: str | os.PathLike[str], elapsed_cpu_seconds: float = 0.0):
        super().__init__()
        self.eval_callback = eval_callback
        self.save_path = Path(save_path)
        self.elapsed_cpu_seconds = elapsed_cpu_seconds
        #: ``None`` where a resumed run's checkpoint has no clock of every evaluation it holds (saved by an older
        #: version): then none is written, rather than one with a gap
        self.clock: dict[str, list[Any]] | None = empty_clock()

    def cpu_seconds(self) -> float:
        """The run's CPU seconds so far: this process's since it started, and the earlier attempts'."""
        return self.elapsed_cpu_seconds + time.process_time()

    def _on_step(self) -> bool:
        evaluations = self.eval_callback.evaluations_timesteps
        if self.clock is not None and len(evaluations) > len(self.clock["timesteps"]):
            self.clock["timesteps"].append(int(evaluations[-1]))
            self.clock["cpu_seconds"].append(self.cpu_seconds())
            self.write()
        return True

    def write(self) -> None:
        """Write the clock to ``EVALUATION_CLOCK_FILE`` (whole or not at all), or remove the file where it is ``None``."""
        path = self.save_path / EVALUATION_CLOCK_FILE
        if self.clock is None:
            path.unlink(missing_ok=True)
            return
        self.save_path.mkdir(parents=True, exist_ok=True)
        temporary = path.with_name(f".{path.name}.tmp")
        temporary.write_text(json.dumps(self.clock) + "\n")
        os.replace(temporary, path)

    def restore(self, clock: dict[str, list[Any]] | None, evaluation_timesteps: list[int]) -> None:
        """
        Take a checkpoint's clock, where it times every evaluation the checkpoint holds (``None`` otherwise), and
        rewrite the file without the evaluations that a killed attempt made after the checkpoint.
        """
        complete = clock is not None and [int(step) for step in clock["timesteps"]] == list(evaluation_timesteps)
        self.clock = {key: list(values) for key, values in clock.items()} if clock is not None and complete else None
        self.write()
