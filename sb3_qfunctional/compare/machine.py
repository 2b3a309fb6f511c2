"""What produced a result, for its results file (benchmarks and the compare tool): the command, machine and libraries."""

import datetime
import os
import platform
import shlex
import sys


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


def machine_description(dated: bool = True, libraries: dict[str, str] | None = None, threads: int | None = None) -> str:
    """
    CPU model, core count, OS, Python and library versions (``libraries``, as ``library_versions`` read them: by
    default now), torch's intra-op threads (``threads``: those of the process described, by default this one's), and
    (``dated``) the date, for a results file.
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
    threads = torch.get_num_threads() if threads is None else threads
    listed = ", ".join(f"{name} {version}" for name, version in versions.items() if name != "torch")
    return (
        f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, torch {torch.__version__} ({threads} threads), "
        f"{listed}" + (f"; run on {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}" if dated else "")
    )
