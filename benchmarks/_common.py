"""Helpers the benchmark scripts share (imported as a sibling module: the scripts run as
``python benchmarks/<name>.py``, which puts this directory on sys.path)."""

from __future__ import annotations

import statistics
import time
from dataclasses import replace


def median_time(fn, repeat: int, *, warmup: bool = True) -> float:
    """Median wall time (s) of ``repeat`` calls of ``fn``, after one untimed call."""
    if warmup:
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


#: The smaller domain of the convergence studies: load path |x| <= 6 m, 6 m graded margins
#: (all of them the absorbing layer: the production's 10 m does not fit), 15 m deep,
#: receivers to 24 m (the production mesh otherwise).
REDUCED_DOMAIN = {"x_range_m": (-6.0, 6.0), "margin_m": 6.0, "depth_m": 15.0,
                  "absorbing_width_m": None}


def validation_case_row(**changes) -> dict:
    """Green's functions of ducarne2017 on the reduced domain with ``changes`` to the
    production spec (``h_m`` goes to the mesh, the rest to the GreenSpec), then the seed's
    validation case (Volvo FL6, 30 km/h, 54 mm flat-top) through them: DOF, seconds and
    PPV / KB_F,max ("max" over components, mm/s) at 8 and 24 m."""
    from highfi.green import PRODUCTION_GREEN, compute_green_function
    from highfi.mesh import PRODUCTION_SPEC
    from highfi.pipeline import run
    from highfi.road import Hump
    from highfi.scenario import Scenario
    from highfi.soil import DUCARNE2017

    mesh = replace(PRODUCTION_SPEC, **REDUCED_DOMAIN,
                   **({"h_m": changes.pop("h_m")} if "h_m" in changes else {}))
    # "max" is z here: the x component's second (reciprocity) run is not needed
    spec = replace(PRODUCTION_GREEN, mesh=mesh, duration_s=1.2, taper_m=2.0,
                   x_by_reciprocity=False, **changes)
    t0 = time.perf_counter()
    gf = compute_green_function(DUCARNE2017, spec)
    res = run(Scenario(Hump.default("flat-top"), 30 / 3.6), green=gf)
    return {"n_dofs": gf.meta["n_dofs"], "seconds": time.perf_counter() - t0,
            **{f"{k}_{d}m_mm_s": 1e3 * float(getattr(res, k)["max"][d - 2])
               for k in ("ppv_m_s", "kbf_max_m_s") for d in (8, 24)}}


def member_screen_config(epochs: int, threads: int):
    """One member of the registered recipe (5 x 128, SiLU, L1, "modal" features,
    "components" outputs, seed 0: the registered split), for ``epochs`` epochs: what the
    one-member screens (surrogate_heads.py, surrogate_shape_expert.py) train."""
    from surrogate.config import TrainConfig

    return TrainConfig(hidden=(128,) * 5, n_members=1, max_epochs=epochs, patience=epochs,
                       threads=threads, seed=0, loss="l1", features="modal",
                       outputs="components")


def load_modal_set(data: str):
    """(table, shape index, continuous inputs, outputs (m/s), ln outputs, "modal"
    features) of a training set."""
    import numpy as np

    from surrogate import domain
    from surrogate.dataset import arrays, load_dataset

    df = load_dataset(data)
    s, c, y = arrays(df)
    return df, s, c, y, np.log(y), domain.features(s, c, feature_set="modal")


def member_scores(ens, x, y, rows) -> dict:
    """The ensemble's relative errors on ``rows`` (each member's "max" its largest
    component, as predict does): median, worst median, worst p95 (and its cell), the
    cells' p95 (min, median, max), the worst p95 of the near road's x and y cells
    (2-4 m), and the cells at the 1.5 % median and 5 % p95 targets."""
    import numpy as np
    import torch

    from surrogate import domain
    from surrogate.metrics import relative_error

    with torch.no_grad():
        logs = ens.log_outputs(torch.as_tensor(x[rows], dtype=torch.float32)).numpy()
    pred = domain.complete_outputs(logs).mean(0)
    err = relative_error(y[rows], np.exp(pred.astype(np.float64)))
    p95, med = np.quantile(err, 0.95, axis=0), np.median(err, axis=0)
    near = [j for j, n in enumerate(domain.OUTPUT_COLUMNS)
            if n.rsplit("_", 2)[-2] in ("x", "y") and int(n[-3:-1]) <= 4]
    return {"median": float(np.median(err)), "worst_median": float(med.max()),
            "worst_p95": float(p95.max()),
            "worst_p95_cell": domain.OUTPUT_COLUMNS[int(p95.argmax())],
            "cell_p95_min_median_max": [float(v) for v in np.quantile(p95, [0, 0.5, 1])],
            "near_xy_worst_p95": float(p95[near].max()),
            "cells_median": int((med <= 0.015).sum()), "cells_p95": int((p95 <= 0.05).sum())}


def split_scores(summary: dict) -> dict:
    """The figures a benchmark prints of a :func:`surrogate.metrics.error_summary`: overall
    median, worst median and worst p95 (with their cells) and the cells at the 1.5 %
    median target."""
    import numpy as np

    med = np.array(list(summary["median"].values()))
    p95 = np.array(list(summary["p95"].values()))
    cols = list(summary["median"])
    return {"overall_median": float(summary["overall_median"]),
            "worst_median": float(summary["worst_median"]),
            "worst_median_cell": cols[int(med.argmax())],
            "worst_p95": float(summary["worst_p95"]),
            "worst_p95_cell": cols[int(p95.argmax())],
            "cells_at_median_target": int((med <= 0.015).sum()), "n_cells": len(med)}


def scores_line(name: str, sc: dict, width: int = 10) -> str:
    """One printed line of :func:`split_scores`."""
    return (f"{name:>{width}}: overall median {100 * sc['overall_median']:.3f} %, worst "
            f"median {100 * sc['worst_median']:.2f} % ({sc['worst_median_cell']}), worst p95 "
            f"{100 * sc['worst_p95']:.2f} % ({sc['worst_p95_cell']}), cells at the median "
            f"target {sc['cells_at_median_target']}/{sc['n_cells']}")
