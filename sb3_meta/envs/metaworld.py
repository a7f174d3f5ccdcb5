"""
Meta-World's meta-learning benchmarks as meta-envs (``pip install 'sb3-meta[metaworld]'``): ML1, one task family
with the benchmark's 50 train goals and 50 test goals, and ML10, ten train families and five held-out test families.
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import pickle
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from sb3_meta.envs.meta_env import MetaEnv
from sb3_meta.envs.tasks import GoalSet, TaskSpace

# Meta-World hides the goal as three constant zeros of the observation, a box of zero width, which gymnasium's checker
# points out at every gym.make; it is true and harmless.
warnings.filterwarnings("ignore", message=".*maximum and minimum values are equal", module="gymnasium")

#: Steps of a Meta-World episode (the benchmark's ``max_path_length``).
METAWORLD_EPISODE_STEPS = 500
#: The benchmark's default seed: ``metaworld.ML1(env_name, seed=s)`` draws its train goals with ``s`` and its test goals
#: with ``s + 1``, ``metaworld.ML10(seed=s)`` both with ``s``; a fixed seed gives every run the same splits.
BENCHMARK_SEED = 0
#: Size of an ML10 task: the family's index, then its goal vector (``rand_vec``: 3 or 6 numbers) padded with zeros.
ML10_TASK_SIZE = 7
#: The ML1 family of an env made without one.
DEFAULT_ML1_FAMILY = "reach-v3"


def import_metaworld() -> Any:
    """:return: the ``metaworld`` module; ``ImportError`` saying how to install it"""
    try:
        import metaworld
    except ImportError as error:
        raise ImportError(
            "Meta-World's envs need the metaworld package: pip install 'sb3-meta[metaworld]' (metaworld 3.1.1)"
        ) from error
    return metaworld


def ml1_families() -> list[str]:
    """:return: the task families ML1 accepts (``metaworld.ML1.ENV_NAMES``: the v3 envs)"""
    return list(import_metaworld().ML1.ENV_NAMES)


class BenchmarkGoals(NamedTuple):
    """
    The goals of a Meta-World benchmark's splits, as ``metaworld.ML1`` or ``metaworld.ML10`` draws them.

    :param train: family -> its train goals (``rand_vec`` of each train task, in the benchmark's order)
    :param test: family -> its test goals
    :param arguments: the keyword arguments of its tasks besides the goal and the class (``partially_observable``)
    """

    train: dict[str, np.ndarray]
    test: dict[str, np.ndarray]
    arguments: dict[str, Any]


def goals_cache_folder() -> Path:
    """:return: where drawn benchmark goals are kept: ``$SB3_META_CACHE``, else ``$XDG_CACHE_HOME/sb3_meta``"""
    if os.environ.get("SB3_META_CACHE"):
        return Path(os.environ["SB3_META_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sb3_meta"


def _draw_goals(benchmark: str, seed: int) -> BenchmarkGoals:
    metaworld = import_metaworld()
    if benchmark == "ML10":
        built = metaworld.ML10(seed=seed)
    else:
        if benchmark not in metaworld.ML1.ENV_NAMES:
            raise ValueError(
                f"Unknown Meta-World task family {benchmark!r}; accepted: {', '.join(metaworld.ML1.ENV_NAMES)}"
            )
        built = metaworld.ML1(benchmark, seed=seed)
    arguments = pickle.loads(built.train_tasks[0].data)
    return BenchmarkGoals(
        {family: _rand_vecs(built.train_tasks, family) for family in built.train_classes},
        {family: _rand_vecs(built.test_tasks, family) for family in built.test_classes},
        {key: value for key, value in arguments.items() if key not in ("rand_vec", "env_cls")},
    )


@functools.cache
def benchmark_goals(benchmark: str, seed: int = BENCHMARK_SEED) -> BenchmarkGoals:
    """
    The splits of ``metaworld.ML1(benchmark, seed=seed)`` (``benchmark`` a task family) or ``metaworld.ML10(seed=seed)``
    (``benchmark="ML10"``). Drawing them builds every body and resets it 50 times per split (2 s for ML1, 20 s for ML10
    on one core), so they are drawn once per installed Meta-World version and kept in ``goals_cache_folder()``: the same
    Meta-World and seed draw the same goals.

    :param benchmark: a task family of ML1 (``ml1_families()``), or ``"ML10"``
    :param seed: the benchmark's seed
    """
    import_metaworld()
    version = importlib.metadata.version("metaworld")
    path = goals_cache_folder() / f"metaworld-{version}-{benchmark}-seed{seed}.pkl"
    if path.exists():
        with open(path, "rb") as file:
            return BenchmarkGoals(*pickle.load(file))
    goals = _draw_goals(benchmark, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(temporary, "wb") as file:
        pickle.dump(tuple(goals), file)
    os.replace(temporary, path)
    return goals


def _rand_vecs(tasks: Sequence[Any], family: str) -> np.ndarray:
    # A Meta-World task is its family's name and pickled keyword arguments, whose rand_vec places the goal (and the
    # object where there is one).
    return np.array([pickle.loads(task.data)["rand_vec"] for task in tasks if task.env_name == family])


def _env_class(family: str) -> type:
    return import_metaworld().env_dict.ALL_V3_ENVIRONMENTS[family]


class _MetaWorldEnv(MetaEnv, gym.Env):
    """
    What ML1 and ML10 share: the simulator of the current task's family (built when a task of another family is set),
    the task set on it with Meta-World's ``set_task``, ``info["success"]`` (the step's success flag) and
    ``info["is_success"]`` (whether the episode has succeeded so far: at its end, the episode's success, SB3's
    convention).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def _setup(self, classes: dict[str, type], template: dict[str, Any]) -> None:
        # classes: family -> its Meta-World env class; template: the keyword arguments of a benchmark task
        self._classes = classes
        self._template = template
        self._body: Any = None
        self._body_family: str | None = None
        self._goal_on: tuple[str, bytes] | None = None
        self._succeeded = False
        # Every family has the same spaces (39 observations, 4 actions): those of the first task's body.
        family, _ = self._family_and_goal(self._task)
        body = self._family_body(family)
        self.observation_space = body.observation_space
        self.action_space = body.action_space

    def _family_body(self, family: str) -> Any:
        """:return: the body of ``family``, built in place of the current one if it is of another family"""
        if family != self._body_family:
            # One body at a time: a Sawyer body holds about 21 MB of MuJoCo data, and a MAML batch of 200 ML10 envs
            # keeping all 15 would take 60 GB. Building one takes a fraction of a second, once per task change.
            if self._body is not None:
                self._body.close()
            self._body, self._body_family, self._goal_on = self._classes[family](), family, None
        return self._body

    def _family_and_goal(self, task: np.ndarray) -> tuple[str, np.ndarray]:
        """:return: the task family and the goal vector (``rand_vec``) of ``task``"""
        raise NotImplementedError

    def _set_goal(self) -> Any:
        family, goal = self._family_and_goal(self._task)
        body = self._family_body(family)
        key = (family, goal.tobytes())
        if self._goal_on != key:
            task = import_metaworld().Task
            arguments = {**self._template, "rand_vec": goal, "env_cls": self._classes[family]}
            body.set_task(task(env_name=family, data=pickle.dumps(arguments)))
            self._goal_on = key
        return body

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._reset_task(options)
        # With its goal set, a Meta-World env's reset draws nothing: the start state is the body's.
        obs, info = self._set_goal().reset()
        self._succeeded = False
        info["task"] = self._task.copy()
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self._body.step(np.asarray(action, dtype=np.float32))
        info["success"] = bool(info["success"])
        self._succeeded = self._succeeded or info["success"]
        info["is_success"] = self._succeeded
        info["task"] = self._task.copy()
        return obs, float(reward), bool(terminated), bool(truncated), info

    def set_task(self, task: np.ndarray | Sequence[float]) -> None:
        super().set_task(task)
        self._set_goal()

    def fix_task(self, task: np.ndarray | Sequence[float] | None) -> None:
        super().fix_task(task)
        if task is not None:
            self._set_goal()

    def close(self) -> None:
        self._body.close()

    # Pickled with the simulator's full integration state (positions, velocities, controls, mocap, time), the rest of
    # the body's attributes as they are, and without MuJoCo's model, data and renderer (21 MB each for the Sawyer
    # arm): unpickling builds the body afresh and restores that state, so that a training snapshot continues the
    # running episodes. (Meta-World's own pickling keeps the model and data and restores the mocap alone.)
    def __getstate__(self) -> dict[str, Any]:
        import mujoco

        body, spec = self._body, mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(body.model, spec))
        mujoco.mj_getState(body.model, body.data, physics, spec)
        attributes = {
            key: _DataView.of(value, body.data) or value
            for key, value in vars(body).items()
            if key not in _SIMULATOR_ATTRIBUTES
        }
        placed = {name: getattr(body.model, name).copy() for name in _PLACED_MODEL_FIELDS}
        return {**self.__dict__, "_body": (attributes, placed, physics)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        import mujoco

        attributes, placed, physics = state["_body"]
        body = state["_classes"][state["_body_family"]]()
        body.__dict__.update(
            {key: item.on(body.data) if isinstance(item, _DataView) else item for key, item in attributes.items()}
        )
        for name, value in placed.items():
            getattr(body.model, name)[:] = value
        mujoco.mj_setState(body.model, body.data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
        self.__dict__.update({**state, "_body": body})


class _DataView(NamedTuple):
    """
    An attribute of a Meta-World body that is a view into MuJoCo's data (``init_left_pad`` is ``data.xpos``'s row of
    the pad, live as the simulation runs), pickled as where it points so that it is a live view again after.
    """

    field: str
    offset: int
    shape: tuple[int, ...]

    @classmethod
    def of(cls, value: Any, data: Any) -> _DataView | None:
        """:return: where ``value`` points into ``data``, or ``None`` if it is no view of it"""
        if not isinstance(value, np.ndarray) or value.base is None:
            return None
        for field in dir(data):
            array = getattr(data, field, None) if not field.startswith("_") else None
            if isinstance(array, np.ndarray) and array.size and np.shares_memory(value, array):
                start = value.__array_interface__["data"][0] - array.__array_interface__["data"][0]
                return cls(field, start // array.itemsize, value.shape)
        return None

    def on(self, data: Any) -> np.ndarray:
        """:return: the same view into another MuJoCo data"""
        size = int(np.prod(self.shape))
        return getattr(data, self.field).reshape(-1)[self.offset : self.offset + size].reshape(self.shape)


#: A Meta-World body's attributes that hold MuJoCo's simulator, rebuilt when an env is unpickled.
_SIMULATOR_ATTRIBUTES = frozenset({"model", "data", "mujoco_renderer"})
#: The model's fields that Meta-World's resets move (goal and object placements), restored on unpickling.
_PLACED_MODEL_FIELDS = ("body_pos", "body_quat", "site_pos", "site_quat", "geom_pos", "geom_quat")


class MetaWorldML1Env(_MetaWorldEnv):
    """
    One ML1 task family of Meta-World (v3 bodies; the goal hidden from the observation, as the benchmark has it). The
    task is the family's goal vector (``rand_vec``: the goal's position and, where the family has one, the object's),
    drawn from the split at every reset unless the env is pinned. Episodes last 500 steps; rewards are Meta-World's
    (0 to 10 per step).

    The splits are the benchmark's own goals, ``metaworld.ML1(env_name, seed=benchmark_seed)``'s ``train_tasks``
    (``"train"``) and ``test_tasks`` (``"test"``), set with ``set_task``. ``"FAMILY:train"`` and ``"FAMILY:test"``
    name a family's split directly (``split="push-v3:test"``), as a study's conditions do; ``split`` reads so after
    construction either way.

    :param split: ``"train"``, ``"test"``, ``"FAMILY:train"``, ``"FAMILY:test"``, or a ``TaskSpace`` of goal vectors
    :param task: pin the env to this goal vector
    :param env_name: the task family (``metaworld.ML1.ENV_NAMES``; default ``"reach-v3"``, or the split's family)
    :param benchmark_seed: the seed of the benchmark's goals
    """

    def __init__(
        self,
        split: str | TaskSpace = "train",
        task: Sequence[float] | np.ndarray | None = None,
        env_name: str | None = None,
        benchmark_seed: int = BENCHMARK_SEED,
    ) -> None:
        # A split names its family ("push-v3:test"), as does a goal set of one (an env described and made again).
        name = split if isinstance(split, str) else split.name if isinstance(split, GoalSet) else ""
        family = env_name
        if ":" in name:
            named = name.partition(":")[0]
            if family is not None and family != named:
                raise ValueError(f"Split {split!r} is of task family {named!r}, but env_name is {family!r}")
            family = named
        self.env_name = family or DEFAULT_ML1_FAMILY
        self.benchmark_seed = int(benchmark_seed)
        goals = benchmark_goals(self.env_name, self.benchmark_seed)
        train = GoalSet(f"{self.env_name}:train", goals.train[self.env_name])
        test = GoalSet(f"{self.env_name}:test", goals.test[self.env_name])
        self.splits = {"train": train, "test": test, train.name: train, test.name: test}
        self._init_task(split, task)
        if self.split in ("train", "test"):
            # The family's own name of the split, so that a checkpoint's record of it makes this family's env again.
            self.split = f"{self.env_name}:{self.split}"
        self._setup({self.env_name: _env_class(self.env_name)}, goals.arguments)
        self._set_goal()

    def _family_and_goal(self, task: np.ndarray) -> tuple[str, np.ndarray]:
        return self.env_name, np.asarray(task, dtype=np.float64)


class MetaWorldML10Env(_MetaWorldEnv):
    """
    Meta-World's ML10: ten task families to meta-train on (``"train"``: reach, push, pick-place, door-open,
    drawer-close, button-press-topdown, peg-insert-side, window-open, sweep, basketball) and five held out
    (``"test"``: drawer-open, door-close, shelf-place, sweep-into, lever-pull), 50 goals each, from
    ``metaworld.ML10(seed=benchmark_seed)``. Every family has the same 39 observations and 4 actions, so no padding is
    needed; the observation does not say which family a task is of.

    A task is ``[family index, goal vector padded to 6]`` (``ML10_TASK_SIZE``), the index in ``families``: the train
    families first, then the test ones. Episodes last 500 steps.

    :param split: ``"train"``, ``"test"``, or a ``TaskSpace`` of tasks
    :param task: pin the env to this task
    :param benchmark_seed: the seed of the benchmark's goals
    """

    def __init__(
        self,
        split: str | TaskSpace = "train",
        task: Sequence[float] | np.ndarray | None = None,
        benchmark_seed: int = BENCHMARK_SEED,
    ) -> None:
        self.benchmark_seed = int(benchmark_seed)
        goals = benchmark_goals("ML10", self.benchmark_seed)
        self.families = [*goals.train, *goals.test]
        self._goal_sizes = {family: vectors.shape[1] for family, vectors in {**goals.train, **goals.test}.items()}
        self.splits = {
            "train": GoalSet("ML10:train", self._tasks(goals.train)),
            "test": GoalSet("ML10:test", self._tasks(goals.test)),
        }
        self._init_task(split, task)
        self._setup({family: _env_class(family) for family in self.families}, goals.arguments)
        self._set_goal()

    def _tasks(self, goals: dict[str, np.ndarray]) -> np.ndarray:
        rows = np.zeros((sum(len(vectors) for vectors in goals.values()), ML10_TASK_SIZE))
        start = 0
        for family, vectors in goals.items():
            rows[start : start + len(vectors), 0] = self.families.index(family)
            rows[start : start + len(vectors), 1 : 1 + vectors.shape[1]] = vectors
            start += len(vectors)
        return rows

    def _family_and_goal(self, task: np.ndarray) -> tuple[str, np.ndarray]:
        index = round(float(task[0]))
        if not 0 <= index < len(self.families) or index != task[0]:
            raise ValueError(f"ML10 task {task!r} must start with a family index in 0..{len(self.families) - 1}")
        family = self.families[index]
        return family, np.asarray(task[1 : 1 + self._goal_sizes[family]], dtype=np.float64)
