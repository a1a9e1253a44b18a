"""Mesh convergence of the full solver on the seed's soil: h = 1, 1/2 and 1/3 m.

Run: python benchmarks/convergence_mesh.py [--hs 1,0.5,0.333333333333]
                                           [--out docs/convergence_mesh.json]
Green's functions of ducarne2017 at each horizontal element size h on one smaller domain
(load path |x| <= 6 m, 6 m graded margins, 15 m deep, receivers to 24 m; the domain of
benchmarks/convergence_dt.py), dt = 2 ms; the validation scenario (Volvo FL6, 30 km/h,
54 mm flat-top) through each; PPV and KB_F,max (max over components) at 8 and 24 m,
and their change against the finest h. Target (issue 3): < 5 % change under refinement.
"""

from __future__ import annotations

import argparse
import json

from _common import validation_case_row  # benchmarks/ sibling module


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hs", default="1,0.5,0.333333333333", help="element sizes h, m")
    p.add_argument("--out", default="docs/convergence_mesh.json")
    args = p.parse_args()
    hs = [float(h) for h in args.hs.split(",")]
    rows = {}
    for h in hs:
        rows[f"{h:.4g}"] = validation_case_row(h_m=h)
        print(f"h = {h:.4g} m", rows[f"{h:.4g}"], flush=True)
    ref = rows[f"{hs[-1]:.4g}"]
    change = {h: {k: r[k] / ref[k] - 1 for k in r if k.endswith("mm_s")}
              for h, r in rows.items()}
    out = {"mesh": "ducarne2017, path |x| <= 6 m, margins 6 m, depth 15 m, dt 2 ms",
           "reference_h_m": hs[-1], "runs": rows, "relative_change_vs_reference": change}
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=2)
    print(f"\n{'h m':>8}" + "".join(f"{k:>26}" for k in next(iter(change.values()))))
    for h, c in change.items():
        print(f"{h:>8}" + "".join(f"{100 * v:>25.2f}%" for v in c.values()))


if __name__ == "__main__":
    main()
