"""Benchmark: the vehicle's two time integrators on scenarios of the training design.

Run: python benchmarks/vehicle_integrator.py [--n 100] [--start 0] [--json FILE]
     python benchmarks/vehicle_integrator.py --disagreement SET_A SET_B [--top 10]

For each of ``--n`` scenarios of the ducarne2017 Sobol design (seed 0, from ``--start``)
the axle loads are computed three ways on the production Green's function's time grid:
DOP853 at the production tolerance (rtol 1e-5, the default up to code version 0.3.0), the
exact piecewise-linear integration "foh" (``highfi.vehicle.simulate(..., integrator="foh")``,
the default from 0.4.0 and what the shipped ducarne2017 set is made with), and DOP853 at
rtol 1e-11 as the reference. Printed:

- the error of each in the contact forces, max |P - P_ref| / largest static axle load,
  median / p95 / max over the scenarios, split by wheel lift-off;
- the error each carries into the 184 training outputs (PPV and KB_F,max, x y z max, 23
  distances, through the same superposition), |value / reference - 1|;
- wall time of the vehicle stage (effective profiles included) with each integrator, and of
  the whole ``highfi.pipeline.run``, medians, the two integrators alternated scenario by
  scenario, and their ratio.

With ``--disagreement SET_A SET_B`` (two training sets of the same design, made with the two
integrators) the scenarios are instead the ``--top`` ones in which the two sets' outputs
differ most (max over the 184 outputs of |a / b - 1|), and each is listed with the error
of either integrator against the reference: which of the two sets is off there.

Set OMP_NUM_THREADS=1 (as the dataset's workers do): the foh integrator's small matrix
exponentials are slowed many times by oversubscribed BLAS threads on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from highfi.pipeline import (
    decimated,
    free_field_velocity,
    get_green,
    indicators_from_velocity,
    run,
    scenario_loads,
)
from highfi.scenario import Result
from highfi.vehicle import get_vehicle, simulate
from surrogate import domain
from surrogate.dataset import arrays, design, load_dataset, result_row, scenarios_from_arrays


def reference_loads(s, gf):
    """DOP853 at rtol 1e-11 on the same record as :func:`scenario_loads`."""
    from highfi.pipeline import _record_timing

    veh = get_vehicle(s.vehicle)
    t_front, duration = _record_timing(veh.wheelbase_m, s.speed_m_s, gf)
    return simulate(veh, s.hump, s.speed_m_s, tyre_factor=s.tyre_factor, contact=s.contact,
                    duration_s=duration, dt_s=gf.dt_s, front_at_hump_s=t_front, rtol=1e-11,
                    integrator="dop853")


def outputs(s, gf, loads) -> np.ndarray:
    v = free_field_velocity(gf, loads)
    ppv, kbf = indicators_from_velocity(*decimated(v, gf.dt_s, gf.f_max_hz))
    return result_row(Result(s, gf.distances_m.copy(), ppv, kbf, "benchmark"))


def stats(a: np.ndarray) -> dict:
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "median": float(np.median(a)),
            "p95": float(np.quantile(a, 0.95)), "max": float(a.max())}


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def most_different(set_a: Path, set_b: Path, top: int, soil: str) -> tuple[list, list[dict]]:
    """The ``top`` scenarios of two sets (same scenario indices, same inputs) whose outputs
    differ most: (scenarios, [{"scenario_index", "set_difference"}])."""
    a, b = load_dataset(set_a), load_dataset(set_b)
    m = a.merge(b, on="scenario_index", suffixes=("_a", "_b"))
    if len(m) == 0:
        raise SystemExit(f"{set_a} and {set_b} share no scenario index")
    inputs = ("shape", *domain.CONTINUOUS)
    if any((m[c + "_a"] != m[c + "_b"]).any() for c in inputs):
        raise SystemExit(f"{set_a} and {set_b} have other inputs at the same scenario index")
    cols = list(domain.OUTPUT_COLUMNS)
    diff = np.abs(m[[c + "_a" for c in cols]].to_numpy(float)
                  / m[[c + "_b" for c in cols]].to_numpy(float) - 1).max(axis=1)
    order = np.argsort(diff)[::-1][:top]
    print(f"{len(m)} shared scenarios; max |a / b - 1| over the outputs: median "
          f"{np.median(diff):.1e}, p95 {np.quantile(diff, 0.95):.1e}, max {diff.max():.1e}")
    picked = m["scenario_index"].to_numpy()[order]
    shape_idx, cont, _ = arrays(a.set_index("scenario_index").loc[picked])
    info = [{"scenario_index": int(i), "set_difference": float(d)}
            for i, d in zip(picked, diff[order], strict=True)]
    return scenarios_from_arrays(shape_idx, cont, soil=soil), info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100, help="number of scenarios")
    p.add_argument("--start", type=int, default=0, help="first scenario of the design")
    p.add_argument("--soil", default="ducarne2017")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    p.add_argument("--disagreement", type=Path, nargs=2, metavar=("SET_A", "SET_B"),
                   help="instead of --n / --start: the scenarios in which these two sets differ "
                        "most")
    p.add_argument("--top", type=int, default=10, help="with --disagreement: how many")
    args = p.parse_args()
    gf = get_green(args.soil)
    info = None
    if args.disagreement:
        scenarios, info = most_different(*args.disagreement, args.top, args.soil)
        args.start = None
    else:
        scenarios = design(args.start + args.n, 0)[args.start:]
    run(scenarios[0])  # warm-up: caches the kernel spectrum
    rows = []
    for i, s in enumerate(scenarios):
        static = max(get_vehicle(s.vehicle).static_axle_loads_n)
        ref = reference_loads(s, gf)
        dop, t_dop = timed(scenario_loads, s, gf, integrator="dop853")
        foh, t_foh = timed(scenario_loads, s, gf, integrator="foh")
        _, t_run_dop = timed(run, s, integrator="dop853")
        _, t_run_foh = timed(run, s, integrator="foh")
        y_ref, y_dop, y_foh = (outputs(s, gf, x) for x in (ref, dop, foh))
        rows.append({
            "lift_off": bool(ref.force_n.min() <= 0.0),
            "force_err": {"dop853": float(np.abs(dop.force_n - ref.force_n).max() / static),
                          "foh": float(np.abs(foh.force_n - ref.force_n).max() / static)},
            "out_err": {"dop853": np.abs(y_dop / y_ref - 1), "foh": np.abs(y_foh / y_ref - 1)},
            "t_vehicle": {"dop853": t_dop, "foh": t_foh},
            "t_run": {"dop853": t_run_dop, "foh": t_run_foh}})
        if info is not None:
            info[i].update({name: float(rows[-1]["out_err"][name].max())
                            for name in ("dop853", "foh")})
            print(f"  scenario {info[i]['scenario_index']}: sets differ by "
                  f"{info[i]['set_difference']:.2e}; max error against the reference: "
                  f"dop853 {info[i]['dop853']:.2e}, foh {info[i]['foh']:.2e}", flush=True)
        elif (i + 1) % 10 == 0 or i + 1 == len(scenarios):
            print(f"  {i + 1}/{len(scenarios)} scenarios", flush=True)

    out: dict = {"n": len(rows), "start": args.start, "soil": args.soil}
    if info is not None:
        out["disagreement"] = {"sets": [str(s) for s in args.disagreement], "scenarios": info}
    lift = np.array([r["lift_off"] for r in rows])
    where = ("in which the two sets differ most" if info is not None
             else f"of the design from {args.start}")
    print(f"\n{len(rows)} scenarios {where}, {int(lift.sum())} with"
          " a wheel lift-off (reference: DOP853 at rtol 1e-11)")
    for name in ("dop853", "foh"):
        fe = np.array([r["force_err"][name] for r in rows])
        oe = np.array([r["out_err"][name] for r in rows])
        out[name] = {
            "force_err_all": stats(fe), "force_err_contact": stats(fe[~lift]),
            "force_err_lift_off": stats(fe[lift]),
            "output_err_all": stats(oe.ravel()), "output_err_contact": stats(oe[~lift].ravel()),
            "output_err_lift_off": stats(oe[lift].ravel()),
            "vehicle_s_median": float(np.median([r["t_vehicle"][name] for r in rows])),
            "run_s_median": float(np.median([r["t_run"][name] for r in rows]))}
        o = out[name]
        print(f"{name:7s} force error / static: median {o['force_err_all']['median']:.1e}, "
              f"p95 {o['force_err_all']['p95']:.1e}, max {o['force_err_all']['max']:.1e} "
              f"(lift-off: max {o['force_err_lift_off'].get('max', float('nan')):.1e})")
        print(f"        outputs |value / reference - 1|: median "
              f"{o['output_err_all']['median']:.1e}, p95 {o['output_err_all']['p95']:.1e}, "
              f"max {o['output_err_all']['max']:.1e}")
        print(f"        vehicle stage median {1e3 * o['vehicle_s_median']:.0f} ms, "
              f"whole run median {1e3 * o['run_s_median']:.0f} ms")
    rv = np.median([r["t_vehicle"]["dop853"] / r["t_vehicle"]["foh"] for r in rows])
    rr = np.median([r["t_run"]["dop853"] / r["t_run"]["foh"] for r in rows])
    out["speedup_vehicle_median"], out["speedup_run_median"] = float(rv), float(rr)
    print(f"speed-up of foh (median of per-scenario ratios): vehicle stage x{rv:.2f}, "
          f"whole run x{rr:.2f}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
