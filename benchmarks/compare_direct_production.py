"""Green's-function superposition against the direct moving-load FE run on the production
mesh, for the seed's validation case (Volvo FL6, 30 km/h, 54 mm flat-top).

Run: python benchmarks/compare_direct_production.py [--duration-s 3.0] [--out FILE.json]
                                                    [--direct-from EARLIER.json]
Both methods get the same tapered axle loads and the same post-processing (f_max
low-pass, 0.5 Hz high-pass); the record is cut to --duration-s (both axle events are
inside 3 s) to keep the direct run affordable (~0.8 s per step on 470k DOF, 20 min).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from highfi.cli_ground import _tqdm_progress
from highfi.green import (
    green_mesh_spec,
    mesh_spec_from_dict,
    superpose,
    tapered_axle_forces,
)
from highfi.pipeline import (
    F_CUT_FACTOR,
    _direct_velocity,
    decimated,
    get_green,
    indicators_from_velocity,
    postprocess,
    scenario_loads,
)
from highfi.road import Hump
from highfi.scenario import Scenario


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=float, default=3.0)
    p.add_argument("--out", default="docs/superposition_production.json")
    p.add_argument("--direct-from", default=None, metavar="JSON",
                   help="reuse the direct run of an earlier output of this script (same "
                        "scenario, record and mesh; the direct run does not depend on the "
                        "Green's functions) instead of 20 more minutes of FE")
    args = p.parse_args()
    gf = get_green("ducarne2017")
    s = Scenario(Hump.default("flat-top"), 30 / 3.6)
    loads = scenario_loads(s, gf)
    n = int(round(args.duration_s / gf.dt_s)) + 1
    half = gf.meta["spec"]["mesh"]["x_range_m"][1]

    class Cut:  # the same loads, cut to the record length
        t_s = loads.t_s[:n]
        x_m = loads.x_m[:, :n]

    forces = tapered_axle_forces(Cut.x_m, loads.force_n[:, :n], half, gf.taper_m)
    t0 = time.perf_counter()
    vg = superpose(gf, Cut.x_m, forces, F_CUT_FACTOR * gf.f_max_hz)
    t_green = time.perf_counter() - t0
    res = {}
    if args.direct_from:
        old = json.loads(open(args.direct_from).read())
        same = (old["scenario"] == s.to_dict() and old["n_steps"] == n
                and mesh_spec_from_dict(old["mesh"]) == green_mesh_spec(gf))
        if not same:
            sys.exit(f"{args.direct_from}: another scenario, record or mesh; run without "
                     "--direct-from")
        res["direct"], t_direct = old["direct"], old["t_direct_s"]
        runs = (("green", vg),)
    else:
        t0 = time.perf_counter()
        vd = _direct_velocity(gf, Cut, forces, _tqdm_progress("direct FE run"))
        t_direct = time.perf_counter() - t0
        runs = (("green", vg), ("direct", vd))
    for name, v in runs:
        ppv, kbf = indicators_from_velocity(*decimated(postprocess(v, gf.dt_s, gf.f_max_hz),
                                                       gf.dt_s, gf.f_max_hz))
        res[name] = {"ppv_mm_s": {c: (1e3 * a).tolist() for c, a in ppv.items()},
                     "kbf_max_mm_s": {c: (1e3 * a).tolist() for c, a in kbf.items()}}
    rel = {k: {c: float(np.max(np.abs(np.array(res["green"][k][c]) /
                                       np.array(res["direct"][k][c]) - 1)))
               for c in ("x", "y", "z", "max")} for k in ("ppv_mm_s", "kbf_max_mm_s")}
    out = {"scenario": s.to_dict(), "duration_s": args.duration_s, "n_steps": n,
           "n_dofs_green_quarter_model": gf.meta["n_dofs"], "t_green_superposition_s": t_green,
           "t_direct_s": t_direct, "mesh": gf.meta["spec"]["mesh"],
           "x_component": gf.meta.get("x_component", "translation"),
           "max_rel_diff": rel, **res,
           "distances_m": gf.distances_m.tolist()}
    with open(args.out, "w") as fh:
        json.dump(out, fh, indent=2)
    print(json.dumps({"max_rel_diff": rel, "t_direct_s": t_direct}, indent=2))
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
