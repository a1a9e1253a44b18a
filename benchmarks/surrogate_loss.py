"""Which training loss, width and set size: single members on the same split.

Run: python benchmarks/surrogate_loss.py [--data data/datasets/ducarne2017]
         [--runs mse,l1,l1-wide,l1-deep,curve] [--epochs 300] [--seed 0] [--out FILE.json]

Trains one member of ``surrogate train``'s ensemble (4 x 128, SiLU; ``surrogate.train.fit``,
the same split, early stopping on validation, the cosine schedule run to ``--epochs``)
per run and prints the median relative error |pred / true - 1| over all 184 outputs on the
train, validation and test splits, the worst per-column median and the worst per-column
95th percentile on the test split. Each prediction's "max" columns are the largest of its
x, y and z (``domain.complete_outputs``), as in ``surrogate.predict``:

    mse      the mean squared error of the standardised ln indicators (the earlier
             default)
    l1       the mean absolute ln error (the default since): its minimiser is the median,
             the statistic of the accuracy target
    l1-wide  l1 with 4 x 256
    l1-deep  l1 with 5 x 128 (the registered ensemble's members)
    l1-wide5 l1 with 5 x 256
    l1-modal, l1-deep-modal
             l1 and l1-deep with the modal phase features as well (``--features modal``)
    l1-deep-modal-components
             l1-deep-modal with the 138 x, y, z outputs only (``--outputs components``):
             predictions read "max" as the largest component, so a network's own "max"
             outputs are never used; does training them cost the others accuracy?
    l1-deep80-modal
             l1-deep-modal with 5 x 80: ten such members have about the multiply-adds of
             five of 5 x 128 (the prediction-time budget of a larger ensemble)
    curve    l1 on 1/8, 1/4 and 1/2 of the training rows (validation and test unchanged),
             with l1 on all of them: the data-scaling exponent

One member is not the ensemble: a 5-member ensemble of the same recipe is better by about a
tenth (docs/surrogate.md). About 2 min per run on one core for the 32,768 set (4 x 256:
4 min).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from surrogate import domain
from surrogate.config import TrainConfig
from surrogate.dataset import arrays, load_dataset, write_json
from surrogate.metrics import relative_error
from surrogate.train import fit, split_frame

RUNS = {
    "mse": {"loss": "mse"},
    "l1": {"loss": "l1"},
    "l1-wide": {"loss": "l1", "hidden": (256, 256, 256, 256)},
    "l1-deep": {"loss": "l1", "hidden": (128, 128, 128, 128, 128)},
    "l1-wide5": {"loss": "l1", "hidden": (256, 256, 256, 256, 256)},
    "l1-modal": {"loss": "l1", "features": "modal"},
    "l1-deep-modal": {"loss": "l1", "hidden": (128, 128, 128, 128, 128), "features": "modal"},
    "l1-deep-modal-components": {"loss": "l1", "hidden": (128, 128, 128, 128, 128),
                                 "features": "modal", "outputs": "components"},
    "l1-deep80-modal": {"loss": "l1", "hidden": (80, 80, 80, 80, 80), "features": "modal"},
    # the whole network for the near road's x and y (the worst cells): every other output
    # weighs 1e-6 in the loss, so what these cells reach tells whether the network's
    # capacity, shared with 126 other outputs, is what holds them back
    "l1-deep-modal-near": {"loss": "l1", "hidden": (128, 128, 128, 128, 128),
                           "features": "modal", "outputs": "components", "focus": "near"},
}
CURVE_FRACTIONS = (0.125, 0.25, 0.5)
# the near road's x and y cells (both indicators, 2-4 m): the worst of the registered model
NEAR_J = np.array([j for j, name in enumerate(domain.OUTPUT_COLUMNS)
                   if name.rsplit("_", 2)[-2] in ("x", "y")
                   and name.endswith(("_02m", "_03m", "_04m"))])
assert len(NEAR_J) == 12, NEAR_J


def focus_weights(focus: str) -> tuple[float, ...]:
    """Column weights (one per "components" network output) of a run's ``focus``."""
    if focus != "near":
        raise ValueError(f"focus = {focus!r}; known: near")
    w = np.where(np.isin(domain.COMPONENT_J, NEAR_J), 1.0, 1e-6)
    return tuple(float(v) for v in w)


def scores(ens, x, y, parts) -> dict:
    out = {}
    with torch.no_grad():
        for name, rows in parts.items():
            logs = ens.log_outputs(torch.as_tensor(x[rows], dtype=torch.float32)).numpy()
            pred = domain.complete_outputs(logs).mean(0)   # each member's, as predict does
            err = relative_error(y[rows], np.exp(pred.astype(np.float64)))
            out[name] = float(np.median(err))
            if name == "test":
                out["test_worst_median"] = float(np.median(err, axis=0).max())
                out["test_worst_p95"] = float(np.quantile(err, 0.95, axis=0).max())
                near = err[:, NEAR_J]
                out["test_near_xy_worst_median"] = float(np.median(near, axis=0).max())
                out["test_near_xy_worst_p95"] = float(np.quantile(near, 0.95, axis=0).max())
                out["test_near_xy_p95"] = dict(zip(
                    (domain.OUTPUT_COLUMNS[j] for j in NEAR_J),
                    (float(v) for v in np.quantile(near, 0.95, axis=0)), strict=True))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--runs", default="mse,l1,l1-wide,l1-deep,curve",
                   help=f"comma-separated, of {', '.join([*RUNS, 'curve'])}")
    p.add_argument("--epochs", type=int, default=300)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    p.add_argument("--seed", type=int, default=0,
                   help="the split's and the initialisation's seed (0, as registered)")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    runs = args.runs.split(",")
    unknown = set(runs) - {*RUNS, "curve"}
    if unknown:
        p.error(f"--runs: unknown {', '.join(sorted(unknown))}; allowed: "
                f"{', '.join([*RUNS, 'curve'])}")

    df = load_dataset(args.data)
    shape_idx, cont, y = arrays(df)
    logy = np.log(y)
    xs = {}   # the feature matrix of each feature set, made when a run first needs it
    base = TrainConfig(hidden=(128, 128, 128, 128), n_members=1, max_epochs=args.epochs,
                       patience=args.epochs, threads=args.threads, seed=args.seed)
    parts = split_frame(df, base)
    jobs = [(name, RUNS[name], 1.0) for name in runs if name in RUNS]
    if "curve" in runs:
        jobs += [(f"l1 on {f:g} of the rows", RUNS["l1"], f) for f in CURVE_FRACTIONS]
        if "l1" not in runs:
            jobs.append(("l1", RUNS["l1"], 1.0))
    print(f"{len(df)} scenarios: {len(parts['train'])} train, {len(parts['val'])} "
          f"validation, {len(parts['test'])} test; one member, {args.epochs} epochs")
    print(f"{'run':28s} {'train':>7s} {'val':>7s} {'test':>7s} {'worst med':>9s} "
          f"{'worst p95':>9s} {'s':>6s}")
    results = []
    for name, change, frac in jobs:
        change = dict(change)
        if "focus" in change:
            change["column_weights"] = focus_weights(change.pop("focus"))
        cfg = dataclasses.replace(base, **change)
        tr = parts["train"][:int(round(frac * len(parts["train"])))]
        if cfg.features not in xs:
            xs[cfg.features] = domain.features(shape_idx, cont, feature_set=cfg.features)
        x = xs[cfg.features]
        t0 = time.perf_counter()
        ens, hist = fit(x[tr], logy[tr], x[parts["val"]], logy[parts["val"]], cfg)
        row = {"run": name, "loss": cfg.loss, "hidden": list(cfg.hidden),
               "features": cfg.features, "outputs": cfg.outputs,
               "n_train": int(len(tr)), "seconds": time.perf_counter() - t0,
               "best_epoch": hist["best_epoch"][0],
               **scores(ens, x, y, {"train": tr, "val": parts["val"], "test": parts["test"]})}
        results.append(row)
        print(f"{name:28s} {100 * row['train']:6.2f}% {100 * row['val']:6.2f}% "
              f"{100 * row['test']:6.2f}% {100 * row['test_worst_median']:8.2f}% "
              f"{100 * row['test_worst_p95']:8.1f}% {row['seconds']:6.0f}"
              f"   near-road x, y: worst median {100 * row['test_near_xy_worst_median']:.2f}%,"
              f" worst p95 {100 * row['test_near_xy_worst_p95']:.1f}%", flush=True)
        if args.out:   # after every run: a long sweep stopped midway keeps what it did
            write_json(Path(args.out), doc(args, results))
    curve = sorted((r["n_train"], r["test"]) for r in results
                   if r["loss"] == "l1" and r["hidden"] == list(base.hidden)
                   and r["features"] == base.features)
    final = doc(args, results)
    if len(curve) >= 2:
        n, e = np.array(curve, dtype=float).T
        slope = float(np.polyfit(np.log(n), np.log(e), 1)[0])
        final["l1_test_median_scaling_exponent"] = slope
        print(f"l1: test median ~ N^{slope:.2f} over {int(n[0])}-{int(n[-1])} training rows")
    if args.out:
        write_json(Path(args.out), final)


def doc(args, results: list[dict]) -> dict:
    return {"data": args.data, "epochs": args.epochs, "threads": args.threads, "seed": args.seed,
            "runs": results}


if __name__ == "__main__":
    main()
