"""Why the surrogate misses its accuracy target: fit, regime and data-size diagnostics.

Run: python benchmarks/surrogate_diagnostics.py [--model data/models/ducarne2017]
         [--data data/datasets/ducarne2017] [--learning-curve] [--smoothness] [--no-lift-off]
         [--margin]
         [--out FILE.json]

Prints, for the registered model and its training set:
1. the median relative error |pred/true - 1| (all 184 outputs) on the train, validation
   and test splits: a model that does not fit its own training rows is limited by the
   function, not by over-fitting;
2. the test error split by wheel lift-off, from the vehicle model of each test scenario
   (lowest contact force / static force of either axle): below lift-off the whole chain
   (linear vehicle on the effective profile, linear ground) is linear in the profile;
3. with --learning-curve: the same ensemble retrained (defaults of ``surrogate train``)
   on 25 %, 50 % and 100 % of the training rows, validation and test split unchanged;
4. with --smoothness: is there numerical noise in the training targets? 21-point sweeps of
   speed (40-41 km/h), length (3.00-3.05 m) and a slow crossing's speed (10.5-10.6 km/h,
   half-sine 143 mm x 5.89 m, tyre x 3.88) through the full solver, and how far each
   of the 184 outputs departs from a cubic in the swept input (ln units): a noise floor
   would show there, and would bound what any surrogate can reach;
5. (always) the app's fallback: with the app's default threshold on the ensemble spread
   (planner.core.DEFAULT_MAX_UNCERTAINTY), twice and half of it, and none, the share of
   test scenarios sent to the full solver and the error of the "max" curves on the rest;
6. with --margin: the test error by the linear vehicle's lift-off margin d (the largest
   drop of either contact force below its static value, over the static value, with tyres
   that may pull: d >= 1 where the linear model would pull; ``simulate_linear``, about
   0.2 s a scenario): median, p95 and the share of the "bad" cells (error above 5 %) in
   each bin of d, and what routing a window of d around lift-off to the full solver
   would leave;
7. (always) the structure of the test residuals over distance: how strongly the errors
   of neighbouring distances correlate, and how much of the error a smooth curve in
   distance per scenario would take off.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from highfi.pipeline import get_green, run, scenario_loads
from highfi.road import Hump
from highfi.scenario import Scenario
from highfi.vehicle import get_vehicle
from surrogate import domain
from surrogate.config import TrainConfig
from surrogate.dataset import arrays, load_dataset, result_row
from surrogate.predict import load_model
from surrogate.train import fit, split_frame


def median_error(model, shape_idx, cont, y) -> float:
    pred = model.predict_arrays(shape_idx, cont).value_m_s
    return float(np.median(np.abs(pred / y - 1)))


def lowest_contact_ratio(shape: str, cont_row: np.ndarray, gf) -> float:
    """Lowest contact force over the static one, of either axle (0: a wheel lifts off)."""
    h, length, v, tf = cont_row
    s = Scenario(Hump(shape, h, length), v, tf)
    f = scenario_loads(s, gf).force_n
    static = get_vehicle(s.vehicle).static_axle_loads_n
    return float(min(f[0].min() / static[0], f[1].min() / static[1]))


def lift_off(model, shape_idx, cont, y, te, out: dict) -> None:
    """Item 2: the test error split by wheel lift-off (vehicle model of each scenario)."""
    print("2. test error by wheel lift-off (vehicle model of each test scenario)")
    gf = get_green(model.meta["soil"])
    ratio = np.array([lowest_contact_ratio(domain.SHAPES[shape_idx[i]], cont[i], gf)
                      for i in te])
    rel = np.abs(model.predict_arrays(shape_idx[te], cont[te]).value_m_s / y[te] - 1)
    out["lift_off"] = {}
    for label, mask in (("contact kept (linear chain)", ratio > 1e-9),
                        ("a wheel lifts off", ratio <= 1e-9)):
        e = float(np.median(rel[mask])) if mask.any() else float("nan")
        q = float(np.quantile(rel[mask], 0.95)) if mask.any() else float("nan")
        w = float(np.quantile(rel[mask], 0.95, axis=0).max()) if mask.any() else float("nan")
        out["lift_off"][label] = {"n": int(mask.sum()), "median": e, "p95": q,
                                  "worst_column_p95": w}
        print(f"   {label:28s} {int(mask.sum()):4d} scenarios: median {100 * e:5.2f} %, "
              f"p95 {100 * q:5.1f} %, worst column p95 {100 * w:5.1f} %")


def linear_margin(shape: str, cont_row: np.ndarray, gf) -> float:
    """Largest drop of either contact force below its static value, over the static value,
    in the linear vehicle (d >= 1: the linear model pulls, so a wheel lifts off)."""
    h, length, v, tf = cont_row
    s = Scenario(Hump(shape, h, length), v, tf)
    f = scenario_loads(s, gf, linear_vehicle=True).force_n
    static = np.asarray(get_vehicle(s.vehicle).static_axle_loads_n)
    return float(((static - f.min(axis=1)) / static).max())


MARGIN_BINS = (0.0, 0.5, 0.8, 0.9, 1.0, 1.1, 1.3, 1.6, 2.0, 3.0, np.inf)
BAD_CELL = 0.05  # a test cell "bad" above this relative error (the p95 target)


def by_margin(model, shape_idx, cont, y, te, out: dict) -> None:
    """Item 6: the test error by the linear lift-off margin, and routing around it."""
    print("6. test error by the linear vehicle's lift-off margin d (1: a wheel just lifts off)")
    gf = get_green(model.meta["soil"])
    t0 = time.perf_counter()
    d = np.array([linear_margin(domain.SHAPES[shape_idx[i]], cont[i], gf) for i in te])
    rel = np.abs(model.predict_arrays(shape_idx[te], cont[te]).value_m_s / y[te] - 1)
    bad = rel > BAD_CELL
    out["margin"] = {"seconds": time.perf_counter() - t0, "bins": [], "routing": []}
    print(f"   {'d':>11s} {'scenarios':>9s} {'median':>7s} {'p95':>6s} {'bad cells':>9s}")
    for lo, hi in zip(MARGIN_BINS[:-1], MARGIN_BINS[1:], strict=True):
        m = (d >= lo) & (d < hi)
        if not m.any():
            continue
        row = {"lo": lo, "hi": hi, "n": int(m.sum()), "median": float(np.median(rel[m])),
               "p95": float(np.quantile(rel[m], 0.95)),
               "bad_cell_share": float(bad[m].sum() / max(bad.sum(), 1))}
        out["margin"]["bins"].append(row)
        print(f"   {lo:4.1f}-{hi:<6.1f} {row['n']:9d} {100 * row['median']:6.2f}% "
              f"{100 * row['p95']:5.1f}% {100 * row['bad_cell_share']:8.1f}%")
    for lo, hi in ((0.9, 1.3), (0.8, 1.6), (0.7, 2.5)):
        sent = (d >= lo) & (d < hi)
        kept = rel[~sent]
        row = {"lo": lo, "hi": hi, "sent": float(sent.mean()),
               "kept_worst_column_p95": float(np.quantile(kept, 0.95, axis=0).max()),
               "kept_median": float(np.median(kept))}
        out["margin"]["routing"].append(row)
        print(f"   d in [{lo}, {hi}) to the full solver: {100 * row['sent']:.1f} % of the "
              f"scenarios; the rest: median {100 * row['kept_median']:.2f} %, worst column "
              f"p95 {100 * row['kept_worst_column_p95']:.1f} %")


def residual_structure(pred: np.ndarray, y: np.ndarray, out: dict) -> None:
    """Item 7: is a scenario's error shared by the distances of one indicator and component
    (a smooth error curve, which a correction in distance would take off) or its own at
    each distance? The correlation of the test residuals ln(pred / true) between
    neighbouring distances, and the share of the median |residual| left after a quadratic
    in ln(distance) is fitted to each scenario's 23 residuals."""
    print("7. structure of the test residuals over distance (ln pred / true)")
    r = np.log(pred / y)
    basis = np.vander(np.log(domain.DISTANCES), 3)
    project = basis @ np.linalg.pinv(basis)   # least squares onto the quadratic
    out["residual_structure"] = {}
    for ind in domain.INDICATORS:
        for comp in domain.OUT_COMPONENTS:
            block = r[:, domain.output_block(ind, comp)]        # (n, 23)
            z = (block - block.mean(axis=0)) / block.std(axis=0)
            pairs = np.mean(z[:, :-1] * z[:, 1:], axis=0)   # (22,): d and d + 1 m
            low = int(np.argmin(pairs))
            left = block - block @ project.T
            row = {"neighbour_correlation": float(pairs.mean()),
                   "neighbour_correlation_by_pair": pairs.tolist(),
                   "median_abs": float(np.median(np.abs(block))),
                   "median_abs_after_quadratic": float(np.median(np.abs(left)))}
            out["residual_structure"][f"{ind}_{comp}"] = row
            d = domain.DISTANCES
            print(f"   {ind:7s} {comp:3s}: neighbouring distances correlate "
                  f"{pairs.mean():4.2f} (lowest {pairs[low]:4.2f}, {d[low]:g}-{d[low + 1]:g} "
                  f"m); median |residual| {100 * row['median_abs']:.2f} %, "
                  f"{100 * row['median_abs_after_quadratic']:.2f} % off a quadratic in "
                  "ln(distance)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="data/models/ducarne2017")
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--learning-curve", action="store_true")
    p.add_argument("--smoothness", action="store_true")
    p.add_argument("--no-lift-off", action="store_true",
                   help="skip item 2 (the vehicle model of every test scenario, ~15 min)")
    p.add_argument("--margin", action="store_true",
                   help="item 6: error by the linear lift-off margin (~0.2 s a test scenario)")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    model = load_model(args.model)
    df = load_dataset(args.data)
    stored = {"loss": "mse"} | model.meta["train_config"]  # no "loss": trained before L1
    config = TrainConfig(**{k: v for k, v in stored.items()
                            if k in TrainConfig.__dataclass_fields__})
    parts = split_frame(df, config)
    shape_idx, cont, y = arrays(df)
    out: dict = {"model": args.model, "data": args.data}

    print("1. median relative error, all outputs")
    out["fit"] = {}
    for name, rows in parts.items():
        e = median_error(model, shape_idx[rows], cont[rows], y[rows])
        out["fit"][name] = e
        print(f"   {name:5s} {len(rows):5d} scenarios: {100 * e:5.2f} %")

    te = parts["test"]
    if not args.no_lift_off:
        lift_off(model, shape_idx, cont, y, te, out)

    if args.learning_curve:
        print("3. learning curve (ensemble retrained on part of the training rows)")
        rng = np.random.default_rng(0)
        x = domain.features(shape_idx, cont, feature_set=config.features)
        logy = np.log(y)
        va = parts["val"]
        out["learning_curve"] = []
        for frac in (0.25, 0.5, 1.0):
            tr = np.sort(rng.permutation(parts["train"])[: int(frac * len(parts["train"]))])
            t0 = time.perf_counter()
            ens, _ = fit(x[tr], logy[tr], x[va], logy[va], config,
                         domain.bounds_from_json(model.meta["bounds"]))
            m = type(model)(ens, model.meta)
            e = median_error(m, shape_idx[te], cont[te], y[te])
            out["learning_curve"].append({"n_train": int(len(tr)), "test_median": e})
            print(f"   {len(tr):5d} training scenarios: test median {100 * e:5.2f} % "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.smoothness:
        print("4. smoothness of the targets (full solver, 21-point sweeps, watts 60 mm, "
              "tyre x2)")
        out["smoothness"] = {}
        gf = get_green(model.meta["soil"])
        for name, values, make in (
                ("speed 40-41 km/h", np.linspace(40.0, 41.0, 21),
                 lambda u: Scenario(Hump("watts", 0.06, 3.0), u / 3.6, 2.0)),
                ("length 3.00-3.05 m", np.linspace(3.0, 3.05, 21),
                 lambda u: Scenario(Hump("watts", 0.06, u), 40 / 3.6, 2.0)),
                # a slow crossing, whose record ends with a load on the path (the case of
                # the 0.1.0 defect, docs/ground.md section 10): half-sine 143 mm x 5.89 m
                ("slow speed 10.5-10.6 km/h", np.linspace(10.5, 10.6, 21),
                 lambda u: Scenario(Hump("half-sine", 0.143, 5.89), u / 3.6, 3.88))):
            logs = np.log([result_row(run(make(u), green=gf)) for u in values])
            u = (values - values.mean()) / np.ptp(values)
            basis = np.vander(u, 4)
            coef, *_ = np.linalg.lstsq(basis, logs, rcond=None)
            res = np.abs(logs - basis @ coef)
            change = np.abs(logs[-1] - logs[0])
            out["smoothness"][name] = {"residual_median": float(np.median(res)),
                                       "residual_max": float(res.max()),
                                       "change_median": float(np.median(change))}
            print(f"   {name}: departure from a cubic median {100 * np.median(res):.4f} %, "
                  f"max {100 * res.max():.3f} %; change over the sweep median "
                  f"{100 * np.median(change):.2f} %")
    print("5. the app's fallback on the ensemble spread (\"max\" curves, test split)")
    from planner.core import DEFAULT_MAX_UNCERTAINTY

    pred = model.predict_arrays(shape_idx[te], cont[te])
    mx = np.r_[tuple(domain.output_block(ind, "max") for ind in domain.INDICATORS)]
    worst_spread = pred.spread[:, mx].max(axis=1)
    err_max = np.abs(pred.value_m_s[:, mx] / y[te][:, mx] - 1)
    out["fallback"] = []
    for thr in (0.5 * DEFAULT_MAX_UNCERTAINTY, DEFAULT_MAX_UNCERTAINTY,
                2 * DEFAULT_MAX_UNCERTAINTY, np.inf):
        back = worst_spread > thr
        kept = err_max[~back]
        row = {"threshold": thr, "fall_back": float(back.mean()),
               "kept_median": float(np.median(kept)), "kept_p95": float(np.quantile(kept, 0.95)),
               "sent_median": float(np.median(err_max[back])) if back.any() else None}
        out["fallback"].append(row)
        print(f"   spread > {100 * thr:g} %: {100 * row['fall_back']:5.1f} % to the full solver;"
              f" the rest: median {100 * row['kept_median']:.2f} %, p95 "
              f"{100 * row['kept_p95']:.1f} %"
              + (f"; those sent would have had {100 * row['sent_median']:.2f} %"
                 if back.any() else ""))

    residual_structure(pred.value_m_s, y[te], out)

    if args.margin:
        by_margin(model, shape_idx, cont, y, te, out)

    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=2)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
