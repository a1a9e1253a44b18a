"""Benchmark: checkpoints scored on the same test scenarios of one set, also split by
scenario index (e.g. the scenarios a set had before it grew, and the ones added since).

Run: python benchmarks/compare_on_split.py --data DIR --below N MODEL_DIR [MODEL_DIR ...]

Each model's own split (by scenario index, the same for any set size) picks the test
scenarios; printed per model for all of them, those with index < N and those >= N: the
overall median relative error, the worst cell's median and p95, and the cells whose median
is at or below the 1.5 % target (``surrogate.evaluate``'s tables, the mlp only).
"""

from __future__ import annotations

import argparse

import numpy as np

from surrogate.dataset import arrays, load_dataset
from surrogate.evaluate import TARGET_MEDIAN, error_table, relative_error
from surrogate.predict import load_model
from surrogate.train import split_labels


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--data", required=True)
    p.add_argument("--below", type=int, required=True, help="scenario index that splits")
    a = p.parse_args()
    df = load_dataset(a.data)
    idx = df["scenario_index"].to_numpy()
    s, c, y = arrays(df)
    for path in a.models:
        model = load_model(path)
        test = split_labels(df, model.meta["split"]) == 2
        for name, sel in (("all", test), (f"index < {a.below}", test & (idx < a.below)),
                          (f"index >= {a.below}", test & (idx >= a.below))):
            te = np.flatnonzero(sel)
            if not len(te):
                continue
            pred = model.predict_arrays(s[te], c[te]).value_m_s
            rows = error_table(y[te], pred, "mlp")
            wm = max(rows, key=lambda q: q["median_rel_err"])
            wp = max(rows, key=lambda q: q["p95_rel_err"])
            ok = sum(q["median_rel_err"] <= TARGET_MEDIAN for q in rows)
            print(f"{path} | {name}: {len(te)} test scenarios, overall median "
                  f"{100 * np.median(relative_error(y[te], pred)):.3f} %, worst median "
                  f"{100 * wm['median_rel_err']:.2f} % ({wm['indicator']} {wm['component']} "
                  f"{wm['distance_m']:g} m), worst p95 {100 * wp['p95_rel_err']:.2f} % "
                  f"({wp['indicator']} {wp['component']} {wp['distance_m']:g} m), cells at or "
                  f"below the median target {ok}/{len(rows)}")


if __name__ == "__main__":
    main()
