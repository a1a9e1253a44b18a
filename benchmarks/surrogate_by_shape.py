"""Benchmark: checkpoints scored on the same test scenarios, all shapes and each hump shape,
as served (with their residual correction) and their network alone.

Run: python benchmarks/surrogate_by_shape.py [--data DIR] MODEL [MODEL ...]

For an ensemble per shape (``surrogate experts``) against one network for all shapes:
printed per model, per variant (as served / network alone) and per set of test scenarios
(all, then each shape): the overall median relative error, the worst cell's median and
p95, and the cells (indicator, component, distance) at or below the 1.5 % median target
and the 5 % p95 target (``surrogate.evaluate``'s tables, the mlp only). Every model must
have the same split (their test scenarios are then the same).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from surrogate import domain
from surrogate.dataset import arrays, load_dataset
from surrogate.evaluate import TARGET_MEDIAN, TARGET_P95, error_table, relative_error
from surrogate.predict import load_model
from surrogate.train import split_labels


def scores(y: np.ndarray, pred: np.ndarray) -> str:
    rows = error_table(y, pred, "mlp")
    wm = max(rows, key=lambda q: q["median_rel_err"])
    wp = max(rows, key=lambda q: q["p95_rel_err"])
    ok_m = sum(q["median_rel_err"] <= TARGET_MEDIAN for q in rows)
    ok_p = sum(q["p95_rel_err"] <= TARGET_P95 for q in rows)
    return (f"overall median {100 * np.median(relative_error(y, pred)):.3f} %, worst median "
            f"{100 * wm['median_rel_err']:.2f} % ({wm['indicator']} {wm['component']} "
            f"{wm['distance_m']:g} m), worst p95 {100 * wp['p95_rel_err']:.2f} % "
            f"({wp['indicator']} {wp['component']} {wp['distance_m']:g} m), cells at the "
            f"median target {ok_m}/{len(rows)}, at the p95 target {ok_p}/{len(rows)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--data", default="data/datasets/ducarne2017")
    a = p.parse_args()
    t0 = time.perf_counter()
    df = load_dataset(a.data)
    s, c, y = arrays(df)
    splits = set()
    for path in a.models:
        model = load_model(path)
        split = {k: v for k, v in model.meta["split"].items() if not k.startswith("n_")}
        splits.add(tuple(sorted(split.items())))
        if len(splits) > 1:
            p.error(f"{path}: another split than the models before it; their test "
                    "scenarios would differ")
        te = np.flatnonzero(split_labels(df, model.meta["split"]) == 2)
        for variant, m in (("as served", model), ("network alone", model.network_alone())):
            pred = m.predict_arrays(s[te], c[te]).value_m_s
            print(f"{path} | {variant} | all shapes ({len(te)} test scenarios): "
                  f"{scores(y[te], pred)}", flush=True)
            for k, shape in enumerate(domain.SHAPES):
                rows = s[te] == k
                print(f"{path} | {variant} | {shape} ({rows.sum()}): "
                      f"{scores(y[te][rows], pred[rows])}", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
