"""Benchmark: what the accuracy gate serves, and what it costs.

Run: python benchmarks/surrogate_gate.py [--model ducarne2017] [--data DIR]
                                         [--n-full 40] [--seed 0] [--plot FILE.png]
                                         [--out FILE.json]

The model's gate (``surrogate gate``, surrogate/gate.py) answers a scenario from the
surrogate when its largest calibrated interval is narrow, and sends it to the full solver
otherwise. This script, on the model's test split (never used to set the gate):

1. recomputes the served figures at the model's threshold (they must equal meta.json's
   ``gate.test``), and the trade-off over other thresholds: the fraction the surrogate
   answers against the served answers' worst 95th percentile, and the cells at both
   targets (the plot, with the gate's point marked);
2. checks what the served figures take for granted, that a scenario sent to the full
   solver gets the reference answer: ``highfi.run`` on ``--n-full`` of the test scenarios
   the gate sends there, against their stored targets (largest relative difference);
3. times both answers (medians): ``predict([scenario])`` of the answered scenarios and
   ``highfi.run`` of the sent ones (Green's functions loaded once, before timing), and the
   mean time per scenario that gives at the gate's answered fraction.

About 1 min for the registered model and set (--n-full 40).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

#: answered fractions of the trade-off curve (thresholds at these quantiles of the score)
FRACTIONS = (1.0, 0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.6, 0.5)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="ducarne2017", help="soil id or checkpoint directory")
    p.add_argument("--data", default="data/datasets/ducarne2017",
                   help="the model's training set")
    p.add_argument("--n-full", type=int, default=40,
                   help="test scenarios sent to the full solver to run and time (40)")
    p.add_argument("--seed", type=int, default=0, help="which of them (0)")
    p.add_argument("--plot", default=None, help="PNG of the trade-off")
    p.add_argument("--out", default=None, help="JSON of the figures")
    args = p.parse_args()
    if args.n_full < 1:
        p.error(f"--n-full {args.n_full}: give at least 1")

    from highfi.pipeline import get_green, run
    from surrogate.dataset import (
        arrays,
        load_dataset,
        result_row,
        scenarios_from_arrays,
        write_json,
    )
    from surrogate.gate import served_figures
    from surrogate.metrics import relative_error
    from surrogate.predict import load_model
    from surrogate.train import split_labels

    model = load_model(args.model)
    gate = model.gate
    if gate is None:
        p.error(f"--model {args.model}: it has no accuracy gate (run surrogate gate first)")
    df = load_dataset(args.data)
    s, c, y = arrays(df)
    te = np.flatnonzero(split_labels(df, model.meta["split"]) == 2)
    pred = model.predict_arrays(s[te], c[te])
    err = relative_error(y[te], pred.value_m_s)
    score = gate.score_of(pred)
    answered = model.answered(pred)
    at_gate = served_figures(err, answered, median=gate.median, p95=gate.p95)
    stored = (model.meta.get("gate") or {}).get("test") or {}
    doc = {"model": args.model, "score": gate.score,   # null threshold: nothing answered
           "threshold": None if gate.threshold == -np.inf else gate.threshold,
           "test": at_gate, "meta_test_equal": all(
               np.isclose(at_gate[k], stored[k]) for k in ("answered_fraction", "worst_p95",
                                                           "worst_median") if k in stored)}
    print(f"{args.model}: gate on the {gate.score} <= {gate.threshold:.4g}; test split "
          f"({len(te)} scenarios): answered {100 * at_gate['answered_fraction']:.1f} %, served "
          f"worst median {100 * at_gate['worst_median']:.2f} %, worst p95 "
          f"{100 * at_gate['worst_p95']:.2f} %, cells at both targets "
          f"{at_gate['cells_at_both_targets']}/{err.shape[1]} (meta.json's figures "
          f"{'reproduced' if doc['meta_test_equal'] else 'NOT reproduced'})")

    curve = []
    ok = np.asarray(pred.in_domain)
    for f in FRACTIONS:
        t = np.quantile(score[ok], f) if f < 1 else np.inf
        fig = served_figures(err, ok & (score <= t), median=gate.median, p95=gate.p95)
        curve.append({"threshold": None if f == 1 else float(t), **fig})   # null: all
        print(f"  threshold {t:7.4f}: answered {100 * fig['answered_fraction']:5.1f} %, served "
              f"worst p95 {100 * fig['worst_p95']:5.2f} %, cells at both targets "
              f"{fig['cells_at_both_targets']:3d}")
    doc["curve"] = curve

    # the scenarios the gate sends to the full solver: does it give back the reference?
    sent = np.flatnonzero(~answered)
    rng = np.random.default_rng(args.seed)
    pick = rng.choice(sent, min(args.n_full, len(sent)), replace=False)
    scen = scenarios_from_arrays(s[te][pick], c[te][pick], soil=model.soil)
    get_green(model.soil)                       # loaded once, not timed
    times, rows = [], []
    for x in scen:
        t0 = time.perf_counter()
        res = run(x)
        times.append(time.perf_counter() - t0)
        rows.append(result_row(res))
    full_dev = float(np.max(np.abs(np.array(rows) / y[te][pick] - 1)))
    keep = np.flatnonzero(answered)[:200]
    sur_times = []
    for i in keep:
        one = scenarios_from_arrays(s[te][i:i + 1], c[te][i:i + 1], soil=model.soil)
        t0 = time.perf_counter()
        model.predict(one)
        sur_times.append(time.perf_counter() - t0)
    t_full, t_sur = statistics.median(times), statistics.median(sur_times[1:])
    a = at_gate["answered_fraction"]
    doc["full_solver"] = {"n": int(len(pick)), "max_rel_vs_stored": full_dev,
                          "median_s": t_full, "max_s": max(times)}
    doc["surrogate_median_s"] = t_sur
    doc["mean_s_per_scenario"] = a * t_sur + (1 - a) * t_full
    print(f"full solver on {len(pick)} of the {len(sent)} sent test scenarios: stored targets "
          f"reproduced to {full_dev:.2g} (largest relative difference); "
          f"{t_full:.3f} s median, {max(times):.3f} s largest")
    print(f"surrogate, one scenario: {1e3 * t_sur:.2f} ms median; at {100 * a:.1f} % answered "
          f"a scenario takes {doc['mean_s_per_scenario']:.3f} s on average "
          f"(x {doc['mean_s_per_scenario'] / t_sur:.0f} the surrogate's, "
          f"x {doc['mean_s_per_scenario'] / t_full:.2f} the full solver's)")

    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        fr = [100 * r["answered_fraction"] for r in curve]
        ax.plot(fr, [100 * r["worst_p95"] for r in curve], "o-",
                label="served: worst cell's 95th percentile")
        ax.plot(fr, [100 * r["answered_worst_p95"] for r in curve], "s--", alpha=0.7,
                label="the surrogate's own answers only")
        ax.axhline(100 * gate.p95, color="k", lw=0.8, ls=":", label="target")
        ax.plot([100 * a], [100 * at_gate["worst_p95"]], "r*", ms=14,
                label=f"the gate: {100 * a:.0f} % answered")
        ax.set_xlabel("scenarios answered by the surrogate (%); the rest by the full solver")
        ax.set_ylabel("relative error, worst of 184 cells (%)")
        ax.set_title(f"{args.model}, test split ({len(te)} scenarios)")
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot: {args.plot}")
    if args.out:
        write_json(Path(args.out), doc)


if __name__ == "__main__":
    main()
