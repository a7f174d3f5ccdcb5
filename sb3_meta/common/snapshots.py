"""
Training that survives being killed: ``TrainingSnapshot`` writes the whole state of a ``learn`` call (the model with
its envs, buffers and optimisers, the callbacks, the random generators) at update boundaries, and a rerun of the same
call continues from the last one, bit for bit on CPU.
"""

from __future__ import annotations

import numbers
import os
import pickle
import random
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from sb3_meta.version import __version__

#: Seconds between snapshots by default: a snapshot of a preset writes in well under a second (``docs``), so that
#: this costs under 1% of a job's time.
DEFAULT_SNAPSHOT_SECONDS = 300.0

#: Attributes rebuilt by every ``learn`` call, or bound to the running process: not part of a snapshot.
_MODEL_EXCLUDED = frozenset({"_logger"})
_CALLBACK_EXCLUDED = frozenset({"locals", "globals"})

#: ``learn(total_timesteps, callbacks, reset_num_timesteps)``: one training call of a model.
LearnFunction = Callable[[int, list[BaseCallback], bool], Any]


class SnapshotError(RuntimeError):
    """A snapshot cannot be written (an env in another process) or belongs to another training."""


def _random_state() -> dict[str, Any]:
    state = {"torch": th.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    return state


def _set_random_state(state: dict[str, Any]) -> None:
    th.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])


def _excluded(obj: Any) -> frozenset[str]:
    return _CALLBACK_EXCLUDED if isinstance(obj, BaseCallback) else _MODEL_EXCLUDED


def _state(obj: Any) -> dict[str, Any]:
    return {key: value for key, value in vars(obj).items() if key not in _excluded(obj)}


def _describe(live: Sequence[Any]) -> list[str]:
    return [type(obj).__qualname__ for obj in live]


class _Pickler(cloudpickle.Pickler):
    """Pickles the live objects (the model, the callbacks) by reference: their states are restored into them."""

    def __init__(self, file: Any, live: Sequence[Any]) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self._live = {id(obj): index for index, obj in enumerate(live)}

    def persistent_id(self, obj: Any) -> int | None:
        return self._live.get(id(obj))


class _Unpickler(pickle.Unpickler):
    def __init__(self, file: Any, live: Sequence[Any]) -> None:
        super().__init__(file)
        self._live = live

    def persistent_load(self, pid: Any) -> Any:
        return self._live[pid]


class _HeaderUnpickler(pickle.Unpickler):
    """Reads a snapshot's header, plain numbers and strings, and refuses any class or function: a dry-run reads the
    headers of a study folder's snapshots, and that must not run what a snapshot could name."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"a snapshot header holds no {module}.{name}")


class _ResumedCallbacks(CallbackList):
    """
    The callbacks of a resumed training: they started before the snapshot, so the new ``learn`` call gives them its
    locals without starting them again (no second frame-0 evaluation, no second reset of a layer).
    """

    def _on_training_start(self) -> None:
        for callback in self.callbacks:
            callback.locals, callback.globals = self.locals, self.globals
            callback.num_timesteps = self.model.num_timesteps


class _SnapshotCallback(BaseCallback):
    """Writes the snapshot when a rollout starts (the weights and every buffer are between updates then)."""

    def __init__(self, snapshot: TrainingSnapshot, callbacks: Sequence[BaseCallback]) -> None:
        super().__init__()
        self.snapshot, self.callbacks = snapshot, list(callbacks)
        self._last = 0.0

    def _on_training_start(self) -> None:
        self._last = time.monotonic()

    def _on_rollout_start(self) -> None:
        # First in the callback list: the others' rollout-start work (an evaluation) is redone on resume, not saved.
        if time.monotonic() - self._last >= self.snapshot.every_seconds and self.model.num_timesteps > 0:
            self.snapshot.save(self.model, self.callbacks)
            self._last = time.monotonic()

    def _on_step(self) -> bool:
        return True


class TrainingSnapshot:
    """
    A resumable training: ``snapshot.learn(model, total_timesteps, callbacks)`` trains as ``model.learn`` does and
    writes, every ``every_seconds`` at the start of a rollout, the whole state of the training to ``path``
    (atomically: a kill leaves the previous snapshot or the new one). Called again after a kill, with a model and
    callbacks built as the first call's were, it restores that state into them and trains on to ``total_timesteps``:
    on CPU the curve and the final weights are those of an uninterrupted run.

    The snapshot holds the model (weights, optimisers, rollout and VAE buffers, normalisers, counters), its training
    env and every env the callbacks hold (MuJoCo's simulator state included), the callbacks' states (curves, the best
    return so far) and the random generators of torch, NumPy and Python. It needs envs that live in this process
    (``DummyVecEnv``, navigation's vectorised env), not a ``SubprocVecEnv``.

    :param path: the snapshot file (its folder is created)
    :param every_seconds: the least time between two snapshots; 0 writes one at every update
    """

    def __init__(self, path: str | os.PathLike, every_seconds: float = DEFAULT_SNAPSHOT_SECONDS) -> None:
        if not every_seconds >= 0:
            raise ValueError(f"every_seconds must be a non-negative number of seconds, got {every_seconds!r}")
        self.path = Path(path)
        self.every_seconds = float(every_seconds)
        # CPU time of the training: this attempt's since the snapshot was made, plus the earlier attempts' up to the
        # snapshot it resumes from.
        self._cpu_start, self._earlier_cpu_seconds = time.process_time(), 0.0
        #: whether ``restore`` (``learn``) resumed the training from the snapshot
        self.resumed = False
        # The budget of the training ``learn`` runs, recorded beside its frames so far (``recorded_progress``).
        self._total_timesteps: int | None = None

    @property
    def earlier_cpu_seconds(self) -> float:
        """The CPU time of the earlier attempts up to the snapshot the training resumed from (0 if it did not)."""
        return self._earlier_cpu_seconds

    def exists(self) -> bool:
        """Whether a snapshot has been written."""
        return self.path.exists()

    def remove(self) -> None:
        """Delete the snapshot (once the training's result is stored)."""
        self.path.unlink(missing_ok=True)

    def save(self, model: Any, callbacks: Sequence[BaseCallback]) -> None:
        """
        Write the state of ``model`` and ``callbacks`` and the random generators' (``learn`` calls it).

        :raises SnapshotError: when part of the state cannot be pickled (an env in a subprocess)
        """
        live = [model, *callbacks]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.")
        try:
            with os.fdopen(handle, "wb") as file:
                try:
                    state = [_state(obj) for obj in live]
                    cpu_seconds = self._earlier_cpu_seconds + time.process_time() - self._cpu_start
                    # A header of its own, readable without the live objects (``recorded_cpu_seconds``,
                    # ``recorded_progress``).
                    frames = getattr(model, "num_timesteps", None)
                    progress = (None if frames is None else int(frames), self._total_timesteps)
                    pickle.dump((__version__, float(cpu_seconds), *progress), file)
                    _Pickler(file, live).dump((_describe(live), state, _random_state()))
                except (pickle.PicklingError, TypeError, AttributeError) as error:
                    raise SnapshotError(
                        f"Cannot snapshot the training of {type(model).__name__}: {error}. Every part of it must "
                        "pickle: callbacks without open files or threads, envs in this process (DummyVecEnv), "
                        "not a SubprocVecEnv"
                    ) from error
                file.flush()
                os.fsync(file.fileno())
            os.replace(temporary, self.path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise

    def restore(self, model: Any, callbacks: Sequence[BaseCallback]) -> bool:
        """
        Restore the snapshot into ``model`` and ``callbacks`` (built as those of the training that wrote it) and into
        the random generators.

        :return: whether there was a snapshot; an unreadable one is reported and ignored (the training starts over)
        :raises SnapshotError: when the snapshot is of another model or other callbacks
        """
        if not self.path.exists():
            return False
        live = [model, *callbacks]
        try:
            with open(self.path, "rb") as file:
                version, cpu_seconds = _Unpickler(file, live).load()[:2]
                if version == __version__:
                    described, states, random_state = _Unpickler(file, live).load()
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError, TypeError) as error:
            warnings.warn(f"{self.path}: unreadable snapshot ({error}); the training starts over", stacklevel=2)
            return False
        if version != __version__:
            # Another version's objects may lack attributes this one sets, or mean other things by them.
            warnings.warn(
                f"{self.path}: a snapshot of sb3-meta {version}, not {__version__}; the training starts over",
                stacklevel=2,
            )
            return False
        if described != _describe(live):
            raise SnapshotError(
                f"{self.path} is a snapshot of {', '.join(described)}, not of {', '.join(_describe(live))}: another "
                "training's (remove it to start over)"
            )
        for obj, state in zip(live, states, strict=True):
            # The live object's own logger or learn() locals stay; everything else is the snapshot's.
            kept = {key: value for key, value in vars(obj).items() if key in _excluded(obj)}
            vars(obj).clear()
            vars(obj).update(state)
            vars(obj).update(kept)
        _set_random_state(random_state)
        self._earlier_cpu_seconds = float(cpu_seconds)
        self.resumed = True
        return True

    def _header(self) -> tuple | None:
        """:return: the snapshot's header (version, CPU seconds, then frames and budget), ``None`` where none reads"""
        try:
            with open(self.path, "rb") as file:
                header = _HeaderUnpickler(file).load()
        except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError):
            return None
        return header if isinstance(header, tuple) and len(header) >= 2 else None

    def recorded_cpu_seconds(self) -> float | None:
        """
        :return: the CPU time of the training when its snapshot was written, summed over the attempts up to it (each
            counted from the construction of its ``TrainingSnapshot``, in its process); ``None`` without a readable
            snapshot of this version
        """
        header = self._header()
        return float(header[1]) if header is not None and header[0] == __version__ else None

    def recorded_progress(self) -> float | None:
        """
        :return: the share of the training's budget done when its snapshot was written (its frames over the budget
            of ``learn``), from 0 to 1; ``None`` without a readable snapshot of this version that records both
        """
        header = self._header()
        if header is None or header[0] != __version__ or len(header) < 4:
            return None
        frames, total = header[2:4]
        if not isinstance(frames, numbers.Real) or not isinstance(total, numbers.Real) or not total > 0:
            return None
        return min(max(float(frames) / float(total), 0.0), 1.0)

    def learn(
        self,
        model: Any,
        total_timesteps: int,
        callbacks: Sequence[BaseCallback] = (),
        learn: LearnFunction | None = None,
        progress_bar: bool = False,
    ) -> bool:
        """
        Train ``model`` for ``total_timesteps`` frames counted from the start of this training, resuming from the
        snapshot if there is one.

        :param model: the model, built (and seeded) as the interrupted training's was
        :param total_timesteps: the training's budget
        :param callbacks: its callbacks, built as the interrupted training's were
        :param learn: ``learn(total_timesteps, callbacks, reset_num_timesteps)`` (``None``: ``model.learn``)
        :param progress_bar: with the default ``learn``, show a progress bar
        :return: whether the training resumed from a snapshot
        """
        if learn is None:

            def learn(total: int, given: list[BaseCallback], reset: bool) -> Any:
                return model.learn(total, callback=given, reset_num_timesteps=reset, progress_bar=progress_bar)

        self._total_timesteps = int(total_timesteps)
        resumed = self.restore(model, callbacks)
        saver = _SnapshotCallback(self, callbacks)
        if resumed:
            # learn(reset_num_timesteps=False) counts on from the restored frame counter to the same budget.
            learn(total_timesteps - model.num_timesteps, [saver, _ResumedCallbacks(list(callbacks))], False)
        else:
            learn(total_timesteps, [saver, *callbacks], True)
        return resumed
