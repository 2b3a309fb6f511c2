"""
What makes two training runs the same run, for resuming a killed one (``experiment_manager``) and for reusing a
finished one (``compare``): the ``train`` command line, the package version, and the YAML entry that RL Zoo trains
the env with. Only that entry counts, not the whole file, so that adding or editing another env's entry leaves both
the finished runs and the checkpoints of runs in progress valid.
"""

import hashlib
import json
from pathlib import Path
from typing import Any

from sb3_qfunctional.common.checkpoints import Checkpoint


def file_digest(path: Path) -> str:
    """The hash (16 hex digits) of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def yaml_entry_digest(yaml_file: Path, env_id: str) -> str:
    """
    The hash (16 hex digits) of the entry of ``yaml_file`` that RL Zoo trains ``env_id`` with: the env's own entry,
    else ``default`` (the zoo's rule). ``"none"`` when the file does not exist; the whole file's hash when it has
    neither entry (the zoo then stops with its own error), or is not a YAML file (a Python ``--conf-file``).
    """
    if not yaml_file.is_file():
        return "none"
    if yaml_file.suffix not in (".yml", ".yaml"):
        return file_digest(yaml_file)
    import yaml

    with open(yaml_file) as handle:
        entries = yaml.load(handle, Loader=yaml.UnsafeLoader)  # the zoo's loader (entries may hold python tags)
    entry = next((entries[key] for key in (env_id, "default") if isinstance(entries, dict) and key in entries), None)
    if entry is None:
        return file_digest(yaml_file)
    text = json.dumps(entry, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_identity(command: list[str], config: str | None, env_id: str) -> dict[str, Any]:
    """
    What a checkpoint must have been saved by to be resumed: the ``train`` command line (the arguments after
    ``train``), the digest of the YAML entry the env is trained with (``None`` without a ``--conf-file``), and the
    package version.
    """
    from sb3_qfunctional import __version__

    digest = yaml_entry_digest(Path(config), env_id) if config and Path(config).is_file() else None
    return {"command": list(command), "conf_entry_sha256": digest, "sb3_qfunctional": __version__}


def legacy_run_identity(command: list[str], config: str | None) -> dict[str, Any]:
    """
    The identity that older checkpoints carry (saved before ``run_identity`` hashed the entry): the whole YAML file's
    digest. Such a checkpoint still resumes while its file is unchanged.
    """
    from sb3_qfunctional import __version__

    digest = file_digest(Path(config)) if config and Path(config).is_file() else None
    return {"command": list(command), "conf_sha256": digest, "sb3_qfunctional": __version__}


def resumable(checkpoint: Checkpoint, *identities: dict[str, Any]) -> bool:
    """Whether ``checkpoint`` was saved by a run that one of ``identities`` describes."""
    metadata = checkpoint.state.get("metadata", {})
    return any(all(metadata.get(key) == value for key, value in identity.items()) for identity in identities)
