"""Are the surrogate's worst errors its own, or the training targets' discretization error?

Run: python benchmarks/surrogate_target_floor.py [--shape half-sine] [--cell kbf_max_y_05m]
         [--n-tail 240] [--n-rest 120] [--h 0.333333333333]
         [--cache ~/.cache/humpvib/path_spreading] [--out FILE.json]

The training targets come from Green's functions on path nodes 0.5 m apart (the element
size), the loads spread on them with Keys' cubic kernel; against h = 0.25 m that leaves a
p95 of 4.2 % in the y and z outputs, most of it in the smallest signals (docs/ground.md
section 11). The surrogate's tail is in such signals (docs/surrogate.md, "Session 27": the
half-sine's slow crossings of long humps, median 0.36 um/s). If the 0.5 m targets are
off there by as much as the model is, and roughly (the node-passing error changes with
where the loads sit between nodes, not smoothly with the inputs), no smooth fit of them
can reach the p95 target there, and the model may be as close to the converged answer
as to its own training targets.

This script takes the registered model's test scenarios of one hump shape, the ``--n-tail``
with the largest error in ``--cell`` (among that cell's worst 5 %) and ``--n-rest`` from
the other 95 % (a fixed random sample of each), recomputes them with the production
Green's functions (which must give the stored targets) and with Green's functions at the
finer element size ``--h`` (z run only, x by translation: so only the y and z outputs are
compared; cached in ``--cache``, about 6 min to make at h = 1/3 m), and prints for each
group the relative deviations, over the 92 y and z outputs and in the cell:
model against the stored (0.5 m) target, model against the fine target, and the two
targets against each other.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def deviation(a: np.ndarray, ref: np.ndarray) -> dict:
    """Median and 95th percentile of |a / ref - 1| over all entries, and the worst
    column's 95th percentile (rows x columns): those of ``path_spreading.stats``."""
    from path_spreading import stats  # benchmarks/ sibling module

    st = stats(a, ref)
    return {"median": st["median"], "p95": st["p95"], "worst_column_p95": st["worst_cell_p95"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--model", default="ducarne2017")
    p.add_argument("--shape", choices=("flat-top", "half-sine", "watts"), default="half-sine")
    p.add_argument("--cell", default=None,
                   help="y or z output column whose tail is taken (default: the shape's worst "
                   "p95 among them)")
    p.add_argument("--n-tail", type=int, default=240)
    p.add_argument("--n-rest", type=int, default=120)
    p.add_argument("--h", type=float, default=1 / 3, help="finer element size, m")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", default=str(Path.home() / ".cache/humpvib/path_spreading"))
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if not 0.1 <= args.h < 0.5:
        p.error(f"--h {args.h:g}: allowed range [0.1, 0.5) m, finer than the production 0.5 m")

    from path_spreading import green_at  # benchmarks/ sibling module
    from tqdm import tqdm

    from highfi.pipeline import run
    from surrogate import domain
    from surrogate.dataset import (
        arrays,
        load_dataset,
        result_row,
        scenarios_from_arrays,
        write_json,
    )
    from surrogate.predict import load_model
    from surrogate.train import split_labels

    df = load_dataset(args.data)
    s, c, y = arrays(df)
    model = load_model(args.model)
    te = np.flatnonzero(split_labels(df, model.meta["split"]) == 2)   # the model's test rows
    te = te[s[te] == domain.SHAPES.index(args.shape)]
    pred = model.predict_arrays(s[te], c[te]).value_m_s
    err = np.abs(pred / y[te] - 1)
    cols = list(domain.OUTPUT_COLUMNS)
    yz = [k for k, name in enumerate(cols) if "_y_" in name or "_z_" in name]
    cell = args.cell or cols[yz[int(np.quantile(err[:, yz], 0.95, axis=0).argmax())]]
    if cell not in cols or cols.index(cell) not in yz:
        p.error(f"--cell {cell!r} is not a y or z output column (e.g. kbf_max_y_05m): the "
                "finer Green's functions give x by translation, not as the stored targets")
    j = cols.index(cell)
    tail = err[:, j] > np.quantile(err[:, j], 0.95)
    rng = np.random.default_rng(args.seed)
    groups = {"tail": rng.choice(np.flatnonzero(tail), min(args.n_tail, tail.sum()), False),
              "rest": rng.choice(np.flatnonzero(~tail), min(args.n_rest, (~tail).sum()),
                                 False)}
    fine_gf = green_at(args.h, Path(args.cache).expanduser())
    doc = {"shape": args.shape, "cell": cell, "h_fine_m": args.h, "model": args.model,
           "n_test_of_shape": int(len(te)), "groups": {}}
    t0 = time.perf_counter()
    for name, pick in groups.items():
        scen = scenarios_from_arrays(s[te][pick], c[te][pick])
        stored = y[te][pick]
        prod = np.array([result_row(run(x)) for x in tqdm(scen, desc=f"{name}: 0.5 m")])
        fine = np.array([result_row(run(x, green=fine_gf))
                         for x in tqdm(scen, desc=f"{name}: {args.h:.3g} m")])
        m = pred[pick]
        g = {"n": int(len(pick)),
             "stored_reproduced_max_rel": float(np.max(np.abs(prod / stored - 1))),
             "cell_value_um_s_median": float(np.median(stored[:, j]) * 1e6),
             "speed_km_h_median": float(np.median(c[te][pick, 2]) * 3.6),
             "length_m_median": float(np.median(c[te][pick, 1]))}
        for part, sl in (("yz", yz), ("cell", [j])):
            g[part] = {"model_vs_stored": deviation(m[:, sl], stored[:, sl]),
                       "model_vs_fine": deviation(m[:, sl], fine[:, sl]),
                       "stored_vs_fine": deviation(stored[:, sl], fine[:, sl])}
        # does the model err the same way the coarse targets do? the correlation of the
        # ln deviations from the fine answer, in the cell
        a = np.log(m[:, j] / fine[:, j])
        b = np.log(stored[:, j] / fine[:, j])
        g["cell_corr_ln_model_stored_errors"] = float(np.corrcoef(a, b)[0, 1])
        doc["groups"][name] = g
        print(f"\n{args.shape}, {name} of {cell} ({g['n']} test scenarios; median "
              f"{g['cell_value_um_s_median']:.3g} um/s, {g['speed_km_h_median']:.0f} km/h, "
              f"{g['length_m_median']:.1f} m); stored targets reproduced to "
              f"{100 * g['stored_reproduced_max_rel']:.2g} %")
        for part in ("yz", "cell"):
            for k, v in g[part].items():
                print(f"  {part:>4} {k:>16}: median {100 * v['median']:6.2f} %, p95 "
                      f"{100 * v['p95']:6.2f} %, worst column p95 "
                      f"{100 * v['worst_column_p95']:6.2f} %")
        print(f"  corr(ln model/fine, ln stored/fine) in the cell: "
              f"{g['cell_corr_ln_model_stored_errors']:.2f}", flush=True)
    doc["seconds"] = time.perf_counter() - t0
    if args.out:
        write_json(Path(args.out), doc)


if __name__ == "__main__":
    main()
