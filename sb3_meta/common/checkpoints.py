"""What a checkpoint records besides the weights: its algorithm, its meta-training env and its OOD calibration."""

from __future__ import annotations

import io
import json
import pathlib
import zipfile
from typing import Any

from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.files import check_zip
from sb3_meta.envs import describe_meta_vec_env

#: Key of the algorithm's class name in a saved checkpoint's data.
ALGORITHM_KEY = "meta_algorithm"
#: Key of the env a model was meta-trained on (``meta_env_record``) in a saved checkpoint's data.
ENV_KEY = "meta_training_env"
#: Key of the OOD calibration of ``mode="auto"`` (``calibrate_ood``) in a saved checkpoint's data.
CALIBRATION_KEY = "meta_ood_calibration"


def meta_env_record(env: VecEnv) -> dict[str, Any] | None:
    """
    What a checkpoint remembers of the env it was meta-trained on, so that it can build its adaptation envs alone:
    the env id, the split's name, the trials and the padding (JSON-safe).

    :param env: a VecEnv made by ``sb3_meta.envs.make_meta_vec_env``
    :return: ``{"env_id", "split", "episodes_per_trial", "pad_to"}``, or ``None`` for an env that is not of the suite
    """
    try:
        description = describe_meta_vec_env(env)
        split = env.get_attr("split", indices=[0])[0]
    except (AttributeError, ValueError):
        return None
    pad_to = description.get("pad_to")
    return {
        "env_id": description["env_id"],
        "split": split,
        "episodes_per_trial": description["episodes_per_trial"],
        "pad_to": None if pad_to is None else [int(size) for size in pad_to],
    }


def checkpoint_algorithm(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """
    The algorithm's name, read from the checkpoint's JSON ``data`` member alone: nothing in the file is unpickled
    (SB3's ``load`` unpickles the objects it holds, which only a trusted checkpoint may do).

    :param path: a checkpoint (a file object is read from its start and left where it was)
    :return: the sb3-meta algorithm that saved it, or ``None`` for a checkpoint of another package
    """
    if isinstance(path, io.BufferedIOBase):
        position = path.tell()
        try:
            path.seek(0)
            return _algorithm_of_zip(path, "the checkpoint file object")
        finally:
            path.seek(position)
    # SB3 appends ".zip" to a path without it: so does this check.
    path = pathlib.Path(path)
    path = path if path.exists() or path.suffix == ".zip" else path.parent / f"{path.name}.zip"
    check_zip(path)
    return _algorithm_of_zip(path, str(path))


def _algorithm_of_zip(file: pathlib.Path | io.BufferedIOBase, name: str) -> str | None:
    try:
        with zipfile.ZipFile(file) as archive:
            if "data" not in archive.namelist():
                raise ValueError(f"{name} is not an SB3 checkpoint: its zip has no 'data' member")
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{name} is not a readable SB3 checkpoint: {error}") from None
    algorithm = data.get(ALGORITHM_KEY) if isinstance(data, dict) else None
    return algorithm if isinstance(algorithm, str) else None


def check_checkpoint_algorithm(path: str | pathlib.Path | io.BufferedIOBase, expected: str) -> None:
    """Raise ``ValueError`` naming both algorithms if the checkpoint at ``path`` was not saved by ``expected``."""
    found = checkpoint_algorithm(path)
    if found == expected:
        return
    if found is None:
        raise ValueError(f"{path} is not an sb3-meta checkpoint (saved by another package); {expected}.load needs one")
    raise ValueError(f"{path} holds a {found} checkpoint, not {expected}: load it with {found}.load")
