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
