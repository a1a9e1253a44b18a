"""Benchmark: a new site's surrogate fine-tuned from the ducarne2017 model, against the same
site's surrogate trained from fresh weights and against ducarne2017's networks as they are.

Run: python benchmarks/surrogate_finetune.py [--data data/retrain/example-site/dataset]
         [--base data/models/ducarne2017] [--scratch-epochs 600] [--subsets 1000,2000]
         [--out FILE.json]

On the site's test split (the split of seed 0, as ``surrogate retrain`` has it), each row
prints the overall median, the worst median and the worst p95 of the relative error over
the 184 outputs, and the training's wall time:

- "base as it is": the base's shape networks (no residual correction) on the new soil;
- "fresh weights": the base's recipe (its first shape's architecture, features, outputs,
  heads, loss) as one ensemble of all shapes with fresh weights, ``--scratch-epochs`` on
  the cosine schedule;
- "fine-tuned": each shape's checkpoint continued on its shape's rows with
  ``surrogate.config.finetune_config`` (what ``surrogate retrain --base`` trains), the
  ensemble per shape's prediction without correction;
- "fine-tuned, first N" (``--subsets``): the same on the first N scenarios of the set only
  (a Sobol design's first N are a design of their own; their training and validation rows
  are the full set's among them), scored on the same test rows as the others: how many
  scenarios a new site needs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def scores(y: np.ndarray, value: np.ndarray) -> dict:
    from surrogate.metrics import relative_error

    err = relative_error(y, value)
    med, p95 = np.median(err, axis=0), np.quantile(err, 0.95, axis=0)
    return {"overall_median": float(np.median(err)), "worst_median": float(med.max()),
            "worst_p95": float(p95.max()), "cells_median": int((med <= 0.015).sum()),
            "cells_p95": int((p95 <= 0.05).sum())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/retrain/example-site/dataset")
    p.add_argument("--base", default="data/models/ducarne2017")
    p.add_argument("--scratch-epochs", type=int, default=600)
    p.add_argument("--subsets", default="",
                   help="comma-separated N: also fine-tune on the first N scenarios only")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    try:
        subsets = [int(v) for v in args.subsets.split(",") if v.strip()]
    except ValueError:
        p.error(f"--subsets = {args.subsets!r}: give whole numbers separated by commas")

    import torch

    from surrogate import domain
    from surrogate.config import TrainConfig, finetune_config, recipe_of
    from surrogate.dataset import arrays, load_dataset, write_json
    from surrogate.experts import KEY
    from surrogate.model import read_meta
    from surrogate.predict import load_model
    from surrogate.train import split_frame, train

    torch.set_num_threads(1)
    df = load_dataset(args.data)
    s, c, y = arrays(df)
    te = split_frame(df, TrainConfig(seed=0))["test"]
    base_meta = read_meta(args.base, experts=True)
    if KEY not in base_meta:
        p.error(f"--base {args.base!r} is not an ensemble per shape")
    shape_dirs = {sh: Path(args.base) / name for sh, name in base_meta[KEY]["models"].items()}
    out = {"data": args.data, "base": args.base, "n_test": int(len(te)), "rows": {}}

    def report(name: str, value: np.ndarray, seconds: float) -> None:
        r = scores(y[te], value) | {"seconds": seconds}
        out["rows"][name] = r
        print(f"{name:>22}: median {100 * r['overall_median']:.2f} %, worst median "
              f"{100 * r['worst_median']:.2f} %, worst p95 {100 * r['worst_p95']:.2f} %, "
              f"cells at the targets {r['cells_median']} / {r['cells_p95']} of 184 "
              f"[{seconds:.0f} s]", flush=True)
        if args.out:
            write_json(Path(args.out), out)

    def by_shape(models: dict) -> np.ndarray:
        value = np.empty((len(te), domain.N_OUTPUTS))
        for k, sh in enumerate(domain.SHAPES):
            rows = s[te] == k
            value[rows] = models[sh].predict_arrays(s[te][rows], c[te][rows]).value_m_s
        return value

    base = {}
    for sh, d in shape_dirs.items():
        base[sh] = load_model(d)
        base[sh].correction = None    # the networks alone, as the fine-tuning starts
    report("base as it is", by_shape(base), 0.0)

    def fine_tuned(rows) -> dict:
        return {sh: train(rows, finetune_config(read_meta(d)["train_config"], str(d)))[0]
                for sh, d in shape_dirs.items()}

    t0 = time.perf_counter()
    report("fine-tuned", by_shape(fine_tuned(df)), time.perf_counter() - t0)
    for n in subsets:
        first = df[df["scenario_index"] < n]
        if len(first) < 100 or len(first) >= len(df):
            p.error(f"--subsets: {n} gives {len(first)} of the set's {len(df)} scenarios; "
                    "allowed: at least 100 and fewer than all")
        t0 = time.perf_counter()
        report(f"fine-tuned, first {n}", by_shape(fine_tuned(first)),
               time.perf_counter() - t0)

    first = read_meta(shape_dirs[domain.SHAPES[0]])["train_config"]
    recipe = TrainConfig(**(recipe_of(first) | {"shape": None}),
                         max_epochs=args.scratch_epochs, patience=args.scratch_epochs)
    t0 = time.perf_counter()
    fresh, _ = train(df, recipe)
    report("fresh weights", fresh.predict_arrays(s[te], c[te]).value_m_s,
           time.perf_counter() - t0)
    if not args.out:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
