"""Time-step convergence of the full solver on the seed's soil: dt = 2 ms against 1 ms.

Run: python benchmarks/convergence_dt.py [--out docs/convergence_dt.json]
Green's functions of ducarne2017 on the production element size (h = 0.5 m) but a smaller
domain (load path |x| <= 6 m, 6 m graded margins, 15 m deep) so that both runs fit in a
few minutes; the validation scenario (Volvo FL6, 30 km/h, 54 mm flat-top) through each;
PPV and KB_F,max (max over components) at 8 and 24 m. Target (issue 3): < 2 % change.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from _common import validation_case_row  # benchmarks/ sibling module


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/convergence_dt.json")
    args = p.parse_args()
    rows = {}
    for dt in (0.002, 0.001):
        rows[f"{dt:g}"] = validation_case_row(dt_s=dt)
        print(dt, rows[f"{dt:g}"], flush=True)
    a, b = rows["0.002"], rows["0.001"]
    change = {k: a[k] / b[k] - 1 for k in a if k.endswith("mm_s")}
    out = {"mesh": "production h = 0.5 m, path |x| <= 6 m, margins 6 m, depth 15 m",
           "runs": rows, "relative_change_2ms_vs_1ms": change,
           "max_abs_change": float(np.max(np.abs(list(change.values()))))}
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=2)
    print(json.dumps(out["relative_change_2ms_vs_1ms"], indent=2))


if __name__ == "__main__":
    main()
