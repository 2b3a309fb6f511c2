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
        entries = yaml.safe_load(handle)  # the zoo's loader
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


def zoo_train_config(arguments: list[str]) -> tuple[list[str], str]:
    """
    What ``python -m sb3_qfunctional.zoo train ARGUMENTS`` hands RL Zoo's ``ExperimentManager``: the arguments, with
    this package's ``--conf-file`` added where the user gave none (``zoo.with_default_conf_file``), and the config
    file the zoo then reads (the given one, else its own ``hyperparams/{algo}.yml``). The compare tool decides with
    them whether the zoo will resume a run, so that it never deletes a folder the zoo would resume.
    """
    import rl_zoo3.exp_manager

    from sb3_qfunctional.zoo import conf_file_argument, train_algo, with_default_conf_file

    arguments = with_default_conf_file(list(arguments))
    conf_file = conf_file_argument(arguments)
    if conf_file is not None:
        return arguments, conf_file
    zoo_folder = Path(rl_zoo3.exp_manager.__file__).parent  # the zoo's own rule, as in ExperimentManager.__init__
    default_path = zoo_folder if (zoo_folder / "hyperparams").is_dir() else zoo_folder.parent
    return arguments, str(default_path / f"hyperparams/{train_algo(arguments)}.yml")


def matches(checkpoint: Checkpoint, identity: dict[str, Any]) -> bool:
    """Whether ``checkpoint``'s metadata holds every key of ``identity``, with the same value."""
    metadata = checkpoint.state.get("metadata", {})
    return all(key in metadata and metadata[key] == value for key, value in identity.items())


def resumable(checkpoint: Checkpoint, *identities: dict[str, Any]) -> bool:
    """Whether ``checkpoint`` was saved by a run that one of ``identities`` describes."""
    return any(matches(checkpoint, identity) for identity in identities)
