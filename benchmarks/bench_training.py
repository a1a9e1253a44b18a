"""Benchmark: time per training step of the registered ensemble's architecture, with
torch's fused Adam (what ``surrogate train`` uses) and with its per-parameter loop.

Run: python benchmarks/bench_training.py [--threads 1,2] [--repeat 8] [--steps 100]
                                        [--hidden 128,128,128,128,128] [--members 5]

Each block is one call of ``surrogate.train._train_epoch`` (the training loop's epoch:
each member's shuffle, its own 128 rows per step, the L1 loss of ``_loss_function``,
backward, Adam, the cosine schedule) on ``--steps`` x 128 random rows. The two optimisers
are alternated block by block; the medians per step and their ratio are printed per
thread count. One epoch of the 131,072-scenario set's 91,677 training rows is 717 steps
(the per-epoch validation pass is not timed).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from surrogate import domain
from surrogate.cli import hidden_widths
from surrogate.config import TrainConfig
from surrogate.model import Ensemble, ModelConfig
from surrogate.train import _loss_function, _train_epoch

BATCH = TrainConfig().batch_size  # 128


def step_times(threads: int, hidden, members: int, repeat: int, steps: int) -> dict:
    torch.set_num_threads(threads)
    cfg = ModelConfig(hidden=hidden, n_members=members, features="modal")
    gen = torch.Generator().manual_seed(0)
    xt = torch.randn(steps * BATCH, cfg.n_features, generator=gen)
    yt = torch.randn(steps * BATCH, domain.N_OUTPUTS, generator=gen)
    loss_of = _loss_function("l1", torch.ones(domain.N_OUTPUTS))
    runs = {}
    for name, kw in (("loop", {"foreach": False}), ("fused", {"fused": True})):
        torch.manual_seed(0)
        model = Ensemble(cfg)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3, **kw)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=repeat * steps)
        runs[name] = (model, opt, sched)
    times = {name: [] for name in runs}
    for _ in range(repeat):
        for name, (model, opt, sched) in runs.items():
            t0 = time.perf_counter()
            _train_epoch(model, opt, sched, loss_of, xt, yt, gen, members, BATCH)
            times[name].append((time.perf_counter() - t0) / steps)
    return {name: statistics.median(t) for name, t in times.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    p.add_argument("--repeat", type=int, default=8, help="alternated blocks per optimiser")
    p.add_argument("--steps", type=int, default=100, help="steps per block")
    p.add_argument("--hidden", type=hidden_widths, default=(128,) * 5)
    p.add_argument("--members", type=int, default=5)
    args = p.parse_args()
    print(f"{args.members} members x hidden {list(args.hidden)}, modal features, batch {BATCH}; "
          f"medians of {args.repeat} x {args.steps} steps")
    for threads in (int(t) for t in args.threads.split(",")):
        t = step_times(threads, args.hidden, args.members, args.repeat, args.steps)
        print(f"threads {threads}: Adam loop {1e3 * t['loop']:.2f} ms/step, fused "
              f"{1e3 * t['fused']:.2f} ms/step (ratio {t['fused'] / t['loop']:.2f}); an "
              f"epoch of 717 steps {717 * t['fused']:.1f} s fused")


if __name__ == "__main__":
    main()
