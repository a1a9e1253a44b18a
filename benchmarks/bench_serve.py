"""Benchmark: a list of scenarios served as the app serves one (``surrogate.serve.serve``).

Run: python benchmarks/bench_serve.py [--model ducarne2017] [--n 200] [--seed 11]
                                      [--jobs 1,2] [--repeat 2]

``--n`` Sobol scenarios over the surrogate's domain (``surrogate.dataset.design``, a seed
other than the training set's), each answered by the surrogate where its domain and
accuracy gate let it and by the full solver elsewhere. For each ``--jobs`` value (the
full-solver runs side by side), alternated ``--repeat`` times, it prints the wall time of
the whole list (the surrogate's forward pass included; the model and the Green's functions
loaded before) and the median. Also checks that every --jobs value gives the same sources.
"""

from __future__ import annotations

import argparse
import statistics
import time


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="ducarne2017", help="soil id or checkpoint directory")
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--jobs", default="1,2", help="comma-separated job counts (1,2)")
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args()
    jobs = [int(j) for j in args.jobs.split(",")]

    import torch

    from highfi.pipeline import get_green
    from surrogate import load_model
    from surrogate.dataset import design
    from surrogate.serve import serve

    torch.set_num_threads(1)
    model = load_model(args.model)
    scenarios = design(args.n, seed=args.seed, soil=model.soil)
    get_green(model.soil)
    times: dict[int, list[float]] = {j: [] for j in jobs}
    sources = {}
    for _ in range(args.repeat):
        for j in jobs:
            t0 = time.perf_counter()
            res = serve(model, scenarios, jobs=j, progress=False)
            times[j].append(time.perf_counter() - t0)
            sources[j] = [r.source for r in res]
    n_sur = sum(x == "surrogate" for x in sources[jobs[0]])
    print(f"{args.n} scenarios of soil {model.soil} (design seed {args.seed}): {n_sur} "
          f"answered by the surrogate, {args.n - n_sur} by the full solver")
    for j in jobs:
        print(f"--jobs {j}: median {statistics.median(times[j]):.1f} s "
              f"(runs: {', '.join(f'{t:.1f}' for t in times[j])} s)")
    if any(sources[j] != sources[jobs[0]] for j in jobs):
        raise SystemExit("the job counts answered different scenarios from the full solver")


if __name__ == "__main__":
    main()
