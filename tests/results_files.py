"""Helpers for the tests that read the benchmark scripts' results files."""

import csv
from pathlib import Path


def read_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a results CSV, as dicts of strings."""
    with open(path) as csv_file:
        return list(csv.DictReader(csv_file))
