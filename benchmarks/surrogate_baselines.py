"""How far a physics baseline could take the surrogate: the full solver with a linear
vehicle as the offset the network corrects.

Run: python benchmarks/surrogate_baselines.py [--data data/datasets/ducarne2017] [--n 4000]
         [--members 1] [--jobs 2] [--cache FILE.npz] [--out FILE.json]

For the first ``--n`` scenarios of the training set this
1. runs the full solver with the linear vehicle (``highfi.pipeline.run(...,
   linear_vehicle=True)``: tyres that may pull, so the chain hump -> ground is linear in
   the effective profile), cached in ``--cache``, and prints how far it is from the real
   solver, split by the lowest contact force of the linear vehicle (above or below zero:
   a wheel keeps contact or lifts off);
2. trains the surrogate's ensemble (``surrogate train``'s default hyperparameters,
   ``--members`` members, same split) twice on the same rows: on ln(indicator), and on
   ln(indicator) - ln(linear-vehicle indicator), the residual of the physics baseline;
3. prints the test-split error of both, overall and per regime, and the worst-distance
   median and p95 per indicator and component (the issue's criterion).

The linear-vehicle solver costs what the full solver costs, 0.3-0.5 s of one core per
scenario (effective profiles, a vehicle response, the Green's-function superposition and
the indicators; it prints its own figure): an upper bound on what a baseline can give,
not a feature for the 1 ms surrogate.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from joblib import Parallel, delayed
from tqdm import tqdm

from highfi.pipeline import get_green, run, scenario_loads
from highfi.vehicle import get_vehicle
from surrogate import domain
from surrogate.config import TrainConfig
from surrogate.dataset import arrays, dataset_hash, load_dataset, scenarios_from_arrays
from surrogate.evaluate import error_table
from surrogate.metrics import relative_error
from surrogate.train import fit, split_frame


def _linear_rows(scenarios, soil: str) -> tuple[np.ndarray, np.ndarray]:
    """(ln indicators (n, 184) in the dataset's column order, lowest linear contact force /
    static force (n,)) of scenarios run with the linear vehicle. (``run`` does not return
    its loads, so the linear vehicle is solved twice per scenario.)"""
    gf = get_green(soil)
    out, contact = [], []
    for s in scenarios:
        r = run(s, linear_vehicle=True)
        out.append(np.concatenate([np.log(getattr(r, f"{ind}_m_s")[c])
                                   for ind in ("ppv", "kbf_max")
                                   for c in domain.OUT_COMPONENTS]))
        f = scenario_loads(s, gf, linear_vehicle=True).force_n
        static = np.asarray(get_vehicle(s.vehicle).static_axle_loads_n)
        contact.append(float((f.min(axis=1) / static).min()))
    return np.array(out), np.array(contact)


def linear_baseline(df, soil: str, jobs: int, cache: Path | None):
    key = dataset_hash(df)
    if cache is not None and cache.exists():
        z = np.load(cache)
        if str(z["dataset_hash"]) == key:
            return z["log_linear"], z["contact"], float(z["seconds"])
    shape_idx, cont, _ = arrays(df)
    scen = scenarios_from_arrays(shape_idx, cont, soil=soil)
    chunks = [scen[a:a + 50] for a in range(0, len(scen), 50)]
    t0 = time.perf_counter()
    parts = Parallel(n_jobs=jobs, return_as="generator")(
        delayed(_linear_rows)(c, soil) for c in chunks)
    parts = list(tqdm(parts, total=len(chunks), desc="linear-vehicle solver", unit="chunk"))
    seconds = time.perf_counter() - t0
    log_lin = np.vstack([p[0] for p in parts])
    contact = np.concatenate([p[1] for p in parts])
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, log_linear=log_lin, contact=contact, seconds=seconds,
                 dataset_hash=key)
    return log_lin, contact, seconds


def _worst_over_distance(y_true: np.ndarray, y_pred: np.ndarray) -> dict:
    """{"indicator component": (worst median, worst p95) over the 23 distances}, from the
    per-column table of ``surrogate evaluate``."""
    out: dict = {}
    for r in error_table(y_true, y_pred, "mlp"):
        key = f"{r['indicator']} {r['component']}"
        med, p95 = out.get(key, (0.0, 0.0))
        out[key] = (max(med, r["median_rel_err"]), max(p95, r["p95_rel_err"]))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--n", type=int, default=4000, help="first n scenarios of the set (4000)")
    p.add_argument("--members", type=int, default=1, help="ensemble members (1)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--cache", type=Path, default=Path(".cache/linear_vehicle.npz"))
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()

    df = load_dataset(args.data)
    df = df[df["scenario_index"] < args.n].reset_index(drop=True)
    soil = json.loads((Path(args.data) / "manifest.json").read_text())["soil"]
    log_lin, contact, seconds = linear_baseline(df, soil, args.jobs, args.cache)
    shape_idx, cont, y = arrays(df)
    logy = np.log(y)
    keeps = contact > 0
    res: dict = {"data": args.data, "n": len(df), "members": args.members,
                 "linear_solver_s_per_scenario": seconds * args.jobs / len(df)}
    print(f"linear-vehicle solver: {len(df)} scenarios, {seconds:.0f} s on {args.jobs} "
          f"workers")
    print("1. the linear-vehicle solver against the real one, |lin / real - 1| (all 184)")
    raw = np.abs(np.exp(log_lin - logy) - 1)
    res["linear_solver"] = {}
    for label, m in (("contact kept", keeps), ("a wheel lifts off", ~keeps)):
        res["linear_solver"][label] = {"n": int(m.sum()), "median": float(np.median(raw[m])),
                                       "p95": float(np.quantile(raw[m], 0.95))}
        print(f"   {label:18s} {int(m.sum()):5d} scenarios: median {100 * np.median(raw[m]):7.3f}"
              f" %, p95 {100 * np.quantile(raw[m], 0.95):6.2f} %")

    config = dataclasses.replace(TrainConfig(), n_members=args.members)
    parts = split_frame(df, config)
    tr, va, te = parts["train"], parts["val"], parts["test"]
    x = domain.features(shape_idx, cont)
    res["models"] = {}
    print(f"2. surrogate ensemble ({args.members} member(s)), test split of {len(te)}")
    for name, off in (("MLP on ln(indicator)", np.zeros_like(logy)),
                      ("MLP on ln(indicator / linear-vehicle indicator)", log_lin)):
        t0 = time.perf_counter()
        model, _ = fit(x[tr], logy[tr] - off[tr], x[va], logy[va] - off[va], config)
        with torch.no_grad():
            pred = model.log_outputs(torch.as_tensor(x[te], dtype=torch.float32)).mean(0)
        y_pred = np.exp(pred.numpy() + off[te])
        rel = relative_error(y[te], y_pred)
        k = keeps[te]
        row = {"median": float(np.median(rel)), "p95": float(np.quantile(rel, 0.95)),
               "contact_kept_median": float(np.median(rel[k])),
               "contact_kept_p95": float(np.quantile(rel[k], 0.95)),
               "lift_off_median": float(np.median(rel[~k])),
               "lift_off_p95": float(np.quantile(rel[~k], 0.95)),
               "worst_distance": _worst_over_distance(y[te], y_pred),
               "seconds": time.perf_counter() - t0}
        res["models"][name] = row
        print(f"   {name}: median {100 * row['median']:.2f} %, p95 {100 * row['p95']:.1f} %"
              f" | contact kept {100 * row['contact_kept_median']:.2f} / "
              f"{100 * row['contact_kept_p95']:.1f} % | lift-off "
              f"{100 * row['lift_off_median']:.2f} / {100 * row['lift_off_p95']:.1f} %")
        print("     worst-distance median / p95: " + ", ".join(
            f"{key} {100 * a:.1f}/{100 * b:.0f}" for key, (a, b) in row["worst_distance"].items()))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=2))
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
