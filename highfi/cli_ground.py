"""``highfi green`` and ``highfi verify lamb|superposition``: the ground model's commands."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from highfi.errors import InputError, check_range


def _tqdm_progress(desc: str):
    from tqdm import tqdm

    bar = None

    def progress(n: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit="step", file=sys.stderr)
        bar.update(n - bar.n)
        if n >= total:
            bar.close()

    return progress


def resolve_soil(name: str):
    """A built-in soil id or a TOML file."""
    from highfi.soil import SOIL_PRESETS, load_soil

    if name in SOIL_PRESETS:
        return SOIL_PRESETS[name]
    p = Path(name)
    if p.suffix.lower() == ".toml" or p.exists():
        return load_soil(p)
    raise InputError(f"--soil = {name!r} is neither a built-in soil ({', '.join(SOIL_PRESETS)})"
                     " nor a TOML file")


def run_green(args: argparse.Namespace) -> int:
    from highfi.green import TEST_GREEN, compute_green_function, production_green, save_green
    from highfi.mesh import estimate_memory
    from highfi.pipeline import green_path

    soil = resolve_soil(args.soil)
    spec = production_green(soil) if args.spec == "production" else TEST_GREEN
    if args.duration_s is not None:
        spec = replace(spec, duration_s=check_range("--duration-s", args.duration_s, 0.1, 20,
                                                    "s"))
    if args.precision is not None:
        spec = replace(spec, precision=args.precision)
    out = Path(args.out) if args.out else green_path(soil.id)
    limit = check_range("--max-memory-gb", args.max_memory_gb, 0.1, 1e4, "GB") * 2**30
    est = estimate_memory(soil, spec.quarter_mesh, spec.factor_precision)
    print(f"soil {soil.id}: h = {spec.mesh.h_m:.4g} m, quarter model {est} "
          f"({spec.factor_precision} precision)", file=sys.stderr)
    print(f"{spec.n_steps} Newmark steps of {spec.dt_s:g} s; receivers "
          f"{spec.distances_m[0]:g}-{spec.distances_m[-1]:g} m; path |x| <= "
          f"{spec.path_half_length_m:g} m", file=sys.stderr)
    gf = compute_green_function(soil, spec, max_memory_bytes=limit,
                                progress=_tqdm_progress("Green's function"))
    save_green(gf, out)
    t = gf.meta["timings_s"]
    print(f"wrote {out} ({gf.meta['n_dofs']} DOF, solver {gf.meta['solver']}; assembly "
          f"{t['assembly']:.1f} s, factorisation {t['factorize']:.1f} s, "
          f"{t['per_step']:.3f} s per step)", file=sys.stderr)
    return 0


def run_verify_lamb(args: argparse.Namespace) -> int:
    from highfi.verify import LAMB_FULL, LAMB_QUICK, lamb_check

    config = LAMB_QUICK if args.quick else LAMB_FULL
    if args.h_m is not None:
        check_range("--h-m", args.h_m, 0.05, 1.0, "m")
        config = replace(config, h_m=args.h_m)
    res = lamb_check(config, args.out, progress=_tqdm_progress("Lamb's problem"))
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"Lamb's problem: {res['n_dofs']} DOF, h = {res['h_m']:g} m "
          f"({res['elements_per_shear_wavelength_at_f_max']:.1f} elements per shear wavelength"
          f" at {res['f_max_hz']:g} Hz), dt = {res['dt_s']:g} s, Ricker "
          f"{config.peak_frequency_hz:g} Hz")
    print(f"{'r [m]':>6} {'peak FE':>10} {'peak exact':>11} {'error':>7} {'t_pk FE':>8}"
          f" {'t_pk ex':>8} {'corr':>6} {'reflect':>8}")
    for r in res["distances"]:
        print(f"{r['distance_m']:6.0f} {r['peak_fe_m_s']:10.3e} {r['peak_exact_m_s']:11.3e}"
              f" {100 * r['peak_error']:+6.1f}% {r['t_peak_fe_s']:8.3f} {r['t_peak_exact_s']:8.3f}"
              f" {r['correlation']:6.3f} " + _reflection(r['boundary_reflection']))
    if args.out:
        print(f"wrote {Path(args.out) / 'lamb.npz'}, lamb.json, lamb.png")
    return 0


def _reflection(value: float | None) -> str:
    """The boundary reflection column: a percentage, or why there is none."""
    if value is None:
        return "not measured (record too short)"
    return f"{100 * value:7.1f}%"


def run_verify_superposition(args: argparse.Namespace) -> int:
    from highfi.green import TEST_GREEN, production_green
    from highfi.verify import superposition_check

    soil = resolve_soil(args.soil)
    spec = production_green(soil) if args.spec == "production" else TEST_GREEN
    res = superposition_check(soil, spec,
                              progress=_tqdm_progress("direct FE run"))
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"Green's-function superposition against the direct FE run ({res['n_dofs']} DOF)")
    for c, v in res["max_rel_ppv_diff_per_component"].items():
        print(f"  {c:>3}: max relative PPV difference {100 * v:.3f} %")
    print(f"max_rel_ppv_diff = {res['max_rel_ppv_diff']:.4g}")
    if args.spec != "production":
        print("note: the small test mesh's margins are too short for the x component to be "
              "translation invariant, so its x differs (docs/ground.md, section 10); y and z "
              "are the check here. On the production mesh (--spec production, hours) every "
              "component agrees to 5e-4 (docs/superposition_production.json).")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("green", help="compute and store a soil's Green's functions",
                       description="One FE run of the soil's quarter model (unit impulse at "
                       "the wheel track), stored atomically with its manifest.")
    p.add_argument("--soil", default="ducarne2017", help="built-in soil id or a TOML file")
    p.add_argument("--out", default=None,
                   help="output .npz (default data/green/<soil id>/green.npz)")
    p.add_argument("--spec", default="production", choices=("production", "test"),
                   help="mesh and time-step spec (production, or a small test mesh)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="length of the recorded impulse response in s (spec default)")
    p.add_argument("--precision", choices=("single", "double", "auto"), default=None,
                   help="of the sparse factorisation (default auto: single with PARDISO, "
                        "else double)")
    p.add_argument("--max-memory-gb", type=float, default=12.0,
                   help="refuse a model whose estimated peak memory exceeds this (GB)")
    p.set_defaults(func=run_green)

    v = sub.add_parser("verify", help="verification runs of the ground model")
    vs = v.add_subparsers(dest="check", required=True, parser_class=type(v))
    lamb = vs.add_parser("lamb", help="Lamb's problem against the closed form (Pekeris)")
    lamb.add_argument("--out", default=None, help="directory for lamb.npz, lamb.json, lamb.png")
    lamb.add_argument("--quick", action="store_true", help="small, coarse version (seconds)")
    lamb.add_argument("--json", action="store_true", help="print the results as JSON")
    lamb.add_argument("--h-m", type=float, default=None,
                      help="horizontal element size in m, dividing 1 m (default: what the "
                           "production rule gives the Lamb soil, 1/3 m)")
    lamb.set_defaults(func=run_verify_lamb)
    sp = vs.add_parser("superposition", help="Green's functions against the direct FE run")
    sp.add_argument("--soil", default="ducarne2017", help="built-in soil id or a TOML file")
    sp.add_argument("--spec", default="test", choices=("test", "production"),
                    help="mesh (default: the small test mesh; production takes hours)")
    sp.add_argument("--json", action="store_true", help="print the result as JSON")
    sp.set_defaults(func=run_verify_superposition)
