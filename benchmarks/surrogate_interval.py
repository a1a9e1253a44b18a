"""Diagnostic: what the calibrated interval of a corrected model multiplies.

Run: python benchmarks/surrogate_interval.py [--model SOIL_ID_OR_DIR] [--data DIR] [--level 0.95]

For a checkpoint with a residual correction (``surrogate correct``), the split-conformal
factors (``surrogate.metrics.conformal_factor``, at ``--level``) are fitted on its validation
split for several scales and scored on its test split: the members' spread alone (the
interval of checkpoints corrected before session 25), the neighbours' dispersion alone
(the weighted standard deviation of the k nearest training residuals,
``Correction(..., dispersion=True)``), and the two in quadrature (what ``surrogate
correct`` calibrates since session 25: ``surrogate.correct.interval_scale``) or summed.
Printed per scale: the test coverage (all cells and the worst column), the mean and 95th
percentile of the ln half-width and the median interval factor (value x/ that). The
coverage is the level by construction; the width is what a planner gains.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from surrogate.correct import interval_scale
from surrogate.dataset import arrays, load_dataset
from surrogate.metrics import conformal_factor, interval_coverage
from surrogate.predict import load_model
from surrogate.train import split_labels


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="ducarne2017", help="soil id or checkpoint directory")
    p.add_argument("--data", default="data/datasets/ducarne2017",
                   help="the model's training set")
    p.add_argument("--level", type=float, default=0.95)
    args = p.parse_args()
    t0 = time.perf_counter()
    model = load_model(args.model)
    if getattr(model, "experts", None):
        p.error(f"--model {args.model}: an ensemble per shape; give one of its shapes' "
                "directories (--model DIR/<shape>)")
    if model.correction is None:
        p.error(f"--model {args.model}: no residual correction (run surrogate correct)")
    df = load_dataset(args.data)
    lab = split_labels(df, model.meta["split"])
    s, c, y = arrays(df)
    parts = {}
    for name, k in (("validation", 1), ("test", 2)):
        rows = np.flatnonzero(lab == k)
        pred = model.predict_arrays(s[rows], c[rows])
        _, disp = model.correction(s[rows], c[rows], dispersion=True)
        spread = pred.spread.astype(np.float64)
        nbr = interval_scale(np.zeros_like(spread), disp).astype(np.float64)
        parts[name] = (np.abs(np.log(pred.value_m_s / y[rows])), spread, nbr)
    print(f"model {args.model} ({model.ensemble.config.n_members} members, k = "
          f"{model.correction.config.k}); calibrated on {len(parts['validation'][0])} "
          f"validation scenarios, scored on {len(parts['test'][0])} test scenarios "
          f"({time.perf_counter() - t0:.0f} s)")
    scales = {"spread": lambda sp, nb: sp,
              "neighbours' dispersion": lambda sp, nb: nb,
              "in quadrature (registered)": np.hypot,
              "summed": np.add}
    for name, of in scales.items():
        err_v, sp_v, nb_v = parts["validation"]
        err_t, sp_t, nb_t = parts["test"]
        factor = conformal_factor(err_v, of(sp_v, nb_v), args.level)
        half = factor * of(sp_t, nb_t)
        cov = interval_coverage(err_t, half)
        print(f"{name:28s} test coverage {100 * cov.mean():5.2f} % (worst column "
              f"{100 * cov.min():5.2f} %), ln half-width mean {half.mean():.4f}, p95 "
              f"{np.quantile(half, 0.95):.4f}, median factor x/{np.exp(np.median(half)):.4f}")


if __name__ == "__main__":
    main()
