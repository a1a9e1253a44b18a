"""Diagnostic: a model's errors on each split of its training set, and what serving only
its surest scenarios would give.

Run: python benchmarks/surrogate_split_errors.py [--model SOIL_ID_OR_DIR]
                                                [--data DIR] [--train-every K]
                                                [--with-correction]

1. Overall median, worst median, worst p95 and the cells at the median target on the
   training rows (every K-th, default 4), the validation rows and the test rows. Training
   figures close to the test ones mean the network does not fit the rows it was trained
   on any better than unseen ones: the error is not a generalisation gap. This is scored
   on the network alone: a residual correction (``surrogate correct``) is built from the
   training rows and would give them back nearly exactly (``--with-correction`` keeps it).
2. Selective prediction on the test split: serve the scenarios whose largest ensemble
   spread (or largest calibrated half-width) is below its q-quantile, send the rest to the
   full solver; the served scenarios' worst p95, worst median and overall median.

About 12 s for the registered model and set (the prediction of about 100,000 rows).
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import scores_line, split_scores  # benchmarks/ sibling module

from surrogate.dataset import arrays, load_dataset
from surrogate.metrics import error_summary, relative_error
from surrogate.predict import load_model
from surrogate.train import split_labels

SERVED = (1.0, 0.95, 0.9, 0.8, 0.7, 0.5)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="ducarne2017", help="soil id or checkpoint directory")
    p.add_argument("--data", default="data/datasets/ducarne2017",
                   help="the model's training set")
    p.add_argument("--train-every", type=int, default=4,
                   help="score every K-th training row (4)")
    p.add_argument("--with-correction", action="store_true",
                   help="keep the model's residual correction (it reproduces the training "
                   "rows it was built from)")
    args = p.parse_args()
    model = load_model(args.model)
    if model.correction is not None and not args.with_correction:
        model = model.network_alone()
        print("scoring the network alone (the model's residual correction left out)")
    df = load_dataset(args.data)
    lab = split_labels(df, model.meta["split"])
    s, c, y = arrays(df)
    print(f"model {args.model} ({model.ensemble.config.n_members} members), set {args.data}")
    test_pred = None
    for k, name in enumerate(("train", "validation", "test")):
        rows = np.flatnonzero(lab == k)
        if name == "train":
            rows = rows[::args.train_every]
        pred = model.predict_arrays(s[rows], c[rows])
        print(scores_line(f"{name} ({len(rows):6d} scenarios)",
                          split_scores(error_summary(y[rows], pred.value_m_s)), 29))
        if name == "test":
            test_pred, test_rows = pred, rows
    err = relative_error(y[test_rows], test_pred.value_m_s)
    scores = {"largest spread": test_pred.spread.max(axis=1)}
    if test_pred.half_width_ln is not None:
        scores["largest calibrated half-width"] = test_pred.half_width_ln.max(axis=1)
    for name, score in scores.items():
        print(f"test split, served when the {name} is below its quantile:")
        for q in SERVED:
            keep = score <= np.quantile(score, q)
            e = err[keep]
            print(f"  serve {100 * keep.mean():5.1f} %: worst p95 "
                  f"{100 * np.quantile(e, 0.95, axis=0).max():5.2f} %, worst median "
                  f"{100 * np.median(e, axis=0).max():.2f} %, overall median "
                  f"{100 * np.median(e):.3f} %")


if __name__ == "__main__":
    main()
