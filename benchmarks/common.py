"""Helpers shared by the benchmark scripts: a description of the machine and the exact command line."""

import datetime
import os
import platform
import shlex
import sys


def command_line(module: str) -> str:
    """The command that is running, as it would be typed from the repository root (``python -m <module> ...``)."""
    return " ".join(["python", "-m", module, *(shlex.quote(arg) for arg in sys.argv[1:])])


def machine_description() -> str:
    """CPU model, core count, OS, Python and library versions, and the date, for a results file."""
    import gymnasium
    import stable_baselines3
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"stable-baselines3 {stable_baselines3.__version__}, gymnasium {gymnasium.__version__}; "
        f"run on {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}"
    )
