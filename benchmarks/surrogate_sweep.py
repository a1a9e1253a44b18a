"""Diagnostic: one input swept through the full solver and through models, side by side.

Run: python benchmarks/surrogate_sweep.py [--model DIR_OR_SOIL ...] [--network-alone]
         [--shape half-sine] [--height-mm 65] [--length-m 5.4] [--speed-kmh 12]
         [--tyre-factor 2.2] [--sweep speed_kmh|length_m] [--from A] [--to B]
         [--points 81] [--outputs kbf_max_y_05m,kbf_max_z_05m,ppv_y_05m,kbf_max_y_12m]
         [--plot FILE.png] [--out FILE.json]

The default is a slow crossing of a long, low half-sine hump, where the half-sine
network's worst cells (KB_F,max y near the road) have their tail: its 5 % worst test
scenarios have humps of 3.1-7.5 m and speeds of 10-21 km/h. For each output it prints
the solver's value and each model's relative error along the sweep, then per model:

- the median and largest |error| along the sweep;
- the roughness: the total variation of ln(prediction / solver) along the sweep. A model
  that follows a smooth solver curve with a smooth error has a small one; one that
  wiggles about it a large one;
- the total variation of ln(value) along the sweep, of the solver and of the model: how
  much each curve goes up and down.

About 0.4 s per point for the solver (Green's functions of the soil, the exact vehicle
integrator of the training set), and 81 points by default.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from highfi.road import Hump
from highfi.scenario import Scenario
from surrogate import domain
from surrogate.dataset import HighfiRunner, result_row, write_json
from surrogate.metrics import relative_error
from surrogate.predict import load_model

OUTPUTS = "kbf_max_y_05m,kbf_max_z_05m,ppv_y_05m,kbf_max_y_12m"


# each sweep's input, its factor to SI and its default range
SWEEPS = {"speed_kmh": ("speed_m_s", 1 / 3.6, (10.1, 21.6)),
          "length_m": ("length_m", 1.0, (3.0, 7.5))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", nargs="+", default=["ducarne2017"],
                   help="soil ids or checkpoint directories")
    p.add_argument("--network-alone", action="store_true",
                   help="leave each model's residual correction out")
    p.add_argument("--shape", choices=domain.SHAPES, default="half-sine")
    p.add_argument("--height-mm", type=float, default=65.0)
    p.add_argument("--length-m", type=float, default=5.4)
    p.add_argument("--speed-kmh", type=float, default=12.0)
    p.add_argument("--tyre-factor", type=float, default=2.2)
    p.add_argument("--sweep", choices=("speed_kmh", "length_m"), default="speed_kmh")
    p.add_argument("--from", dest="start", type=float, default=None,
                   help="start of the sweep, in the sweep's unit (speed 10.1 km/h, length 3 m)")
    p.add_argument("--to", dest="stop", type=float, default=None,
                   help="end of the sweep (speed 21.6 km/h, length 7.5 m)")
    p.add_argument("--points", type=int, default=81)
    p.add_argument("--outputs", default=OUTPUTS, help=f"comma-separated ({OUTPUTS})")
    p.add_argument("--plot", default=None, help="write a PNG of the sweep here")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    cols = args.outputs.split(",")
    unknown = [c for c in cols if c not in domain.OUTPUT_COLUMNS]
    if unknown:
        p.error(f"--outputs: {unknown[0]!r} is not an output column (e.g. kbf_max_y_05m)")
    j = [domain.OUTPUT_COLUMNS.index(c) for c in cols]
    key, factor, default = SWEEPS[args.sweep]
    args.start = default[0] if args.start is None else args.start
    args.stop = default[1] if args.stop is None else args.stop
    lo, hi = domain.BOUNDS[key]
    for flag, value in (("--from", args.start), ("--to", args.stop)):
        if not lo <= value * factor <= hi * (1 + 1e-9):
            p.error(f"{flag} = {value:g} is outside the training domain of {args.sweep}: "
                    f"{lo / factor:g}-{hi / factor:g}")
    grid = np.linspace(args.start, args.stop, args.points)
    base = {"height_m": args.height_mm / 1e3, "length_m": args.length_m,
            "speed_m_s": args.speed_kmh / 3.6, "tyre_factor": args.tyre_factor}
    cont = np.array([[base[k] if k != key else g * factor for k in domain.CONTINUOUS]
                     for g in grid])
    shape_idx = np.full(len(grid), domain.SHAPES.index(args.shape))
    t0 = time.perf_counter()
    runner = HighfiRunner(integrator="foh")   # the training set's runner
    truth = np.array([result_row(runner(Scenario(Hump(args.shape, h, L), v, tf)))
                      for h, L, v, tf in cont])[:, j]
    print(f"{args.shape} {args.height_mm:g} mm, {args.sweep} {args.start:g}-{args.stop:g} in "
          f"{args.points} points, full solver {time.perf_counter() - t0:.0f} s")
    tv_truth = np.abs(np.diff(np.log(truth), axis=0)).sum(axis=0)
    out = {"args": vars(args), "grid": grid.tolist(), "outputs": cols,
           "solver_m_s": truth.tolist(), "solver_variation": tv_truth.tolist(), "models": {}}
    for spec in args.model:
        model = load_model(spec)
        if args.network_alone:
            model = model.network_alone()
        pred = model.predict_arrays(shape_idx, cont).value_m_s[:, j]
        err = relative_error(truth, pred)
        tv = np.abs(np.diff(np.log(pred / truth), axis=0)).sum(axis=0)
        tv_pred = np.abs(np.diff(np.log(pred), axis=0)).sum(axis=0)
        out["models"][spec] = {"pred_m_s": pred.tolist(),
                               "median_error": np.median(err, 0).tolist(),
                               "max_error": err.max(0).tolist(), "roughness": tv.tolist(),
                               "variation": tv_pred.tolist()}
        for k, c in enumerate(cols):
            print(f"  {spec}: {c}: |error| median {100 * np.median(err[:, k]):.2f} %, max "
                  f"{100 * err[:, k].max():.1f} %, roughness {tv[k]:.3f}; variation of ln "
                  f"value: solver {tv_truth[k]:.3f}, model {tv_pred[k]:.3f}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(cols), figsize=(4.2 * len(cols), 3.6), squeeze=False)
        for k, (ax, c) in enumerate(zip(axes[0], cols, strict=True)):
            ax.plot(grid, 1e6 * truth[:, k], "k-", lw=2, label="full solver")
            for spec, res in out["models"].items():
                ax.plot(grid, 1e6 * np.array(res["pred_m_s"])[:, k], lw=1,
                        label=Path(spec).name or spec)
            ax.set_title(c, fontsize=9)
            ax.set_xlabel({"speed_kmh": "speed (km/h)", "length_m": "length (m)"}[args.sweep])
            ax.set_ylabel("um/s")
        axes[0][0].legend(fontsize=7)
        fig.suptitle(f"{args.shape} {args.height_mm:g} mm, tyre x{args.tyre_factor:g}",
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"wrote {args.plot}")
    if args.out:
        write_json(Path(args.out), out)


if __name__ == "__main__":
    main()
