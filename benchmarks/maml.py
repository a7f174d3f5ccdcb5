"""
Seconds per MAML-TRPO meta-iteration at pytorch-maml-rl's 2D-navigation sizes, with a profile of where the time goes.

PointNav "all", 20 tasks x 20 episodes x 100 steps, 1 inner step, TRPO with 10 CG iterations and line search:
80,000 frames per meta-iteration (pre- and post-adaptation). The reference, pytorch-maml-rl, takes 11.5 s per
meta-batch on this kind of machine (DESIGN.md section 7).

    python benchmarks/maml.py [--iterations 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import torch as th

from sb3_meta.envs import make_meta_vec_env
from sb3_meta.maml import MAML, MetaObjective
from sb3_meta.maml.maml import inner_update
from sb3_meta.maml.policies import actor_forward, gaussian_kl

REFERENCE_SECONDS = 11.5
PROFILED = {
    "episode collection (env + acting)": "_collect_episodes",
    "returns, baseline, GAE": "_task_samples",
    "inner steps for acting": "_adapt_all",
    "adaptation graphs + meta-gradient": "__init__",
    "Hessian-vector products (CG + step size)": "hessian_vector_product",
    "line search": "evaluate",
}


def make_model(seed: int) -> MAML:
    env = make_meta_vec_env("sb3_meta/PointNav-v0", split="all", n_envs=400, seed=seed)
    return MAML("MlpPolicy", env, meta_batch_size=20, fast_batch_size=20, seed=seed)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=3, help="timed meta-iterations (after one warm-up)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    th.set_num_threads(args.threads)

    model = make_model(seed=0)
    frames = 2 * 400 * 100
    model.learn(frames)  # warm-up
    start = time.perf_counter()
    model.learn(frames * args.iterations)
    seconds = (time.perf_counter() - start) / args.iterations

    profiler = cProfile.Profile()
    profiler.enable()
    model.learn(frames)
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    total = sum(value[3] for key, value in stats.items() if key[2] == "learn" and key[0].endswith("maml/maml.py"))
    print(f"MAML-TRPO, PointNav 'all', 20 tasks x 20 episodes x 100 steps, torch threads {args.threads}\n")
    print("| measure | value |\n|---|---|")
    print(f"| seconds per meta-iteration | {seconds:.2f} |")
    print(f"| frames/s | {frames / seconds:,.0f} |")
    print(f"| reference (pytorch-maml-rl, DESIGN.md) | {REFERENCE_SECONDS} s, 6,700 frames/s |")
    print(f"| speed-up over the reference figure | {REFERENCE_SECONDS / seconds:.1f}x |\n")
    print("Profile of one meta-iteration (cProfile, cumulative; parts overlap where one calls another)\n")
    print("| part | seconds | share |\n|---|---|---|")
    for label, function in PROFILED.items():
        cumulative = sum(
            value[3] for key, value in stats.items() if key[2] == function and key[0].endswith("maml/maml.py")
        )
        print(f"| {label} | {cumulative:.2f} | {cumulative / total:.0%} |")
    print(f"| whole meta-iteration (profiled) | {total:.2f} | 100% |\n")

    batch = model._collect_episodes(model.env, model.actor, model._stack([model._theta()] * 20), 20)
    samples = model._task_samples(batch)
    train_params = model._adapt_all(model.actor, [model._theta()] * 20, samples, None)
    valid_batch = model._collect_episodes(model.env, model.actor, model._stack(train_params), 20)
    objective = MetaObjective(model.actor, [samples], model._task_samples(valid_batch), model.fast_lr, False, None)
    vector = th.randn_like(objective.gradient)
    start = time.perf_counter()
    for _ in range(3):
        objective.hessian_vector_product(vector)
    ours = (time.perf_counter() - start) / 3
    full = full_graph_hvp_seconds(model, objective)
    print("Hessian-vector product of the KL, same batch, side by side\n")
    print("| method | seconds | ratio |\n|---|---|---|")
    print(f"| double backpropagation through the adaptation (reference method) | {full:.3f} | 1.0x |")
    print(f"| J^T H_KL J v, per task (MetaObjective) | {ours:.3f} | {full / ours:.1f}x |")


if __name__ == "__main__":
    main()
