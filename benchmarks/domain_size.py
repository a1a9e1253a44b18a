"""Domain size on the seed's soil: how far the absorbing faces must be for translation
invariance along x (the assumption of the Green's-function path, DESIGN.md 3.6).

Run: python benchmarks/domain_size.py [--margins 6,10,20,30] [--out docs/domain_size.json]

Half model of ducarne2017 on a coarse mesh (h = 1 m, load path |x| <= 8 m, receivers 2-10
m, 12 m deep; elements graded up to 4 m in the margins, as the production mesh at h = 1/2
m with max_size_factor 8). A vertical Gaussian force pulse (10 kN, 30 ms; content to about
15 Hz) at the wheel-track node; two configurations that a translation-invariant model
gives the same answer for:

    A: source at x = 0, receivers at x = +s      B: source at x = +s, receivers at x = 0

(|u_x| of A and B are mirror images). Printed: the relative PPV difference B/A - 1 of
each velocity component for s = 1 and 4 m at 2-10 m, and the PPV of A against the widest
margin. No closed form is involved: the check is a property (shift invariance) the model
must have, and its convergence with the margin.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from highfi.ground import model_from_mesh, newmark_system, point_load_response
from highfi.mesh import MeshSpec, build_mesh
from highfi.soil import DUCARNE2017

DIST_M = (2.0, 3.0, 4.0, 6.0, 10.0)
DT_S = 0.004
N_STEPS = 500


def study(margin_m: float) -> dict:
    spec = MeshSpec(f_max_hz=12.0, h_m=1.0, x_range_m=(-8.0, 8.0), y_max_m=12.0,
                    margin_m=margin_m, depth_m=12.0, max_size_factor=4.0)
    t0 = time.perf_counter()
    model = model_from_mesh(build_mesh(DUCARNE2017, spec))
    system = newmark_system(model, DT_S)
    mesh = model.mesh
    t = np.arange(N_STEPS) * DT_S
    force = -1e4 * np.exp(-(((t - 0.3) / 0.03) ** 2))  # downward

    def ppv(src_x: float, rec_x: float) -> np.ndarray:
        rec = [mesh.node_at(rec_x, d, 0.0) for d in DIST_M]
        v = point_load_response(system, mesh.node_at(src_x, 1.0, 0.0), force, DT_S, rec)[1]
        return np.abs(v).max(axis=-1)  # (3, n_dist)

    out = {"margin_m": margin_m, "n_dofs": model.n_dofs}
    for s in (1.0, 4.0):
        a, b = ppv(0.0, s), ppv(s, 0.0)
        out[f"ppv_a_s{s:g}_m_s"] = a.tolist()
        out[f"rel_b_over_a_s{s:g}"] = (b / a - 1).tolist()
    out["seconds"] = time.perf_counter() - t0
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--margins", default="6,10,20,30", help="graded margins to try, m")
    p.add_argument("--out", default="docs/domain_size.json")
    args = p.parse_args()
    margins = [float(m) for m in args.margins.split(",")]
    rows = []
    for m in margins:
        rows.append(study(m))
        r = rows[-1]
        print(f"margin {m:4g} m: {r['n_dofs']} DOF, {r['seconds']:.0f} s", flush=True)
    ref = rows[-1]
    print(f"\nreceivers {', '.join(f'{d:g}' for d in DIST_M)} m")
    for r in rows:
        for s in ("1", "4"):
            rel = np.asarray(r[f"rel_b_over_a_s{s}"])
            print(f"margin {r['margin_m']:4g} m, shift {s} m: |B/A - 1| "
                  + "  ".join(f"{'xyz'[c]} {100 * np.abs(rel[c]).max():5.1f} %" for c in range(3)))
        a = np.asarray(r["ppv_a_s1_m_s"]) / np.asarray(ref["ppv_a_s1_m_s"]) - 1
        print(f"margin {r['margin_m']:4g} m: PPV(A, s = 1) against margin "
              f"{ref['margin_m']:g} m: "
              + "  ".join(f"{'xyz'[c]} {100 * np.abs(a[c]).max():5.1f} %" for c in range(3)))
    with open(args.out, "w") as f:
        json.dump({"distances_m": DIST_M, "dt_s": DT_S, "n_steps": N_STEPS, "rows": rows}, f,
                  indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
