"""Accuracy on the held-out test split, against scikit-learn baselines.

``evaluate(model_dir, data_dir, out_dir)`` recovers the split stored in the checkpoint
(a hash of scenario index and seed), predicts the test scenarios with the ensemble, fits
the baselines on the same training scenarios (a k-nearest-neighbours regressor and a
Gaussian process with an anisotropic RBF kernel on a subsample, both on the ensemble's
scaled features and ln outputs) and writes:

    errors.csv            model, indicator, component, distance_m, median_rel_err, p95_rel_err
    errors.json           the same plus a summary per model (worst median and p95, the
                          interval's coverage), the limit-distance table and, for a
                          model with an accuracy gate (``surrogate gate``), what is served
                          through it ("served": the gate's answers, the rest from the full
                          solver; null without a gate)
    limits.csv            model, limit, verdict agreement, limit-distance error (m)
    error_by_input.csv    model, input, bin, median and p95 relative error of the scenarios in
                          it (every indicator, component and distance pooled): where in
                          the domain a model is weak
    parity.png            predicted against full-solver PPV and KB_F,max ("max" component)
    error_vs_distance.png median and 95th-percentile relative error versus distance
    limit_distance.png    model against full-solver limit distance, per limit
    error_by_input.png    the ensemble's median and p95 error against each input

Relative error = |predicted / full solver - 1| in linear units. The DESIGN.md target is
median <= 1.5 % and 95th percentile <= 5 % for every indicator, component and distance.

What a planner reads off a curve is where a limit is met. :func:`limit_distance_table`
measures that directly: for each DIN limit of :data:`PLANNING_LIMITS` and each test
scenario, the distance beyond which the "max" component stays at or below the limit
(``highfi.indicators.limit_distance``, as the app computes it), from the model and from the
full solver. It is written to errors.json ("limits"), limits.csv and limit_distance.png.
The checkpoint's calibrated interval (from the validation split) is checked on the test
split: errors.json "summary" -> "mlp" -> "interval".
"""

from __future__ import annotations

import csv
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from highfi.errors import InputError
from highfi.indicators import din4150_2_limits, din4150_3_guideline_ppv_mm_s, limit_distance
from surrogate import domain
from surrogate.dataset import arrays, dataset_hash, load_dataset
from surrogate.gate import served_figures
from surrogate.metrics import TARGET_MEDIAN, TARGET_P95, interval_summary, relative_error
from surrogate.predict import load_model
from surrogate.train import split_labels

N_D = len(domain.DISTANCES)
N_C = len(domain.OUT_COMPONENTS)

# The limits a planner checks (name, indicator, limit in m/s), each against the "max"
# component: DIN 4150-2 Table 1 A_u and A_o for residential areas (KB_F,max), and DIN 4150-3
# Table 1 below 10 Hz (PPV; the lowest values of the table, what a truck's 2-10 Hz content
# is held to) for dwellings and for sensitive buildings.
PLANNING_LIMITS: tuple[tuple[str, str, float], ...] = (
    *((f"DIN 4150-2 residential {p} {k}", "kbf_max", 1e-3 * din4150_2_limits("residential", p)[k])
      for p in ("day", "night") for k in ("A_u", "A_o")),
    *((f"DIN 4150-3 {b} (< 10 Hz)", "ppv", 1e-3 * float(din4150_3_guideline_ppv_mm_s(b, 5.0)))
      for b in ("residential", "sensitive")),
)
LIMIT_TOLERANCE_M = 1.0   # a limit distance this much too short counts as "unsafe"


def _scaled(x: np.ndarray, bounds) -> np.ndarray:
    out = x.copy()
    k = len(domain.SHAPES)
    for j, name in enumerate(domain.CONTINUOUS):
        lo, hi = np.log(bounds[name])
        out[:, k + j] = 2 * (x[:, k + j] - lo) / (hi - lo) - 1
    return out


def fit_baselines(x_train, logy_train, *, names=("knn", "gp"), gp_max_train: int = 500,
                  seed: int = 0) -> dict:
    """Fitted baselines {name: predict(x) -> ln y}, on scaled features.

    knn: 5 nearest neighbours, distance-weighted, on the standardised ln outputs.
    gp: a Gaussian process (constant x anisotropic RBF + white noise, marginal-likelihood
    fit) on at most ``gp_max_train`` training scenarios, fitted to the leading principal
    components of the standardised ln outputs (99.99 % of their variance, at most 24): the
    184 outputs are strongly correlated, and this keeps the fit tractable.
    """
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
    from sklearn.neighbors import KNeighborsRegressor

    out = {}
    mean = logy_train.mean(axis=0)
    std = logy_train.std(axis=0) + 1e-12
    z = (logy_train - mean) / std
    for name in names:
        if name == "knn":
            reg = KNeighborsRegressor(n_neighbors=5, weights="distance").fit(x_train, z)
            out[name] = (lambda x, reg=reg: reg.predict(x) * std + mean)
        elif name == "gp":
            rng = np.random.default_rng(seed)
            idx = np.sort(rng.permutation(len(x_train))[:gp_max_train])
            _, sv, vt = np.linalg.svd(z[idx], full_matrices=False)
            var = np.cumsum(sv**2) / np.sum(sv**2)
            k = int(min(24, max(8, np.searchsorted(var, 0.9999) + 1), len(sv)))
            basis = vt[:k]                       # (k, 184)
            scores = z[idx] @ basis.T
            # one scale for all scores (the first at unit variance): the shared kernel
            # then fits the leading component, not the noise of the last ones
            scale = scores[:, 0].std() + 1e-12
            kernel = (ConstantKernel(1.0, (1e-3, 1e3))
                      * RBF(np.ones(x_train.shape[1]), (5e-2, 1e3))
                      + WhiteKernel(1e-4, (1e-10, 1e-1)))
            reg = GaussianProcessRegressor(kernel, normalize_y=False, random_state=seed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # ConvergenceWarning at a bound
                reg.fit(x_train[idx], scores / scale)
            out[name] = (lambda x, reg=reg, basis=basis, scale=scale:
                         (scale * reg.predict(x).reshape(len(x), -1) @ basis) * std + mean)
        else:
            raise InputError(f"baseline = {name!r} is not known; allowed values: knn, gp")
    return out


def error_table(y_true: np.ndarray, y_pred: np.ndarray, model_name: str) -> list[dict]:
    err = relative_error(y_true, y_pred)
    med = np.median(err, axis=0)
    p95 = np.quantile(err, 0.95, axis=0)
    rows = []
    for j, col in enumerate(domain.OUTPUT_COLUMNS):
        ind = j // (N_C * N_D)
        comp = (j // N_D) % N_C
        rows.append({"model": model_name, "indicator": domain.INDICATORS[ind],
                     "component": domain.OUT_COMPONENTS[comp],
                     "distance_m": float(domain.DISTANCES[j % N_D]), "column": col,
                     "median_rel_err": float(med[j]), "p95_rel_err": float(p95[j])})
    return rows


INPUT_BINS = 8


def error_by_input_table(shape_idx: np.ndarray, cont: np.ndarray, err: np.ndarray,
                         model_name: str, bounds, n_bins: int = INPUT_BINS) -> list[dict]:
    """Median and 95th percentile of the relative errors ``err`` (n scenarios, 184), all
    cells of a scenario pooled, per shape and per bin of each continuous input. The bins
    are equal in the logarithm over ``bounds`` (the design is log-uniform, so they hold
    about equal numbers of scenarios). Empty bins are left out. ``bin`` names the bin
    ("watts", "4.76-6.17"); ``lo`` and ``hi`` are its SI edges (None for a shape)."""
    rows = []

    def row(name, label, lo, hi, sel):
        e = err[sel]
        rows.append({"model": model_name, "input": name, "bin": label, "lo": lo, "hi": hi,
                     "n_scenarios": int(sel.sum()),
                     "median_rel_err": float(np.median(e)),
                     "p95_rel_err": float(np.quantile(e, 0.95))})

    for k, shape in enumerate(domain.SHAPES):
        if np.any(shape_idx == k):
            row("shape", shape, None, None, shape_idx == k)
    for j, name in enumerate(domain.CONTINUOUS):
        edges = np.geomspace(*bounds[name], n_bins + 1)
        b = np.clip(np.searchsorted(edges, cont[:, j], side="right") - 1, 0, n_bins - 1)
        for i in range(n_bins):
            if np.any(b == i):
                row(name, f"{edges[i]:.3g}-{edges[i + 1]:.3g}", float(edges[i]),
                    float(edges[i + 1]), b == i)
    return rows


def limit_distances(y: np.ndarray, indicator: str, limit_m_s: float) -> np.ndarray:
    """Per scenario (rows of ``y``, the 184 outputs in m/s), the distance (m) beyond which
    the "max" component of ``indicator`` stays at or below ``limit_m_s``: the first
    distance (2 m) where it is met everywhere, ``inf`` where it is not met within the
    last one (24 m)."""
    out = np.empty(len(y))
    for i, row in enumerate(np.asarray(y)[:, domain.output_block(indicator, "max")]):
        chk = limit_distance(domain.DISTANCES, row, limit_m_s)
        out[i] = np.inf if chk.status == "nowhere" else chk.distance_m
    return out


def limit_distance_table(y_true: np.ndarray, preds: dict[str, np.ndarray],
                         limits=PLANNING_LIMITS, tol_m: float = LIMIT_TOLERANCE_M,
                         half_widths: dict[str, np.ndarray] | None = None) -> list[dict]:
    """One row per (model, limit). ``status_agree``: the fraction of all scenarios in which
    model and full solver give the same verdict (met at every distance, met beyond some
    distance, not met within 24 m). Over the ``n_inside`` scenarios in which the solver's
    limit distance lies inside the receiver range (met beyond some distance between 2 and
    24 m): the median and 95th percentile of the |error| of the model's limit distance (m;
    "not met within 24 m" taken as 24 m), the fraction ``agree`` in which it is at most
    ``tol_m``, and the fraction ``unsafe`` in which the model puts the limit distance more
    than ``tol_m`` closer to the road than the solver does. For a model with a band
    (``half_widths[model]``: ln half-widths like ``pred``), ``band_coverage``: the fraction
    of those scenarios whose solver limit distance lies between the limit distances of the
    band's lower and upper edge, and ``band_width_median_m`` (upper edge's distance taken as
    24 m at most)."""
    d0, d1 = float(domain.DISTANCES[0]), float(domain.DISTANCES[-1])

    def verdict(d):
        return np.where(d <= d0, 0, np.where(np.isinf(d), 2, 1))

    rows = []
    for name, indicator, limit in limits:
        true_d = limit_distances(y_true, indicator, limit)
        inside = (true_d > d0) & np.isfinite(true_d)
        n = int(inside.sum())
        for model_name, p in preds.items():
            pred_d = limit_distances(p, indicator, limit)
            t, q = true_d[inside], np.minimum(pred_d[inside], d1)
            err = np.abs(q - t)
            row = {
                "model": model_name, "limit": name, "indicator": indicator,
                "component": "max", "limit_mm_s": 1e3 * limit, "n_scenarios": len(y_true),
                "status_agree": float(np.mean(verdict(true_d) == verdict(pred_d))),
                "n_inside": n,
                "median_error_m": float(np.median(err)) if n else float("nan"),
                "p95_error_m": float(np.quantile(err, 0.95)) if n else float("nan"),
                "agree": float(np.mean(err <= tol_m)) if n else float("nan"),
                "unsafe": float(np.mean(q < t - tol_m)) if n else float("nan"),
                "band_coverage": None, "band_width_median_m": None}
            hw = (half_widths or {}).get(model_name)
            if hw is not None and n:
                hw = np.minimum(hw, 50.0)   # e^50: a band wider than any limit's range
                lo = limit_distances(p * np.exp(-hw), indicator, limit)[inside]
                hi = limit_distances(p * np.exp(hw), indicator, limit)[inside]
                row["band_coverage"] = float(np.mean((lo <= t) & (t <= hi)))
                row["band_width_median_m"] = float(np.median(np.minimum(hi, d1) - lo))
            rows.append(row)
    return rows


def evaluate(model_dir, data_dir, out_dir, *, baselines=("knn", "gp"),
             gp_max_train: int = 500, plots: bool = True, echo=print) -> dict:
    """Evaluate a checkpoint on the test split of a training set; write the tables and
    figures to ``out_dir``; return {"summary": {model: ...}, "rows": [...]}."""
    model = load_model(model_dir)
    df = load_dataset(data_dir)
    meta = model.meta
    if meta["dataset"]["hash"] != dataset_hash(df):
        print("surrogate evaluate: warning: the dataset differs from the one the model was "
              "trained on (hash mismatch); its split is applied by scenario index",
              file=sys.stderr)
    split = meta["split"]
    lab = split_labels(df, split)
    tr, te = np.flatnonzero(lab == 0), np.flatnonzero(lab == 2)
    if len(te) == 0:
        raise InputError("evaluate: the test split of this dataset is empty "
                         f"(test_fraction = {split['test_fraction']})")
    shape_idx, cont, y = arrays(df)
    mlp = model.predict_arrays(shape_idx[te], cont[te])
    preds = {"mlp": mlp.value_m_s}
    x = _scaled(domain.features(shape_idx, cont), model.bounds)
    for name, f in fit_baselines(x[tr], np.log(y[tr]), names=baselines,
                                 gp_max_train=gp_max_train, seed=split["seed"]).items():
        preds[name] = np.exp(f(x[te]))
    rows = []
    summary = {}
    by_input = []
    errs = {}
    for name, p in preds.items():
        err = errs[name] = relative_error(y[te], p)
        r = error_table(y[te], p, name)
        rows += r
        by_input += error_by_input_table(shape_idx[te], cont[te], err, name, model.bounds)
        worst_med = max(q["median_rel_err"] for q in r)
        worst_p95 = max(q["p95_rel_err"] for q in r)
        summary[name] = {"worst_median": worst_med, "worst_p95": worst_p95,
                         "overall_median": float(np.median(err)),
                         "meets_target": bool(worst_med <= TARGET_MEDIAN
                                              and worst_p95 <= TARGET_P95)}
    served = None
    if model.gate is not None:   # what the app serves: the gate's answers, the rest full solver
        # scored against the design's targets, whatever targets the gate was set for
        g = model.gate
        served = served_figures(errs["mlp"], model.answered(mlp))
        served = {"gate": {"score": g.score,   # null: the gate answers nothing (meta.json's)
                           "threshold": None if g.threshold == -np.inf else g.threshold,
                           "targets": {"median": g.median, "p95": g.p95}},
                  **served, "meets_target": served["cells_at_both_targets"] == domain.N_OUTPUTS}
    summary["mlp"]["interval"] = {"level": model.interval_level} | (
        interval_summary(y[te], mlp.value_m_s, mlp.half_width_ln)
        or {"coverage": None, "worst_coverage": None, "median_factor": None})
    limits = limit_distance_table(
        y[te], preds, half_widths=None if mlp.half_width_ln is None
        else {"mlp": mlp.half_width_ln})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for fname, table in (("errors.csv", rows), ("limits.csv", limits),
                         ("error_by_input.csv", by_input)):
        with (out / fname).open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
    doc = {"n_train": int(len(tr)), "n_test": int(len(te)), "soil": model.soil,
           "targets": {"median": TARGET_MEDIAN, "p95": TARGET_P95},
           "summary": summary, "served": served, "rows": rows, "limits": limits,
           "by_input": by_input,
           "limit_tolerance_m": LIMIT_TOLERANCE_M}
    (out / "errors.json").write_text(json.dumps(doc, indent=1) + "\n")
    if plots:
        _parity_plot(out / "parity.png", y[te], preds)
        _distance_plot(out / "error_vs_distance.png", rows)
        _limit_plot(out / "limit_distance.png", y[te], preds["mlp"])
        _input_plot(out / "error_by_input.png", by_input, model.meta.get("vehicle"))
    if echo is not None:
        echo(f"test split: {len(te)} scenarios (trained on {len(tr)}); relative error "
             f"|pred/true - 1| over every indicator, component and distance:")
        for name, s in summary.items():
            echo(f"  {name:>4}: worst median {100 * s['worst_median']:6.2f} %, worst p95 "
                 f"{100 * s['worst_p95']:6.2f} %, overall median "
                 f"{100 * s['overall_median']:6.2f} %  (target {100 * TARGET_MEDIAN:g} % / "
                 f"{100 * TARGET_P95:g} %: {'met' if s['meets_target'] else 'NOT met'})")
        if served is not None:
            own = served["answered_worst_p95"]
            echo(f"  served through the accuracy gate (surrogate gate): the mlp answers "
                 f"{100 * served['answered_fraction']:.1f} %, the full solver the rest; worst "
                 f"median {100 * served['worst_median']:.2f} %, worst p95 "
                 f"{100 * served['worst_p95']:.2f} % (target "
                 f"{'met' if served['meets_target'] else 'NOT met'}; the mlp's own answers: "
                 f"worst p95 {'-' if own is None else f'{100 * own:.2f} %'})")
        iv = summary["mlp"]["interval"]
        if iv["level"] is None:
            echo("   the checkpoint has no calibrated interval (surrogate calibrate adds one)")
        else:
            echo(f"  calibrated {100 * iv['level']:g} % interval of the mlp: holds the full "
                 f"solver's value in {100 * iv['coverage']:.1f} % of the test cells "
                 f"({100 * iv['worst_coverage']:.1f} % in the worst column); median width "
                 f"x/ {iv['median_factor']:.3f}")
        echo(f"where the limits are met (\"max\" component; verdict: met everywhere / beyond / "
             f"not within 24 m; distance error over the scenarios whose limit distance is "
             f"inside 2-24 m; unsafe: more than {LIMIT_TOLERANCE_M:g} m too short):")
        for r in limits:
            echo(f"  {r['model']:>4}: {r['limit']:<34} {r['limit_mm_s']:5.2f} mm/s  verdict "
                 f"{100 * r['status_agree']:5.1f} %; {r['n_inside']:4d} inside: |error| median "
                 f"{r['median_error_m']:5.2f} m, p95 {r['p95_error_m']:5.2f} m, within "
                 f"{LIMIT_TOLERANCE_M:g} m {100 * r['agree']:5.1f} %, unsafe "
                 f"{100 * r['unsafe']:4.1f} %"
                 + ("" if r["band_coverage"] is None else
                    f"; between the band's limit distances {100 * r['band_coverage']:5.1f} % "
                    f"(median width {r['band_width_median_m']:.2f} m)"))
        worst = max((r for r in by_input if r["model"] == "mlp"),
                    key=lambda r: r["median_rel_err"])
        echo(f"where the mlp is weakest (error_by_input.csv): {worst['input']} "
             f"{worst['bin']}, median "
             f"{100 * worst['median_rel_err']:.2f} %, p95 {100 * worst['p95_rel_err']:.1f} % "
             f"over its {worst['n_scenarios']} scenarios")
        echo(f"wrote {out / 'errors.csv'}, errors.json, limits.csv, error_by_input.csv"
             + (", parity.png, error_vs_distance.png, limit_distance.png, error_by_input.png"
                if plots else ""))
    return doc


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _parity_plot(path: Path, y_true, preds) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
    for ax, ind in zip(axes, range(2), strict=True):
        sl = domain.output_block(domain.INDICATORS[ind], "max")
        t = 1e3 * y_true[:, sl].ravel()
        for (name, p), mk in zip(preds.items(), ("o", "x", "+"), strict=False):
            ax.loglog(t, 1e3 * p[:, sl].ravel(), mk, ms=2.5, alpha=0.5, label=name)
        lo, hi = t.min() / 1.2, t.max() * 1.2
        ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
        ax.set_xlabel(f"full solver {'PPV' if ind == 0 else 'KB_F,max'} [mm/s]")
        ax.set_ylabel("predicted [mm/s]")
        ax.set_title(f"{'PPV' if ind == 0 else 'KB_F,max'}, max component, all distances")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _distance_plot(path: Path, rows) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), sharey=True)
    models = list(dict.fromkeys(r["model"] for r in rows))
    for ax, ind in zip(axes, domain.INDICATORS, strict=True):
        for name, color in zip(models, ("tab:blue", "tab:orange", "tab:green"), strict=False):
            sel = [r for r in rows if r["model"] == name and r["indicator"] == ind]
            for comp, lw in (("max", 1.8), ("z", 0.8)) if name == "mlp" else (("max", 1.2),):
                rr = [r for r in sel if r["component"] == comp]
                d = [r["distance_m"] for r in rr]
                ax.semilogy(d, [100 * r["median_rel_err"] for r in rr], "-", color=color, lw=lw,
                            label=f"{name} {comp} median")
                ax.semilogy(d, [100 * r["p95_rel_err"] for r in rr], "--", color=color, lw=lw,
                            label=f"{name} {comp} p95")
        ax.axhline(100 * TARGET_MEDIAN, color="k", lw=0.6, ls="-")
        ax.axhline(100 * TARGET_P95, color="k", lw=0.6, ls="--")
        ax.set_xlabel("distance from the road axis [m]")
        ax.set_title("PPV" if ind == "ppv" else "KB_F,max")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("relative error on the test split [%]")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _limit_plot(path: Path, y_true, y_pred) -> None:
    """Model against full-solver limit distance, one panel per limit of
    :data:`PLANNING_LIMITS`; "not met within 24 m" drawn at 25 m."""
    plt = _plt()
    n = len(PLANNING_LIMITS)
    ncol = 3
    fig, axes = plt.subplots((n + ncol - 1) // ncol, ncol, figsize=(11, 3.6 * ((n + 2) // 3)),
                             squeeze=False)
    d0, d1 = float(domain.DISTANCES[0]), float(domain.DISTANCES[-1])
    for ax, (name, indicator, limit) in zip(axes.ravel(), PLANNING_LIMITS, strict=False):
        t = np.minimum(limit_distances(y_true, indicator, limit), d1 + 1)
        p = np.minimum(limit_distances(y_pred, indicator, limit), d1 + 1)
        sel = (t > d0) | (p > d0)
        ax.plot(t[sel], p[sel], "o", ms=2.5, alpha=0.4)
        ax.plot([d0, d1 + 1], [d0, d1 + 1], "k-", lw=0.8)
        for s in (-LIMIT_TOLERANCE_M, LIMIT_TOLERANCE_M):
            ax.plot([d0, d1 + 1], [d0 + s, d1 + 1 + s], "k:", lw=0.6)
        ax.set_title(f"{name}\n{'KB_F,max' if indicator == 'kbf_max' else 'PPV'} "
                     f"<= {1e3 * limit:g} mm/s ({int(sel.sum())} scenarios)", fontsize=8)
        ax.set_xlabel("full solver: met beyond [m]", fontsize=8)
        ax.set_ylabel("surrogate: met beyond [m]", fontsize=8)
        ax.set_xlim(d0 - 0.5, d1 + 1.5)
        ax.set_ylim(d0 - 0.5, d1 + 1.5)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.suptitle("Where the limit is met, surrogate against full solver (test split; "
                 "25 m = not met within 24 m)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


_INPUT_LABELS = {"height_m": ("hump height [mm]", 1e3), "length_m": ("hump length [m]", 1.0),
                 "speed_m_s": ("speed [km/h]", 3.6), "tyre_factor": ("tyre stiffness factor",
                                                                    1.0)}


def _input_plot(path: Path, by_input, vehicle: str | None) -> None:
    """The ensemble's median and p95 error per bin of each input (one panel each) and per
    shape; the vehicle's wheelbase marked on the length axis."""
    plt = _plt()
    rows = [r for r in by_input if r["model"] == "mlp"]
    fig, axes = plt.subplots(1, len(domain.CONTINUOUS) + 1, figsize=(15, 3.8), sharey=True)
    for ax, name in zip(axes, domain.CONTINUOUS, strict=False):
        label, scale = _INPUT_LABELS[name]
        rr = [r for r in rows if r["input"] == name]
        mid = [scale * np.sqrt(r["lo"] * r["hi"]) for r in rr]
        ax.plot(mid, [100 * r["median_rel_err"] for r in rr], "o-", label="median")
        ax.plot(mid, [100 * r["p95_rel_err"] for r in rr], "s--", label="p95")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3, which="both")
        if name == "length_m" and vehicle:
            from highfi.vehicle import PRESETS

            if vehicle in PRESETS:
                ax.axvline(PRESETS[vehicle].wheelbase_m, color="k", lw=0.7, ls=":",
                           label=f"wheelbase ({vehicle})")
    ax = axes[-1]
    rr = [r for r in rows if r["input"] == "shape"]
    pos = np.arange(len(rr))
    ax.bar(pos - 0.2, [100 * r["median_rel_err"] for r in rr], 0.4, label="median")
    ax.bar(pos + 0.2, [100 * r["p95_rel_err"] for r in rr], 0.4, label="p95")
    ax.set_xticks(pos, [r["bin"] for r in rr], fontsize=8)
    from matplotlib.ticker import FormatStrFormatter

    for a in axes:
        a.set_yscale("log")
        a.set_yticks([0.5, 1, 1.5, 2, 3, 5, 10, 20, 30, 50, 100])
        a.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        a.yaxis.set_minor_formatter(FormatStrFormatter(""))
        a.axhline(100 * TARGET_MEDIAN, color="k", lw=0.6)
        a.axhline(100 * TARGET_P95, color="k", lw=0.6, ls="--")
    lo = min(100 * r["median_rel_err"] for r in rows)
    hi = max(100 * r["p95_rel_err"] for r in rows)
    axes[0].set_ylim(0.8 * min(lo, 100 * TARGET_MEDIAN), 1.25 * max(hi, 100 * TARGET_P95))
    axes[0].set_ylabel("relative error, test split [%]")
    axes[1].legend(fontsize=7)
    fig.suptitle("Where in the domain the surrogate errs (all indicators, components and "
                 "distances pooled per bin)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
