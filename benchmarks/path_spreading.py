"""How an axle load is spread on the path nodes, and whether the result converges.

Run: python benchmarks/path_spreading.py [--hs 0.5,0.333333333333,0.25] [--n 120]
         [--data data/datasets/ducarne2017] [--cache ~/.cache/humpvib/path_spreading]
         [--out docs/path_spreading.json]

The superposition (and the direct FE run) spread each axle load on the path nodes around
it. With the linear shape functions (highfi 0.2.0 and earlier) the field of a moving load
is interpolated linearly between nodes, so its slope jumps each time the load passes a
node; with Keys' cubic kernel (the default from 0.3.0) it is reproduced to second order.
Where the wheel loads barely vary (long, low humps; slow crossings) the ground's response
is a small residual of the static loads' travel and that interpolation error is a large
part of it.

This script puts ``--n`` scenarios of a training set (a fixed random sample of its rows)
through Green's functions of ducarne2017 on the production domain at each element size
``--hs`` (the path node spacing is the element size), with both spreadings, and compares
every output (PPV and KB_F,max at the 23 distances) with the finest cubic run, y and z
apart from x. All components here come from the one vertical-load run per h, x by
translation (the production kernel takes x from a second, reciprocal run per node,
docs/ground.md section 10, which would cost about 17 min at 0.5 m and hours at 0.25 m):
for how the spreading converges that is the same question, on a kernel of the same
smoothness along the path.
The Green's functions are cached in ``--cache`` (z only, about 5 min at h = 0.5 m and
15 min at 0.25 m on 2 cores, 80-250 MB each).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

GROUPS = {"yz": "y and z components of PPV and KB_F,max at 2-24 m (92 outputs)",
          "x": "x component of PPV and KB_F,max at 2-24 m (46 outputs; x by translation)"}


def green_at(h: float, cache: Path):
    from highfi.green import PRODUCTION_GREEN, compute_green_function, load_green, save_green
    from highfi.soil import DUCARNE2017

    path = cache / f"ducarne2017_h{h:.4f}_z.npz"
    if path.is_file():
        return load_green(path)
    t0 = time.perf_counter()
    spec = replace(PRODUCTION_GREEN, mesh=replace(PRODUCTION_GREEN.mesh, h_m=h),
                   x_by_reciprocity=False)
    gf = compute_green_function(DUCARNE2017, spec)
    cache.mkdir(parents=True, exist_ok=True)
    save_green(gf, path)
    print(f"Green's function h = {h:.4g} m: {gf.meta['n_dofs']} DOF, "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    return gf


def stats(a: np.ndarray, ref: np.ndarray) -> dict:
    """Relative deviation of outputs ``a`` from ``ref`` (scenarios, columns)."""
    r = np.abs(a / ref - 1)
    p95 = np.quantile(r, 0.95, axis=0)
    return {"median": float(np.median(r)), "p95": float(np.quantile(r, 0.95)),
            "median_cell_p95": float(np.median(p95)), "worst_cell_p95": float(p95.max()),
            "share_above_5pct": float((r > 0.05).mean()),
            "share_above_10pct": float((r > 0.10).mean())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hs", default="0.5,0.333333333333,0.25", help="element sizes h, m")
    p.add_argument("--n", type=int, default=120, help="scenarios (a random sample)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--cache", default=str(Path.home() / ".cache/humpvib/path_spreading"))
    p.add_argument("--out", default="docs/path_spreading.json")
    args = p.parse_args()

    from tqdm import tqdm

    from highfi.pipeline import run
    from surrogate import domain
    from surrogate.dataset import arrays, load_dataset, result_row, scenarios_from_arrays

    hs = sorted((float(h) for h in args.hs.split(",")), reverse=True)
    df = load_dataset(args.data)
    shape_idx, cont, _ = arrays(df)
    pick = np.random.default_rng(args.seed).choice(len(df), args.n, replace=False)
    scenarios = scenarios_from_arrays(shape_idx[pick], cont[pick])
    groups = {"yz": [j for j, c in enumerate(domain.OUTPUT_COLUMNS) if "_y_" in c or "_z_" in c],
              "x": [j for j, c in enumerate(domain.OUTPUT_COLUMNS) if "_x_" in c]}
    out = {}
    t_all = time.perf_counter()
    for h in hs:
        gf = green_at(h, Path(args.cache).expanduser())
        for spreading in ("linear", "cubic"):
            out[(h, spreading)] = np.array([
                result_row(run(s, green=gf, spreading=spreading))
                for s in tqdm(scenarios, desc=f"h = {h:.4g} m, {spreading}", leave=False)])
    ref_key = (hs[-1], "cubic")
    doc = {"reference": f"h = {hs[-1]:.4g} m, cubic", "n_scenarios": args.n,
           "data": args.data, "seed": args.seed, "hs_m": hs,
           "seconds": time.perf_counter() - t_all, "groups": {}}
    for g, cols in groups.items():
        ref = out[ref_key][:, cols]
        table = {f"h={h:.4g} {s}": stats(v[:, cols], ref) for (h, s), v in out.items()
                 if (h, s) != ref_key}
        doc["groups"][g] = {"what": "deviation from the finest cubic run, " + GROUPS[g],
                            "deviation": table}
        print(f"\ndeviation from {doc['reference']} ({args.n} scenarios, {GROUPS[g]})")
        print(f"{'run':>16} {'median':>8} {'p95':>8} {'cell p95 med':>13} "
              f"{'cell p95 max':>13} {'>5 %':>7} {'>10 %':>7}")
        for name, st in table.items():
            print(f"{name:>16} {100 * st['median']:7.2f}% {100 * st['p95']:7.1f}% "
                  f"{100 * st['median_cell_p95']:12.1f}% {100 * st['worst_cell_p95']:12.1f}% "
                  f"{100 * st['share_above_5pct']:6.1f}% {100 * st['share_above_10pct']:6.1f}%")
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
