"""The user's files: YAML, JSON (written atomically) and checkpoints, read with errors that name the file."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pathlib
import secrets
import time
import zipfile
from collections.abc import Iterator
from typing import Any

import yaml

#: libyaml's safe loader where PyYAML was built with it (several times faster), PyYAML's own otherwise: the same data.
SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml(path: str | os.PathLike) -> Any:
    """
    Parse a YAML file (safe loader).

    :param path: the file
    :return: its content
    :raises FileNotFoundError: when it does not exist
    :raises ValueError: ``PATH:LINE:COLUMN: problem`` when it is not valid YAML
    """
    with open(path) as file:
        try:
            return yaml.load(file, Loader=SafeLoader)
        except yaml.MarkedYAMLError as error:
            mark = error.problem_mark or error.context_mark
            where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
            problem = error.problem or error.context or "not valid YAML"
            raise ValueError(f"{where}: malformed YAML: {problem}") from None
        except yaml.YAMLError as error:
            raise ValueError(f"{path}: malformed YAML: {error}") from None


def read_json(path: str | os.PathLike) -> Any:
    """
    Parse a JSON file.

    :raises ValueError: ``PATH:LINE:COLUMN: problem`` when it is not valid JSON (a truncated or corrupted file)
    """
    with open(path) as file:
        try:
            return json.load(file)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}:{error.lineno}:{error.colno}: corrupted JSON: {error.msg}") from None


def check_zip(path: str | os.PathLike) -> None:
    """
    :raises FileNotFoundError: when ``path`` does not exist
    :raises ValueError: naming the file when it is not a whole zip archive (a truncated or foreign checkpoint)
    """
    if not os.path.exists(path):
        raise FileNotFoundError(f"No checkpoint at {path}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not a checkpoint: not a zip archive (truncated, or another kind of file)")
    with zipfile.ZipFile(path) as archive:
        broken = archive.testzip()
    if broken is not None:
        raise ValueError(f"{path} is a corrupted checkpoint: its member {broken!r} fails its checksum")


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    """
    Write ``data`` as JSON so that a reader sees the old file or the whole new one, never a part: a temporary file in
    the same folder, flushed to disk, then renamed over ``path``. The file has the permissions of any file the
    process creates (its umask), as a plain ``open`` gives: ``tempfile.mkstemp``'s owner-only ones would hide a
    study's results from the other users of a shared folder.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(descriptor, "w") as file:
            json.dump(data, file, indent=1)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        pathlib.Path(temporary).unlink(missing_ok=True)
        raise


def make_folders(path: str | os.PathLike, attempts: int = 10) -> None:
    """
    ``mkdir -p`` that tolerates another process removing an empty parent meanwhile: a study's worker that finishes
    removes the shared ``running/`` folder once it is empty, which can happen between another worker's creating it
    and its job's folder in it (``Path.mkdir`` then raises ``FileNotFoundError``, or ``FileExistsError`` when the
    parent vanished between its existence and its ``is_dir`` check). Each attempt starts over.

    :param path: the folder
    :param attempts: how many times to try before the error is raised
    """
    path = pathlib.Path(path)
    for attempt in range(attempts):
        try:
            path.mkdir(parents=True, exist_ok=True)
            return
        except (FileNotFoundError, FileExistsError):
            if attempt == attempts - 1 or (path.exists() and not path.is_dir()):
                raise


@contextlib.contextmanager
def locked_folder(path: str | os.PathLike, wait: float = 0.0) -> Iterator[None]:
    """
    Hold the kernel's exclusive lock (``flock``) on a folder, created if missing, while the ``with`` block runs. The
    lock is on the folder itself, not on a file in it that could be deleted under its holder, and it dies with its
    process: a killed holder leaves nothing that blocks the next one. It dies with the process's last thread, which
    can outlive the main one by a moment (``/proc`` shows the process a zombie while another thread still exits).

    :param path: the folder
    :param wait: seconds to wait for another holder to let go (0: none)
    :raises BlockingIOError: when another process still holds it after ``wait`` seconds
    """
    path = pathlib.Path(path)
    make_folders(path)
    descriptor = os.open(path, os.O_RDONLY)
    try:
        deadline = time.monotonic() + wait
        while True:
            try:
                fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.05)
        try:
            yield
        finally:
            fcntl.flock(descriptor, fcntl.LOCK_UN)
    finally:
        os.close(descriptor)
