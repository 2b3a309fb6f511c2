"""Helpers for results files (benchmarks and the compare tool): the exact command line and a description of the machine."""

import datetime
import os
import platform
import shlex
import sys
from pathlib import Path
from typing import Any


def command_line(module: str, argv: list[str] | None = None) -> str:
    """
    The command that is running, as it would be typed from the repository root (``python -m <module> ...``).

    :param argv: the arguments, when the module's ``main`` was called with them rather than from the shell
    """
    arguments = sys.argv[1:] if argv is None else argv
    return " ".join(["python", "-m", module, *(shlex.quote(arg) for arg in arguments)])


LIBRARIES = ("torch", "stable-baselines3", "sb3-contrib", "rl-zoo3", "gymnasium", "mujoco", "box2d", "numpy")


def library_versions() -> dict[str, str]:
    """Installed versions of the libraries a result depends on (``not installed`` for those missing)."""
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def machine_description(dated: bool = True, libraries: dict[str, str] | None = None) -> str:
    """
    CPU model, core count, OS, Python and library versions (``libraries``, as ``library_versions`` read them: by
    default now), and (``dated``) the date, for a results file.
    """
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
    versions = library_versions() if libraries is None else libraries
    listed = ", ".join(f"{name} {version}" for name, version in versions.items() if name != "torch")
    return (
        f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, torch {torch.__version__} ({torch.get_num_threads()} threads), "
        f"{listed}" + (f"; run on {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}" if dated else "")
    )


HAND_NOTES_HEADING = "## Notes (added by hand"  # the start of a report's hand-written last section


def write_report(path: Path, lines: list[str]) -> Path:
    """
    Write a markdown report (one line each) and print it; returns ``path``. A hand-written last section of the
    report being replaced (from a line that starts with ``HAND_NOTES_HEADING`` to the end) is kept at the end of the
    new one, so that regenerating a report never loses its notes.
    """
    if path.is_file() and not any(line.startswith(HAND_NOTES_HEADING) for line in lines):
        old = path.read_text().splitlines()
        start = next((index for index, line in enumerate(old) if line.startswith(HAND_NOTES_HEADING)), None)
        if start is not None:
            lines = [*lines, "", *old[start:]]
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return path


def save_figure(figure: Any, path: Path, dpi: int = 120) -> None:
    """Lay out, save and close a matplotlib figure (closed, so many plots in one process do not pile up)."""
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=dpi)
    plt.close(figure)
