"""Benchmark: ensembles of one split, alone, by ensemble size and pooled into one.

Run: python benchmarks/blend_ensembles.py --data DIR MODEL_DIR [MODEL_DIR ...]
         [--split val|test] [--out FILE.json]

For checkpoints trained on the same set with the same split (checked), on the validation
(default) or test scenarios: each model with its first 1, 2, ... members (how the error
falls with the ensemble's size), then all members of all models pooled into one ensemble
(the mean of every member's ln values, each member's "max" the largest of its x, y and z,
as ``surrogate.predict`` reads it). Printed per row: the overall median relative error, the
worst cell's median and p95, the cells at or below the 1.5 % median target, and the mean
cell median of the "max" and of the z columns (what a planner reads, and the component
that is usually the largest). Pooling needs no retraining; whether it pays for its
prediction time is what the figures are for (docs/surrogate.md, "Session 22").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from surrogate import domain
from surrogate.dataset import arrays, load_dataset
from surrogate.evaluate import TARGET_MEDIAN
from surrogate.metrics import error_summary
from surrogate.predict import load_model
from surrogate.train import split_labels

Z_J = domain.component_j("z")


def figures(y: np.ndarray, logs: np.ndarray) -> dict:
    """Error figures of the ensemble whose members' ln values are ``logs``
    (members, n, 184) against the full solver's ``y`` (n, 184, m/s)."""
    summary = error_summary(y, np.exp(logs.mean(axis=0).astype(np.float64)))
    med = np.array([summary["median"][c] for c in domain.OUTPUT_COLUMNS])
    return {"members": int(len(logs)),
            **{k: summary[k] for k in ("overall_median", "worst_median", "worst_p95")},
            "cells_at_target": int((med <= TARGET_MEDIAN).sum()),
            "max_mean_median": float(med[domain.MAX_J].mean()),
            "z_mean_median": float(med[Z_J].mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--data", required=True)
    p.add_argument("--split", choices=("val", "test"), default="val",
                   help="the scenarios scored (val: those early stopping saw, not the "
                        "optimiser; test: held out)")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    a = p.parse_args()
    df = load_dataset(a.data)
    s, c, y = arrays(df)
    models = [load_model(m) for m in a.models]
    splits = {json.dumps({k: m.meta["split"][k] for k in ("seed", "val_fraction",
                                                           "test_fraction")}) for m in models}
    if len(splits) != 1:
        p.error(f"the models were trained with different splits: {sorted(splits)}")
    rows = np.flatnonzero(split_labels(df, models[0].meta["split"])
                          == {"val": 1, "test": 2}[a.split])
    print(f"{len(rows)} {a.split} scenarios of {a.data}")
    print(f"{'ensemble':42s} {'overall':>8s} {'worst med':>9s} {'worst p95':>9s} "
          f"{'cells':>5s} {'max med':>7s} {'z med':>6s}")
    out, pooled = [], []
    for path, model in zip(a.models, models, strict=True):
        logs = model.log_members(s[rows], c[rows])
        pooled.append(logs)
        for k in range(1, len(logs) + 1):
            out.append({"ensemble": f"{path} [:{k}]"} | figures(y[rows], logs[:k]))
            show(out[-1])
    if len(models) > 1:
        out.append({"ensemble": "pooled: " + " + ".join(a.models)}
                   | figures(y[rows], np.concatenate(pooled)))
        show(out[-1])
    if a.out:
        Path(a.out).write_text(json.dumps({"data": a.data, "split": a.split,
                                           "n_scenarios": int(len(rows)), "rows": out},
                                          indent=2) + "\n")


def show(r: dict) -> None:
    name = r["ensemble"] if len(r["ensemble"]) <= 42 else "..." + r["ensemble"][-39:]
    print(f"{name:42s} {100 * r['overall_median']:7.3f}% {100 * r['worst_median']:8.2f}% "
          f"{100 * r['worst_p95']:8.2f}% {r['cells_at_target']:5d} "
          f"{100 * r['max_mean_median']:6.3f}% {100 * r['z_mean_median']:5.3f}%")


if __name__ == "__main__":
    main()
