"""Frames per second of VariBAD at the reference pointrobot settings, and where the time goes; prints a table.

    python benchmarks/speed/varibad.py [--rounds 8] [--threads 1] [--baseline REF] [--nn-gru] [--device cpu]
    python benchmarks/speed/varibad.py --profile "subsampled 50 x 50" --threads 1

SparsePointNav, trials of 3 episodes of 100 steps, 16 envs x 200 steps per update, 2 epochs of 8 minibatches,
3 VAE updates of 15 trials per PPO update (the package defaults), with the full ELBO (15 x 301 x 300 decoder passes
per VAE update) and with the ELBO subsampled 50 x 50. Every iteration updates (no pre-collection), so the figures are
those of steady training.

Each row runs in a process of its own: the code of this checkout, or with ``--baseline REF`` also the package as
committed at the git ref ``REF`` (``git archive`` into a temporary folder, first on the worker's ``PYTHONPATH``), so
that a change is measured against the code before it; ``x baseline`` is the ratio of a row's frames per second to the
baseline row of the same ELBO and threads. ``--nn-gru`` adds rows whose encoder runs torch's ``nn.GRU`` (the same
weights) instead of sb3_meta's ``GRU``. Each row first learns one update untimed (start-up), then the rows of a
thread count take turns for ``--rounds`` timed updates, one process working at a time, so that a varying load on a
shared machine hits them alike: quote the ratios of rows of one run, not absolute figures across runs. Frames per CPU
second (the worker process's CPU time, all its threads) vary less than wall-clock rates where other jobs take turns on
the cores.

On the CPU, a second table sets each row against its matrix products, recorded over one update after the start-up
(``ProductRecorder``: forward and backward, inside sb3_meta's own autograd functions too): per phase, their GFLOP and
the seconds the same products take alone, at their shapes with their operands in cache (``product_seconds``, after
each timed update, the least of the rounds), against the phase's seconds per update. "Roofline frames/s" is the rate
if every product ran at the best rate of a large product (``ROOFLINE_SHAPE``, measured after each timed update) and
nothing else took time; "products-alone frames/s" the rate if nothing but the products, at their own shapes, took
time. Both bound what the update's arithmetic allows on this machine.

``--profile ELBO`` runs that row of this checkout alone (the first of ``--threads``) under cProfile instead and prints
the functions that took the most time, with the time spent inside them and below.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
import tarfile
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import torch as th
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode

from sb3_meta.envs import make_meta_vec_env
from sb3_meta.varibad import VariBAD

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

#: The rows' ELBO settings: all terms and decode steps, or 50 of each per trial (the reference's MuJoCo setting).
ELBO_SUBSAMPLING: dict[str, dict[str, int]] = {"full": {}, "subsampled 50 x 50": {"elbo_terms": 50, "decode_steps": 50}}

#: Frames of one update: 16 envs x 200 steps.
FRAMES_PER_UPDATE = 16 * 200

#: The time shares of the table, as ``TimedVariBAD`` names them.
PHASES = ("collection", "PPO update and normalisers", "VAE updates")

#: The matrix product whose one-thread rate is the roofline: (m, k, n), large enough for the BLAS's best rate.
ROOFLINE_SHAPE = (1024, 1024, 1024)

#: The operands (left, right) of each matrix product as its aten op takes them; a vector is a one-column matrix.
PRODUCT_OPERANDS = {
    th.ops.aten.mm: lambda args: (args[0], args[1]),
    th.ops.aten.bmm: lambda args: (args[0], args[1]),
    th.ops.aten.mv: lambda args: (args[0], args[1][:, None]),
    th.ops.aten.addmm: lambda args: (args[1], args[2]),
    th.ops.aten.addmm_: lambda args: (args[1], args[2]),
    th.ops.aten.baddbmm: lambda args: (args[1], args[2]),
    th.ops.aten.addmv: lambda args: (args[1], args[2][:, None]),
    th.ops.aten.addmv_: lambda args: (args[1], args[2][:, None]),
}


class ProductRecorder(TorchDispatchMode):
    """
    Record the shape ``(batch, m, k, n)`` of every matrix product run under it (forward and backward, inside custom
    autograd functions too), under the phase named by ``phase``.
    """

    def __init__(self) -> None:
        super().__init__()
        self.phase = ""
        self.products: dict[str, list[tuple[int, int, int, int]]] = defaultdict(list)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        operands = PRODUCT_OPERANDS.get(func.overloadpacket)
        if operands is None:
            # An op made of others (torch.gru_cell): run its parts here, so that their products are recorded.
            with self:
                result = func.decompose(*args, **kwargs)
            if result is not NotImplemented:
                return result
            return func(*args, **kwargs)
        left, right = operands(args)
        batch = left.shape[0] if left.dim() == 3 else 1
        self.products[self.phase].append((batch, left.shape[-2], left.shape[-1], right.shape[-1]))
        return func(*args, **kwargs)


def product_flops(products: list[tuple[int, int, int, int]]) -> float:
    """:return: the floating-point operations of matrix products ``(batch, m, k, n)``"""
    return float(sum(2 * batch * m * k * n for batch, m, k, n in products))


def product_seconds(products: list[tuple[int, int, int, int]], calls_per_shape: int = 100) -> float:
    """
    :return: the seconds of the same products alone: for each shape, up to ``calls_per_shape`` of its products back
        to back on operands allocated beforehand, times its number of products over theirs; the products at their
        shapes with their operands in cache and nothing else between them
    """
    seconds = 0.0
    for shape, count in Counter(products).items():
        batch, m, k, n = shape
        left, right, out = th.randn(batch, m, k), th.randn(batch, k, n), th.empty(batch, m, n)
        th.bmm(left, right, out=out)  # warm-up
        calls = min(count, calls_per_shape)
        start = time.perf_counter()
        for _ in range(calls):
            th.bmm(left, right, out=out)
        seconds += (time.perf_counter() - start) * count / calls
    return seconds


class TimedVariBAD(VariBAD):
    """
    VariBAD that accumulates the wall time of collection, PPO update and VAE updates, and names the phase running to
    its ``recorder`` (a ``ProductRecorder``) when it has one.
    """

    def _setup_model(self) -> None:
        super()._setup_model()
        self.timings: dict[str, float] = defaultdict(float)
        self.recorder: ProductRecorder | None = None
        self.n_vae_updates = 0
        self._vae_time = 0.0

    def _timed(self, phase: str, run: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
        """Run ``run(*args, **kwargs)`` as ``phase``: :return: its result and its seconds"""
        outer = None if self.recorder is None else self.recorder.phase
        if self.recorder is not None:
            self.recorder.phase = phase
        start = time.perf_counter()
        try:
            return run(*args, **kwargs), time.perf_counter() - start
        finally:
            if self.recorder is not None:
                self.recorder.phase = outer

    def collect_rollouts(self, *args, **kwargs) -> bool:
        result, seconds = self._timed("collection", super().collect_rollouts, *args, **kwargs)
        self.timings["collection"] += seconds
        return result

    def train(self) -> None:
        self._vae_time = 0.0
        _, seconds = self._timed("PPO update and normalisers", super().train)
        self.timings["PPO update and normalisers"] += seconds - self._vae_time  # the VAE updates run inside

    def train_vae(self) -> None:
        if len(self.vae_buffer):
            self.n_vae_updates += self.vae_updates
        _, self._vae_time = self._timed("VAE updates", super().train_vae)
        self.timings["VAE updates"] += self._vae_time


def matmul_rate(repeats: int = 5) -> float:
    """:return: FLOP/s of the best of ``repeats`` ``ROOFLINE_SHAPE`` products with this process's torch threads"""
    m, k, n = ROOFLINE_SHAPE
    left, right, out = th.randn(m, k), th.randn(k, n), th.empty(m, n)
    th.mm(left, right, out=out)  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        th.mm(left, right, out=out)
        best = min(best, time.perf_counter() - start)
    return 2 * m * k * n / best


class Row(NamedTuple):
    """A row of the table: the code that runs (``"current"`` or a git ref), ELBO setting, encoder GRU, threads."""

    code: str
    elbo: str
    encoder_gru: str
    threads: int


def build(elbo: str, encoder_gru: str = "sb3_meta", device: str = "cpu") -> TimedVariBAD:
    """:return: the model of a row, after one untimed update"""
    env = make_meta_vec_env("sb3_meta/SparsePointNav-v0", n_envs=16, seed=0, episodes_per_trial=3)
    model = TimedVariBAD(
        "MlpVariBADPolicy", env, seed=0, vae_precollect_frames=0, device=device, **ELBO_SUBSAMPLING[elbo]
    )
    if encoder_gru == "nn.GRU":
        encoder = model.vae.encoder
        torch_gru = nn.GRU(encoder.gru.input_size, encoder.hidden_size).to(model.device)
        torch_gru.load_state_dict(encoder.gru.state_dict())
        encoder.gru = torch_gru
        model.vae_optimizer = th.optim.Adam(model.vae.parameters(), lr=model.vae_learning_rate)
    model.learn(FRAMES_PER_UPDATE)  # start-up, untimed
    model.timings.clear()
    model.n_vae_updates = 0
    return model


def record_products(model: TimedVariBAD) -> dict[str, list[tuple[int, int, int, int]]]:
    """:return: per phase, the matrix products of one update of ``model`` (which learns it)"""
    model.recorder = ProductRecorder()
    with model.recorder:
        model.learn(FRAMES_PER_UPDATE, reset_num_timesteps=False)
    products, model.recorder = model.recorder.products, None
    model.timings.clear()
    model.n_vae_updates = 0
    return products


def worker(elbo: str, encoder_gru: str, threads: int, device: str) -> None:
    """
    Build a row's model (on the CPU, recording the matrix products of one more update), then time one update per
    ``update`` line of stdin, answering a JSON line each; on the CPU the answer also has the matmul rate and the
    seconds of the recorded products alone per phase, measured after the update.
    """
    th.set_num_threads(threads)
    model = build(elbo, encoder_gru, device)
    products = record_products(model) if device == "cpu" else None
    print(json.dumps({"package": str(Path(sys.modules["sb3_meta"].__file__).parent)}), flush=True)
    for line in sys.stdin:
        if line.strip() != "update":
            break
        start, cpu_start = time.perf_counter(), time.process_time()
        model.learn(FRAMES_PER_UPDATE, reset_num_timesteps=False)
        seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
        report = {
            "seconds": seconds,
            "cpu_seconds": cpu_seconds,
            "timings": dict(model.timings),
            "n_vae_updates": model.n_vae_updates,
        }
        if products is not None:
            report["matmul_rate"] = matmul_rate()
            report["products"] = {
                phase: [product_flops(products[phase]), product_seconds(products[phase])] for phase in PHASES
            }
        print(json.dumps(report), flush=True)
        model.timings.clear()
        model.n_vae_updates = 0


def extract_package(ref: str, folder: str) -> None:
    """Write the ``sb3_meta`` package as committed at git ref ``ref`` into ``folder``."""
    repository = Path(__file__).resolve().parents[2]
    archive = subprocess.Popen(["git", "-C", str(repository), "archive", ref, "sb3_meta"], stdout=subprocess.PIPE)
    with tarfile.open(fileobj=archive.stdout, mode="r|") as tar:
        tar.extractall(folder, filter="data")
    if archive.wait() != 0:
        raise SystemExit(f"git archive {ref} failed: is {ref!r} a commit of {repository}?")


def start_worker(row: Row, device: str, baseline_folder: str | None) -> subprocess.Popen:
    """:return: the worker process of ``row``, started (its model is built once it answers)"""
    env = dict(os.environ)
    if row.code != "current":
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [baseline_folder, env.get("PYTHONPATH")]))
    command = [sys.executable, __file__, "--worker", row.elbo, row.encoder_gru, str(row.threads), "--device", device]
    return subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)


def read_answer(process: subprocess.Popen) -> dict:
    line = process.stdout.readline()
    if not line:
        raise SystemExit(f"A worker ended early (exit status {process.wait()}): see its error above")
    return json.loads(line)


def measure(rows: list[Row], rounds: int, device: str, baseline_folder: str | None) -> dict[Row, dict]:
    """
    Time one update of every row of a thread count in turn, ``rounds`` times, each row in its own process.

    :return: per row, the sums of its timed updates: wall seconds, CPU seconds of its process, time per phase, VAE
        updates; its package; on the CPU, its best matmul rate (FLOP/s) and per phase the FLOPs of the matrix products
        of an update and their least seconds alone
    """
    results: dict[Row, dict] = {}
    for threads in dict.fromkeys(row.threads for row in rows):
        workers = {row: start_worker(row, device, baseline_folder) for row in rows if row.threads == threads}
        try:
            totals = {
                row: {"seconds": 0.0, "cpu_seconds": 0.0, "timings": defaultdict(float), "n_vae_updates": 0}
                for row in workers
            }
            for row, process in workers.items():
                totals[row]["package"] = read_answer(process)["package"]
            for _ in range(rounds):
                for row, process in workers.items():
                    process.stdin.write("update\n")
                    process.stdin.flush()
                    answer = read_answer(process)
                    totals[row]["seconds"] += answer["seconds"]
                    totals[row]["cpu_seconds"] += answer["cpu_seconds"]
                    totals[row]["n_vae_updates"] += answer["n_vae_updates"]
                    for phase, seconds in answer["timings"].items():
                        totals[row]["timings"][phase] += seconds
                    if "products" in answer:  # the best rates of the rounds: the least disturbed by other load
                        total = totals[row]
                        total["matmul_rate"] = max(total.get("matmul_rate", 0.0), answer["matmul_rate"])
                        best = total.setdefault("products", answer["products"])
                        for phase, (flops, seconds) in answer["products"].items():
                            best[phase] = [flops, min(best[phase][1], seconds)]
            results.update(totals)
        finally:
            for process in workers.values():
                process.stdin.close()
                process.wait()
    return results


def print_table(results: dict[Row, dict], rounds: int) -> None:
    print(f"{rounds} timed updates of {FRAMES_PER_UPDATE:,} frames per row; rows of a thread count take turns")
    for row, total in results.items():
        print(f"- {row.code}: sb3_meta from {total['package']}")
    fps = {row: rounds * FRAMES_PER_UPDATE / total["seconds"] for row, total in results.items()}
    cpu_fps = {row: rounds * FRAMES_PER_UPDATE / total["cpu_seconds"] for row, total in results.items()}
    cells = []
    for row, total in results.items():
        baselines = [other for other in fps if other.code != "current" and other[1:] == row[1:]]
        ratio = f"{fps[row] / fps[baselines[0]]:.2f}" if baselines else "-"
        cpu_ratio = f"{cpu_fps[row] / cpu_fps[baselines[0]]:.2f}" if baselines else "-"
        shares = [f"{100 * total['timings'][phase] / total['seconds']:.0f}%" for phase in PHASES]
        per_update = total["timings"]["VAE updates"] / max(total["n_vae_updates"], 1)
        speeds = [f"{fps[row]:,.0f}", ratio, f"{cpu_fps[row]:,.0f}", cpu_ratio, f"{per_update:.3f}"]
        cells.append([row.code, row.elbo, row.encoder_gru, row.threads, *speeds, *shares])
    header = ["code", "ELBO", "encoder GRU", "torch threads", "frames/s", "x baseline", "frames / CPU s"]
    header += ["x baseline (CPU)", "s / VAE update", *PHASES]
    print(markdown_table(header, cells))
    if all("products" in total for total in results.values()):
        print_roofline(results, rounds)


def print_roofline(results: dict[Row, dict], rounds: int) -> None:
    """Print each row against its matrix products: their FLOPs, their time alone, and the floors they set."""
    print()
    print(
        f"Matrix products per update of {FRAMES_PER_UPDATE:,} frames: GFLOP, and seconds of the same products alone "
        f"over seconds of the phase; roofline: all FLOPs at the best rate of a {' x '.join(map(str, ROOFLINE_SHAPE))} "
        "product in the row's process"
    )
    cells = []
    for row, total in results.items():
        products = total["products"]
        phases = [
            f"{products[phase][0] / 1e9:.2f}: {products[phase][1]:.3f} s / {total['timings'][phase] / rounds:.3f} s"
            for phase in PHASES
        ]
        flops = sum(phase_flops for phase_flops, _ in products.values())
        alone = sum(seconds for _, seconds in products.values())
        speeds = [f"{FRAMES_PER_UPDATE * total['matmul_rate'] / flops:,.0f}", f"{FRAMES_PER_UPDATE / alone:,.0f}"]
        speeds.append(f"{rounds * FRAMES_PER_UPDATE / total['seconds']:,.0f}")
        rate = f"{total['matmul_rate'] / 1e9:.0f}"
        cells.append([row.code, row.elbo, row.encoder_gru, row.threads, rate, *phases, *speeds])
    header = ["code", "ELBO", "encoder GRU", "torch threads", "matmul GFLOP/s", *PHASES]
    header += ["roofline frames/s", "products-alone frames/s", "frames/s"]
    print(markdown_table(header, cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=8, help="timed updates of 3,200 frames per row")
    parser.add_argument("--threads", type=int, nargs="+", default=[1], help="torch threads of each row")
    parser.add_argument("--baseline", metavar="REF", help="add rows running the package as committed at this git ref")
    parser.add_argument("--nn-gru", action="store_true", help="add rows with torch's nn.GRU in the encoder")
    parser.add_argument("--device", default="cpu", help="torch device of the models (cpu, cuda)")
    parser.add_argument("--profile", choices=ELBO_SUBSAMPLING, help="profile this row instead of printing the table")
    parser.add_argument("--worker", nargs=3, metavar=("ELBO", "GRU", "THREADS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        elbo, encoder_gru, threads = args.worker
        worker(elbo, encoder_gru, int(threads), args.device)
        return
    if args.profile:
        th.set_num_threads(args.threads[0])
        model = build(args.profile, device=args.device)
        profiler = cProfile.Profile()
        profiler.runcall(model.learn, args.rounds * FRAMES_PER_UPDATE, reset_num_timesteps=False)
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(40)
        return
    codes = ["current"] + ([args.baseline] if args.baseline else [])
    encoders = ("sb3_meta", "nn.GRU") if args.nn_gru else ("sb3_meta",)
    rows = [
        Row(code, elbo, encoder, threads)
        for threads in args.threads
        for elbo in ELBO_SUBSAMPLING
        for encoder in encoders
        for code in codes
    ]
    with tempfile.TemporaryDirectory(prefix="varibad-baseline-") as folder:
        if args.baseline:
            extract_package(args.baseline, folder)
        results = measure(rows, args.rounds, args.device, folder if args.baseline else None)
    print_table(results, args.rounds)


if __name__ == "__main__":
    main()
