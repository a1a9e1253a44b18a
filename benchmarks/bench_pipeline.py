"""Benchmark: one scenario through the Green's-function path, and (optionally) the direct
FE run of the same scenario on the same mesh.

Run: python benchmarks/bench_pipeline.py [--repeat N] [--direct] [--soil ducarne2017]
Prints the median wall time of ``highfi.run`` (vehicle model included; Green's function
loaded and its spectrum cached by a warm-up call) and its parts, for a new hump (the tyre's
effective-profile cache cleared before each call) and for the same hump at another speed
(the profiles reused, as when a user changes only the speed). With ``--direct`` it also
runs the direct moving-load FE reference once (tens of minutes on the production mesh) and
prints the speed-up and the PPV agreement.
Targets (issue 4): <= 0.3 s per scenario; >= 1000x faster than the direct run.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _common import median_time  # benchmarks/ sibling module

from highfi.green import superpose, tapered_axle_forces
from highfi.pipeline import (
    F_CUT_FACTOR,
    decimated,
    get_green,
    indicators_from_velocity,
    postprocess,
    run,
    scenario_loads,
)
from highfi.road import Hump
from highfi.scenario import Scenario
from highfi.tyre import effective_profile


def cold(fn):
    """``fn`` with the effective-profile cache cleared first: what a new hump costs."""
    def call():
        effective_profile.cache_clear()
        return fn()
    return call


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=9)
    p.add_argument("--soil", default="ducarne2017")
    p.add_argument("--direct", action="store_true", help="also time the direct FE run")
    p.add_argument("--json-out", default=None, help="write the figures to this JSON file")
    args = p.parse_args()
    s = Scenario(Hump.default("flat-top"), 30 / 3.6, soil=args.soil)
    t0 = time.perf_counter()
    gf = get_green(args.soil)
    t_load = time.perf_counter() - t0
    t_run = median_time(cold(lambda: run(s)), args.repeat)  # warm-up caches the kernel spectrum
    speeds = iter(np.tile([25.0, 35.0], args.repeat + 1) / 3.6)   # the same hump, other speeds
    t_run_speed = median_time(lambda: run(Scenario(s.hump, next(speeds), soil=args.soil)),
                              args.repeat)
    loads = scenario_loads(s, gf)
    t_vehicle = median_time(cold(lambda: scenario_loads(s, gf)), args.repeat)
    half = gf.meta["spec"]["mesh"]["x_range_m"][1]
    forces = tapered_axle_forces(loads.x_m, loads.force_n, half, gf.taper_m)
    f_cut = F_CUT_FACTOR * gf.f_max_hz
    t_sup = median_time(lambda: superpose(gf, loads.x_m, forces, f_cut), args.repeat)
    v = superpose(gf, loads.x_m, forces, f_cut)
    def post():
        return indicators_from_velocity(*decimated(postprocess(v, gf.dt_s, gf.f_max_hz),
                                                   gf.dt_s, gf.f_max_hz))

    t_ind = median_time(post, args.repeat)
    out = {"green_file_load_s": t_load, "run_median_s": t_run,
           "run_same_hump_other_speed_median_s": t_run_speed, "vehicle_median_s": t_vehicle,
           "superposition_median_s": t_sup, "indicators_median_s": t_ind,
           "n_samples": int(loads.t_s.size), "dt_s": gf.dt_s, "n_dofs": gf.meta["n_dofs"]}
    print(f"Green's function ({gf.meta['n_dofs']} DOF mesh) loaded in {t_load:.2f} s")
    print(f"run(scenario), median of {args.repeat}: {t_run * 1e3:.0f} ms"
          f"  (vehicle {t_vehicle * 1e3:.0f} ms, superposition {t_sup * 1e3:.0f} ms,"
          f" filters+indicators {t_ind * 1e3:.0f} ms; {loads.t_s.size} samples)")
    print(f"run(scenario), same hump at 25 / 35 km/h (tyre profiles reused), median of "
          f"{args.repeat}: {t_run_speed * 1e3:.0f} ms")
    if args.direct:
        t0 = time.perf_counter()
        d = run(s, "direct")
        t_direct = time.perf_counter() - t0
        g = run(s)
        rel = {c: float(np.max(np.abs(g.ppv_m_s[c] / d.ppv_m_s[c] - 1)))
               for c in ("x", "y", "z", "max")}
        out.update(direct_s=t_direct, speedup=t_direct / t_run, max_rel_ppv_diff=rel,
                   ppv_direct_mm_s={c: (1e3 * d.ppv_m_s[c]).tolist() for c in rel},
                   ppv_green_mm_s={c: (1e3 * g.ppv_m_s[c]).tolist() for c in rel})
        print(f"direct FE run: {t_direct:.0f} s; speed-up {t_direct / t_run:.0f}x")
        print("max relative PPV difference green vs direct: "
              + ", ".join(f"{c} {100 * v:.2f} %" for c, v in rel.items()))
    if args.json_out:
        with open(args.json_out, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
