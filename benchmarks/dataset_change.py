"""How much two training sets of the same design differ, scenario by scenario.

    python benchmarks/dataset_change.py OLD_DIR NEW_DIR [--json OUT]

For every indicator column (PPV and KB_F,max, x y z max, 2-24 m) the median, 95th
percentile and largest |new / old - 1| over the scenarios both sets contain (matched by
``scenario_index``; the inputs must agree). Used to measure what a change of the full
solver (for example the absorbing margins of docs/ground.md section 5) does to the
indicators across the whole training domain.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from surrogate.dataset import load_dataset

INPUTS = ("shape", "height_m", "length_m", "speed_m_s", "tyre_factor")


def compare(old_dir: str, new_dir: str) -> dict:
    old = load_dataset(old_dir).set_index("scenario_index").sort_index()
    new = load_dataset(new_dir).set_index("scenario_index").sort_index()
    common = old.index.intersection(new.index)
    old, new = old.loc[common], new.loc[common]
    for c in INPUTS:
        if not (old[c] == new[c]).all():
            sys.exit(f"input column {c} differs: not the same design")
    out = {"n_scenarios": int(len(common))}
    for ind in ("ppv", "kbf_max"):
        for comp in ("x", "y", "z", "max"):
            cols = [c for c in old.columns if c.startswith(f"{ind}_{comp}_")]
            if not cols:
                sys.exit(f"no {ind}_{comp}_* columns in {old_dir}")
            rel = np.abs(new[cols].to_numpy() / old[cols].to_numpy() - 1.0)
            out[f"{ind}_{comp}"] = {"median": float(np.median(rel)),
                                    "p95": float(np.percentile(rel, 95)),
                                    "max": float(rel.max())}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--json", default=None)
    a = p.parse_args()
    res = compare(a.old, a.new)
    print(f"{res['n_scenarios']} scenarios; |new / old - 1| over scenarios and distances")
    print(f"{'indicator':<12}{'median':>9}{'p95':>9}{'max':>9}")
    for k, v in res.items():
        if k != "n_scenarios":
            print(f"{k:<12}{100 * v['median']:>8.2f}%{100 * v['p95']:>8.2f}%"
                  f"{100 * v['max']:>8.1f}%")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
