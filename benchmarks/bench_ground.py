"""Benchmarks of the 3D ground model (not timed tests): run by hand, numbers in docs/ground.md.

    python benchmarks/bench_ground.py solvers [--spec production|medium|small|quarter]
                                              [--solvers pardiso,superlu] [--steps 20]
                                              [--single] [--rhs 23]
    python benchmarks/bench_ground.py assembly [--elements 20000]
    python benchmarks/bench_ground.py lamb [--h 0.5] [--fp 12] [--mass mixed,consistent]
    python benchmarks/bench_ground.py convergence [--hs 1,0.5,0.333333333333,0.25]

* ``solvers``: for each solver, in its own subprocess (so peak memory is per solver):
  DOFs, assembly, K_eff factorisation, time per Newmark step (two mat-vecs + one solve),
  factor non-zeros and peak resident memory; ``--single`` adds PARDISO in single
  precision, ``--rhs 23`` times steps with 23 right-hand sides (the x-by-reciprocity run).
* ``assembly``: generic scikit-fem vector-Hex1 assembly versus the fast box assembly.
* ``lamb``: Lamb's problem at 4-24 m (the DESIGN 3.5 probe set-up: c_S = 100 m/s,
  nu = 1/4, 12 Hz Ricker, h = 0.5 m, dt = 1 ms) against highfi.lamb: peak error, time of
  the peak, correlation, per mass matrix.
* ``convergence``: layered seed soil (ducarne2017), quarter model, vertical Ricker force
  (10 Hz, content to 25 Hz) at the wheel-track node x = 0, y = 1 m, v_z at 4, 8, 12 m for
  h = 1, 1/2, 1/3, 1/4 m (same dt): differences to the finest mesh.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from highfi.ground import (  # noqa: E402
    available_solvers,
    lamb_fe_run,
    model_from_mesh,
    newmark_steps,
    newmark_system,
    point_load_response,
)
from highfi.mesh import PRODUCTION_SPEC, TEST_SPEC, MeshSpec, build_mesh, estimate_memory  # noqa: E402
from highfi.soil import DUCARNE2017  # noqa: E402

SPECS = {
    "production": PRODUCTION_SPEC,
    "medium": MeshSpec(f_max_hz=20.0, h_m=0.5, x_range_m=(-6.0, 6.0), y_max_m=10.0,
                       margin_m=5.0, depth_m=12.0),
    "small": TEST_SPEC,
    # quarter models (x >= 0) of the Green's-function runs, h = 1/2 and 1/3 m
    "quarter": replace(PRODUCTION_SPEC, symmetric_x=True, x_range_m=(0.0, 12.0)),
    "quarter3": replace(PRODUCTION_SPEC, h_m=1 / 3, symmetric_x=True, x_range_m=(0.0, 12.0)),
}


def _rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def worker(spec_name: str, solver: str, steps: int, dt: float, mtype: int | None,
           precision: str = "double", nrhs: int = 1) -> dict:
    spec = SPECS[spec_name]
    t0 = time.perf_counter()
    mesh = build_mesh(DUCARNE2017, spec)
    model = model_from_mesh(mesh)
    t1 = time.perf_counter()
    opts = {} if mtype is None else {"mtype": mtype}
    if precision != "double":
        opts["precision"] = precision
    system = newmark_system(model, dt, solver, **opts)
    t2 = time.perf_counter()
    node = mesh.node_at(0.0, 1.0, 0.0)
    dof = model.dofs([node], 2)
    rec = model.dofs(mesh.receiver_nodes([2, 3]), 2)
    if nrhs == 1:
        def loads(n):
            return (dof, [-1e4]) if n == 0 else None
        columns = None
    else:  # the x run of the Green's functions: one impulse per right-hand side
        first = np.zeros((model.n_dofs, nrhs))
        first[model.dofs(mesh.receiver_nodes(range(2, 2 + nrhs)), 2), np.arange(nrhs)] = 1.0

        def loads(n):
            return first if n == 0 else None
        columns = nrhs
    t3 = time.perf_counter()
    for _ in newmark_steps(system, loads, steps, rec, columns=columns):
        pass
    t4 = time.perf_counter()
    name = solver + (f"(mtype {mtype})" if mtype else "") + (
        f" {precision}" if precision != "double" else "") + (f" x{nrhs}" if nrhs > 1 else "")
    return {"spec": spec_name, "solver": name, "nrhs": nrhs,
            "n_dofs": model.n_dofs, "nnz": int(model.K.nnz), "assembly_s": t1 - t0,
            "factorize_s": t2 - t1, "per_step_s": (t4 - t3) / steps,
            "factor_nnz": int(getattr(system.factor, "factor_nnz", -1)),
            "peak_rss_gb": _rss_gb(),
            "estimate_gb": estimate_memory(DUCARNE2017, spec).total_bytes / 1024**3}


def bench_solvers(args) -> None:
    solvers = args.solvers.split(",") if args.solvers else list(available_solvers())
    est = estimate_memory(DUCARNE2017, SPECS[args.spec])
    print(f"spec {args.spec}: {est}")
    rows = []
    for s in solvers:
        variants = [(None, "double")]
        if s == "pardiso" and args.pardiso_unsymmetric:
            variants.append((11, "double"))
        if s == "pardiso" and args.single:
            variants.append((None, "single"))
        for mt, prec in variants:
            cmd = [sys.executable, __file__, "_worker", args.spec, s, str(args.steps),
                   str(args.dt), str(mt or 0), prec, str(args.rhs)]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
            if p.returncode != 0:
                print(f"{s}: failed (exit {p.returncode}) after {time.perf_counter() - t0:.0f}"
                      f" s\n{p.stderr[-2000:]}")
                continue
            rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(json.dumps(rows[-1]))
    print(f"\n{'solver':<20}{'DOF':>9}{'assembly s':>12}{'factor s':>10}{'step s':>9}"
          f"{'factor nnz':>13}{'peak GB':>9}{'est. GB':>9}")
    for r in rows:
        print(f"{r['solver']:<20}{r['n_dofs']:>9}{r['assembly_s']:>12.1f}{r['factorize_s']:>10.1f}"
              f"{r['per_step_s']:>9.3f}{r['factor_nnz'] / 1e6:>12.0f}M{r['peak_rss_gb']:>9.2f}"
              f"{r['estimate_gb']:>9.2f}")


def bench_assembly(args) -> None:
    from skfem import Basis, BilinearForm, ElementHex1, ElementVector
    from skfem.helpers import ddot, div, sym_grad

    from highfi.ground import assemble_matrices

    n_side = round((args.elements / 2) ** (1 / 3))
    spec = MeshSpec(f_max_hz=10.0, h_m=1.0, x_range_m=(0.0, float(2 * n_side)),
                    y_max_m=float(n_side), margin_m=0.0, depth_m=float(n_side))
    mesh = build_mesh(DUCARNE2017, spec)
    print(mesh.summary())
    t0 = time.perf_counter()
    assemble_matrices(mesh)
    t1 = time.perf_counter()
    print(f"fast box assembly (K, M, C): {t1 - t0:.2f} s")
    m = mesh.skfem_mesh()
    b = Basis(m, ElementVector(ElementHex1()), intorder=2)  # 2x2x2 Gauss (exact here)

    @BilinearForm
    def k(u, v, w):
        return w.lam * div(u) * div(v) + 2 * w.mu * ddot(sym_grad(u), sym_grad(v))

    lam = np.array([x.lame_lambda_pa for x in mesh.materials])[mesh.element_material]
    mu = np.array([x.shear_modulus_pa for x in mesh.materials])[mesh.element_material]
    ones = np.ones(b.X.shape[-1])
    t2 = time.perf_counter()
    k.assemble(b, lam=lam[:, None] * ones, mu=mu[:, None] * ones)
    t3 = time.perf_counter()
    print(f"scikit-fem generic assembly (K only): {t3 - t2:.2f} s "
          f"({(t3 - t2) / mesh.n_elements * 1e5:.1f} s per 100k elements)")
    big = build_mesh(DUCARNE2017, PRODUCTION_SPEC)
    t4 = time.perf_counter()
    model_from_mesh(big)
    print(f"production model ({big.n_elements} elements): fast assembly of K, M, C + "
          f"dashpots {time.perf_counter() - t4:.1f} s")


def bench_lamb(args) -> None:
    dist = tuple(float(d) for d in range(4, 25, 4))
    for mass in args.mass.split(","):
        run = lamb_fe_run(h_m=args.h, peak_frequency_hz=args.fp, distances_m=dist,
                          dt_s=args.dt, duration_s=args.duration, extent_m=args.extent,
                          margin_m=args.margin, depth_m=args.depth, mass=mass,
                          deep_grading_from_m=args.deep_from)
        ref = run.reference()
        print(f"\nLamb, mass {mass}: {run.n_dofs} DOF, h = {run.h_m} m, timings "
              + ", ".join(f"{k} {v:.2f} s" for k, v in run.timings_s.items()))
        print(f"{'r m':>6}{'peak FE/exact-1':>17}{'t_peak FE s':>13}{'exact s':>9}"
              f"{'corr':>7}")
        c_r = 0.9194 * 100.0
        for i, r in enumerate(run.distances_m):
            fe, rf = run.velocity_z_m_s[i], ref[i]
            w = run.t_s < 1.5 / args.fp + r / c_r + 1.0 / args.fp
            pk = np.max(np.abs(fe[w])) / np.max(np.abs(rf[w])) - 1
            tf = run.t_s[np.argmax(np.abs(fe[w]))]
            tr = run.t_s[np.argmax(np.abs(rf[w]))]
            cc = np.corrcoef(fe[w], rf[w])[0, 1]
            print(f"{r:>6.0f}{100 * pk:>16.1f}%{tf:>13.4f}{tr:>9.4f}{cc:>7.3f}")


def bench_convergence(args) -> None:
    from highfi.lamb import ricker

    hs = [float(h) for h in args.hs.split(",")]
    dist = [4.0, 8.0, 12.0]
    out = {}
    for h in hs:
        spec = MeshSpec(f_max_hz=2.5 * args.fp, h_m=h, x_range_m=(0.0, 4.0), y_max_m=13.0,
                        margin_m=6.0, depth_m=15.0, symmetric_x=True)
        t0 = time.perf_counter()
        mesh = build_mesh(DUCARNE2017, spec)
        model = model_from_mesh(mesh)
        system = newmark_system(model, args.dt)
        nt = int(round(args.duration / args.dt)) + 1
        t = np.arange(nt) * args.dt
        load = 1e4 * ricker(t, args.fp)
        _, v, _ = point_load_response(system, mesh.node_at(0.0, 1.0, 0.0), -2 * load,
                                      args.dt, mesh.receiver_nodes(dist))
        out[h] = v[2]
        print(f"h = {h:.3f} m: {model.n_dofs} DOF, {time.perf_counter() - t0:.0f} s, "
              f"PPV_z at {dist} m: " + ", ".join(f"{np.max(np.abs(x)):.3e}" for x in v[2]))
    ref = out[hs[-1]]
    for h in hs[:-1]:
        d = out[h]
        rel = [np.linalg.norm(d[i] - ref[i]) / np.linalg.norm(ref[i]) for i in range(len(dist))]
        ppv = [np.max(np.abs(d[i])) / np.max(np.abs(ref[i])) - 1 for i in range(len(dist))]
        print(f"h = {h:.3f} vs h = {hs[-1]:.3f}: rel. L2 diff of v_z "
              + ", ".join(f"{100 * x:.1f}%" for x in rel) + "; PPV diff "
              + ", ".join(f"{100 * x:+.1f}%" for x in ppv))


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_worker":
        spec, solver, steps, dt, mt, prec, nrhs = argv[1:8]
        print(json.dumps(worker(spec, solver, int(steps), float(dt), int(mt) or None, prec,
                                int(nrhs))))
        return
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("solvers")
    s.add_argument("--spec", choices=tuple(SPECS), default="medium")
    s.add_argument("--solvers", default="")
    s.add_argument("--steps", type=int, default=20)
    s.add_argument("--dt", type=float, default=0.0025)
    s.add_argument("--pardiso-unsymmetric", action="store_true",
                   help="also run PARDISO with mtype 11 (full unsymmetric matrix)")
    s.add_argument("--single", action="store_true",
                   help="also run PARDISO in single precision (iparm[27] = 1)")
    s.add_argument("--rhs", type=int, default=1,
                   help="right-hand sides per step (23: the x run of the Green's functions)")
    a = sub.add_parser("assembly")
    a.add_argument("--elements", type=int, default=20000)
    la = sub.add_parser("lamb")
    la.add_argument("--h", type=float, default=0.5)
    la.add_argument("--fp", type=float, default=12.0)
    la.add_argument("--dt", type=float, default=0.001)
    la.add_argument("--duration", type=float, default=0.55)
    la.add_argument("--extent", type=float, default=26.0)
    la.add_argument("--margin", type=float, default=8.0)
    la.add_argument("--depth", type=float, default=25.0)
    la.add_argument("--deep-from", type=float, default=8.0,
                    help="depth below which z elements grow to 4 h (MeshSpec)")
    la.add_argument("--mass", default="mixed,consistent")
    c = sub.add_parser("convergence")
    c.add_argument("--hs", default="1,0.5,0.333333333333,0.25")
    c.add_argument("--fp", type=float, default=10.0)
    c.add_argument("--dt", type=float, default=0.002)
    c.add_argument("--duration", type=float, default=0.5)
    args = ap.parse_args(argv)
    {"solvers": bench_solvers, "assembly": bench_assembly, "lamb": bench_lamb,
     "convergence": bench_convergence}[args.cmd](args)


if __name__ == "__main__":
    main()
