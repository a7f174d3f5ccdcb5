"""
Seconds per MAML-TRPO meta-iteration at pytorch-maml-rl's 2D-navigation sizes, side by side with the TRPO step of the
previous version, with a profile of where the time goes.

PointNav "all", 20 tasks x 20 episodes x 100 steps, 1 inner step, TRPO with 10 CG iterations and line search:
80,000 frames per meta-iteration (pre- and post-adaptation). The reference, pytorch-maml-rl, takes 11.5 s per
meta-batch on this kind of machine.

Rows: "previous" is the TRPO step of commit 999a660 (sb3-contrib's solver, which starts from noise, and one more
product for the step size: 12 KL products; each by double backpropagation through the retained graphs of the inner-loss
and KL gradients, kept below as ``PreviousMetaObjective``); "previous products, CG from zero" keeps those products with
the current solver (10 products); "current" is ``MAML`` as it is (products on linearisations of the actor). Collection
and the inner steps for acting are the current ones in every row: the ratios are those of the TRPO step's changes.
Each model first learns one meta-iteration untimed, then the rows take turns for ``--rounds`` timed meta-iterations,
so that a varying load on the machine hits them alike; seconds per CPU second of this process are printed too: on a
machine shared with other jobs they vary less than wall-clock seconds.

    python benchmarks/speed/maml.py [--rounds 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch as th
from sb3_contrib.common.utils import conjugate_gradient_solver

from sb3_meta.envs import make_meta_vec_env
from sb3_meta.maml import MAML, MetaObjective
from sb3_meta.maml.losses import TaskSamples, inner_update, reinforce_loss
from sb3_meta.maml.objective import _flat
from sb3_meta.maml.policies import FunctionalActor, actor_forward, gaussian_kl, gaussian_log_prob

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

REFERENCE_SECONDS = 11.5
FRAMES = 2 * 400 * 100
PROFILED = {
    "episode collection (env + acting)": "_collect_episodes",
    "returns, baseline, GAE": "_task_samples",
    "inner steps for acting": "_adapt_all",
    "adaptation graphs + meta-gradient": "__init__",
    "Hessian-vector products (CG + step size)": "hessian_vector_product",
    "line search": "evaluate",
}
#: The files of MAML's own functions of those names (and ``learn``): the linearisations' namesakes are left out.
PROFILED_FILES = (
    "sb3_meta/maml/maml.py",
    "sb3_meta/maml/objective.py",
    "sb3_meta/maml/losses.py",
    "benchmarks/speed/maml.py",
)


def _requiring_grad(params: dict[str, th.Tensor]) -> dict[str, th.Tensor]:
    return {name: param.detach().requires_grad_() for name, param in params.items()}


class PreviousMetaObjective(MetaObjective):
    """
    The TRPO problem as the previous version (commit 999a660) computed it, kept as a baseline: per task, Hessian-vector
    products by double backpropagation through the retained graphs of the inner-loss gradient and of the KL gradient.
    """

    def __init__(
        self,
        actor: FunctionalActor,
        train_samples: Sequence[Sequence[TaskSamples]],
        valid_samples: Sequence[TaskSamples],
        fast_lr: float,
        first_order: bool,
        action_mask: th.Tensor | None,
    ) -> None:
        self.actor, self.train_samples, self.valid_samples = actor, train_samples, valid_samples
        self.fast_lr, self.first_order, self.action_mask = fast_lr, first_order, action_mask
        theta = {name: param.detach() for name, param in actor.parameter_dict().items()}
        self._shapes = [param.shape for param in theta.values()]
        self._names = list(theta)
        self._inner_graphs: list[list[tuple[tuple[th.Tensor, ...], tuple[th.Tensor, ...]]]] = []
        self._adapted: list[tuple[th.Tensor, ...]] = []
        self._kl_grads: list[tuple[th.Tensor, ...]] = []
        self._old: list[tuple[th.Tensor, th.Tensor, th.Tensor]] = []
        losses, gradient = [], th.zeros_like(_flat(list(theta.values())))
        with th.enable_grad():
            for task, samples in enumerate(valid_samples):
                params, graphs = theta, []
                for step_samples in train_samples:
                    leaves = _requiring_grad(params)
                    loss = reinforce_loss(actor, leaves, step_samples[task], action_mask)
                    grads = th.autograd.grad(loss, tuple(leaves.values()), create_graph=not first_order)
                    graphs.append((tuple(leaves.values()), grads))
                    params = {
                        name: (leaf - fast_lr * grad).detach()
                        for (name, leaf), grad in zip(leaves.items(), grads, strict=True)
                    }
                adapted = _requiring_grad(params)
                mean, log_std = actor_forward(actor, adapted, samples.observations)
                log_prob = gaussian_log_prob(mean, log_std, samples.actions, action_mask)
                old = (mean.detach(), log_std.detach(), log_prob.detach())
                surrogate = -(th.exp(log_prob - old[2]) * samples.advantages).mean()
                kl = gaussian_kl(mean, log_std, old[0], old[1], action_mask).mean()
                surrogate_grads = th.autograd.grad(surrogate, tuple(adapted.values()), retain_graph=True)
                self._kl_grads.append(th.autograd.grad(kl, tuple(adapted.values()), create_graph=True))
                self._inner_graphs.append(graphs if not first_order else [])
                self._adapted.append(tuple(adapted.values()))
                self._old.append(old)
                losses.append(surrogate.detach())
                gradient += _flat(self._transpose_jacobian_product(task, surrogate_grads)) / len(valid_samples)
        self.loss = float(th.stack(losses).mean())
        self.gradient = gradient

    def _inner_hvp(self, task: int, step: int, vector: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        leaves, grads = self._inner_graphs[task][step]
        return th.autograd.grad(grads, leaves, vector, retain_graph=True)

    def _jacobian_product(self, task: int, vector: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        for step in range(len(self._inner_graphs[task])):
            hessian_vector = self._inner_hvp(task, step, vector)
            vector = tuple(v - self.fast_lr * hv for v, hv in zip(vector, hessian_vector, strict=True))
        return vector

    def _transpose_jacobian_product(self, task: int, vector: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        for step in reversed(range(len(self._inner_graphs[task]))):
            hessian_vector = self._inner_hvp(task, step, vector)
            vector = tuple(v - self.fast_lr * hv for v, hv in zip(vector, hessian_vector, strict=True))
        return vector

    def hessian_vector_product(self, vector: th.Tensor, damping: float = 0.0) -> th.Tensor:
        product = th.zeros_like(vector)
        tangent = self._unflatten(vector)
        with th.enable_grad():
            for task in range(len(self.valid_samples)):
                adapted_tangent = self._jacobian_product(task, tangent)
                kl_hvp = th.autograd.grad(self._kl_grads[task], self._adapted[task], adapted_tangent, retain_graph=True)
                product += _flat(self._transpose_jacobian_product(task, kl_hvp))
        return product / len(self.valid_samples) + damping * vector

    def evaluate(self, theta: th.Tensor) -> tuple[float, float]:
        start = dict(zip(self._names, self._unflatten(theta), strict=True))
        losses, kls = [], []
        for task, samples in enumerate(self.valid_samples):
            params = start
            for step_samples in self.train_samples:
                leaves = _requiring_grad(params)
                loss = reinforce_loss(self.actor, leaves, step_samples[task], self.action_mask)
                grads = th.autograd.grad(loss, tuple(leaves.values()))
                params = {
                    name: leaf - self.fast_lr * grad for (name, leaf), grad in zip(leaves.items(), grads, strict=True)
                }
            with th.no_grad():
                mean, log_std = actor_forward(self.actor, params, samples.observations)
                old_mean, old_log_std, old_log_prob = self._old[task]
                log_prob = gaussian_log_prob(mean, log_std, samples.actions, self.action_mask)
                losses.append(-(th.exp(log_prob - old_log_prob) * samples.advantages).mean())
                kls.append(gaussian_kl(mean, log_std, old_mean, old_log_std, self.action_mask).mean())
        return float(th.stack(losses).mean()), float(th.stack(kls).mean())


class PreviousObjectiveMAML(MAML):
    meta_objective_class = PreviousMetaObjective


class PreviousMAML(PreviousObjectiveMAML):
    def _step_direction(self, objective: MetaObjective) -> tuple[th.Tensor, th.Tensor]:
        # sb3-contrib's solver starts from noise (one product), then the step size takes one product more.
        direction = conjugate_gradient_solver(
            lambda vector: objective.hessian_vector_product(vector, self.cg_damping),
            objective.gradient,
            max_iter=self.cg_max_steps,
        )
        return direction, direction @ objective.hessian_vector_product(direction, self.cg_damping)


ROWS: dict[str, type[MAML]] = {
    "previous": PreviousMAML,
    "previous products, CG from zero": PreviousObjectiveMAML,
    "current": MAML,
}


def make_model(algorithm: type[MAML], seed: int) -> MAML:
    env = make_meta_vec_env("sb3_meta/PointNav-v0", split="all", n_envs=400, seed=seed)
    return algorithm("MlpPolicy", env, meta_batch_size=20, fast_batch_size=20, seed=seed)


def measure(rounds: int, seed: int) -> tuple[dict[str, MAML], dict[str, list[float]], dict[str, list[float]]]:
    """:return: the models, and per row the wall and CPU seconds of each timed meta-iteration"""
    models = {name: make_model(algorithm, seed) for name, algorithm in ROWS.items()}
    wall: dict[str, list[float]] = {name: [] for name in models}
    cpu: dict[str, list[float]] = {name: [] for name in models}
    for model in models.values():
        model.learn(FRAMES)  # start-up, untimed
    for round_index in range(rounds):
        # Alternate the order, so that no row always runs right after the same other one.
        names = list(models) if round_index % 2 == 0 else list(reversed(models))
        for name in names:
            start, start_cpu = time.perf_counter(), time.process_time()
            models[name].learn(FRAMES)
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return models, wall, cpu


def profile_iteration(model: MAML) -> tuple[dict[str, float], float, int]:
    """:return: cumulative seconds of each profiled part of one meta-iteration, its total and its KL products"""
    profiler = cProfile.Profile()
    profiler.enable()
    model.learn(FRAMES)
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]

    def cumulative(function: str, column: int = 3) -> float:
        return sum(
            value[column] for key, value in stats.items() if key[2] == function and key[0].endswith(PROFILED_FILES)
        )

    parts = {label: cumulative(function) for label, function in PROFILED.items()}
    return parts, cumulative("learn"), int(cumulative("hessian_vector_product", column=1))


def full_graph_hvp_seconds(model: MAML, objective: MetaObjective, repeats: int = 3) -> float:
    """Seconds per Hessian-vector product by double backpropagation through the whole adaptation (as the reference)."""
    theta = model.actor.parameter_dict()
    kls = []
    for task, samples in enumerate(objective.valid_samples):
        adapted = inner_update(model.actor, theta, objective.train_samples[0][task], model.fast_lr, None, True)
        mean, log_std = actor_forward(model.actor, adapted, samples.observations)
        kls.append(gaussian_kl(mean, log_std, mean.detach(), log_std.detach()).mean())
    grads = th.autograd.grad(th.stack(kls).mean(), tuple(theta.values()), create_graph=True)
    flat = th.cat([grad.reshape(-1) for grad in grads])
    vector = th.randn_like(flat)
    start = time.perf_counter()
    for _ in range(repeats):
        th.autograd.grad(flat @ vector, tuple(theta.values()), retain_graph=True)
    return (time.perf_counter() - start) / repeats


def product_seconds(objectives: list[MetaObjective], vector: th.Tensor, repeats: int = 3) -> list[float]:
    """:return: seconds per Hessian-vector product of each objective, the objectives taking turns"""
    seconds = [0.0] * len(objectives)
    for _ in range(repeats):
        for index, objective in enumerate(objectives):
            start = time.perf_counter()
            objective.hessian_vector_product(vector)
            seconds[index] += (time.perf_counter() - start) / repeats
    return seconds


def median(values: list[float]) -> float:
    ordered = sorted(values)
    middle = len(ordered) // 2
    return ordered[middle] if len(ordered) % 2 else 0.5 * (ordered[middle - 1] + ordered[middle])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3, help="timed meta-iterations per row, the rows taking turns")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    models, wall, cpu = measure(args.rounds, args.seed)
    profiles = {name: profile_iteration(model) for name, model in models.items()}
    print(f"MAML-TRPO, PointNav 'all', 20 tasks x 20 episodes x 100 steps, torch threads {args.threads},")
    print(f"{args.rounds} timed meta-iterations per row, the rows taking turns (medians)\n")
    header = [
        "TRPO step",
        "s/iteration",
        "frames/s",
        "x previous",
        "CPU s/iteration",
        "x previous (CPU)",
        "KL products",
    ]
    base_wall, base_cpu = median(wall["previous"]), median(cpu["previous"])
    rows = []
    for name in models:
        seconds, cpu_seconds = median(wall[name]), median(cpu[name])
        cells = [name, f"{seconds:.2f}", f"{FRAMES / seconds:,.0f}", f"{base_wall / seconds:.2f}", f"{cpu_seconds:.2f}"]
        rows.append([*cells, f"{base_cpu / cpu_seconds:.2f}", str(profiles[name][2])])
    rows.append(["reference (pytorch-maml-rl)", str(REFERENCE_SECONDS), "6,700", "", "", "", "11"])
    print(markdown_table(header, rows))
    current = median(wall["current"])
    print(f"\nCurrent: {REFERENCE_SECONDS / current:.1f}x the reference figure's speed.\n")

    parts, total, _ = profiles["current"]
    print("Profile of one meta-iteration of the current step (cProfile, cumulative; parts overlap where one calls")
    print("another)\n")
    rows = [(label, f"{seconds:.2f}", f"{seconds / total:.0%}") for label, seconds in parts.items()]
    rows.append(("whole meta-iteration (profiled)", f"{total:.2f}", "100%"))
    print(markdown_table(["part", "seconds", "share"], rows) + "\n")

    model = models["current"]
    batch = model._collect_episodes(model.env, model.actor, model._stack([model._theta()] * 20), 20)
    samples = model._task_samples(batch)
    train_params = model._adapt_all(model.actor, [model._theta()] * 20, samples, None)
    valid_batch = model._collect_episodes(model.env, model.actor, model._stack(train_params), 20)
    valid = model._task_samples(valid_batch)
    previous = PreviousMetaObjective(model.actor, [samples], valid, model.fast_lr, False, None)
    objective = MetaObjective(model.actor, [samples], valid, model.fast_lr, False, None)
    vector = th.randn_like(objective.gradient)
    full = full_graph_hvp_seconds(model, objective)
    previous_seconds, ours = product_seconds([previous, objective], vector)
    product, previous_product = objective.hessian_vector_product(vector), previous.hessian_vector_product(vector)
    difference = float((product - previous_product).norm() / previous_product.norm())
    print("Hessian-vector product of the KL, same batch, side by side (current vs previous: relative difference")
    print(f"{difference:.1e}, float32)\n")
    rows = [
        ("double backpropagation through the adaptation (reference method)", f"{full:.3f}", "1.0x"),
        (
            "J^T H_KL J v, double backpropagation per task (previous)",
            f"{previous_seconds:.3f}",
            f"{full / previous_seconds:.1f}x",
        ),
        ("J^T G^T H_out G J v, linearised actor per task (MetaObjective)", f"{ours:.3f}", f"{full / ours:.1f}x"),
    ]
    print(markdown_table(["method", "seconds", "ratio"], rows))


if __name__ == "__main__":
    main()
