"""Argument checks shared by the package: a clear ``ValueError`` instead of a traceback from deep inside torch."""

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np


def check_positive_int(name: str, value: Any) -> int:
    """Return ``value`` as an ``int`` if it is a positive integer (numpy integers included), else raise a ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_finite_number(name: str, value: Any, minimum: float | None = None, strictly: bool = False) -> float:
    """
    Return ``value`` as a ``float`` if it is a finite real number (not a bool), at least ``minimum``
    (or above it when ``strictly``), else raise a ``ValueError``.
    """
    valid = not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating) and math.isfinite(value)
    if valid and minimum is not None:
        valid = value > minimum if strictly else value >= minimum
    if not valid:
        bound = "" if minimum is None else f" {'>' if strictly else '>='} {minimum:g}"
        raise ValueError(f"{name} must be a finite number{bound}, got {value!r}")
    return float(value)


def check_bool(name: str, value: Any) -> bool:
    """Return ``value`` if it is a ``bool`` (numpy booleans included), else raise a ``ValueError``."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of the names ``choices``, else raise a ``ValueError`` that lists them."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(repr(choice) for choice in choices)}, got {value!r}")
    return value


def _is_library_frame(filename: str) -> bool:
    """Whether a frame's file is this package's or Stable-Baselines3's (which builds the policy for an algorithm)."""
    import stable_baselines3

    folders = (Path(__file__).resolve().parent.parent, Path(stable_baselines3.__file__).resolve().parent)
    path = Path(filename).resolve()
    return any(path.is_relative_to(folder) for folder in folders)


def user_stacklevel() -> int:
    """
    The ``stacklevel`` that makes a ``warnings.warn`` in the calling function point at the first frame outside this
    package and Stable-Baselines3: the user's line, however deep (algorithm, base class, SB3's set-up, the policy)
    the warning is made.
    """
    frame, level = sys._getframe(1), 1  # the function about to warn is level 1
    while frame.f_back is not None and _is_library_frame(frame.f_code.co_filename):
        frame, level = frame.f_back, level + 1
    return level
