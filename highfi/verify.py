"""Verification runs of the ground model: Lamb's problem and Green's-function superposition.

``lamb_check``: homogeneous half-space (nu = 1/4, c_S = 100 m/s, rho = 2000 kg/m3, no
damping), vertical Ricker point load at the origin of the quarter model, surface vertical
velocity at 4-24 m against the closed form of highfi.lamb (Pekeris 1955). The horizontal
element size is the one the production rule gives this soil (:func:`lamb_h_m`, the rule
of :func:`highfi.green.production_green`: the coarsest divisor of 1 m with at least 7
elements per shear wavelength at 30 Hz, h = 1/3 m for c_S = 100 m/s), the time step is the
production one; the Ricker peak is f_max / 2.5 = 12 Hz, so its spectrum reaches f_max.
``LambConfig(h_m=0.5)`` runs the coarser mesh the rule gives the seed's soil (N = 6.7 here,
7.1 there; docs/ground.md section 8).

``superposition_check``: one vehicle crossing through the Green's function and through
the direct moving-load FE run on the same mesh; the largest relative PPV difference.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from highfi.green import TEST_GREEN, GreenSpec, compute_green_function
from highfi.soil import DUCARNE2017, HOMOGENEOUS_LAMB, Soil

LAMB_DISTANCES_M = (4.0, 8.0, 12.0, 16.0, 20.0, 24.0)
_LAYER = HOMOGENEOUS_LAMB.layers[0]
C_S, NU, RHO = _LAYER.c_s_m_s, _LAYER.poisson_ratio, _LAYER.density_kg_m3
C_P, C_R = C_S * np.sqrt(3.0), 0.9194 * C_S


@dataclass(frozen=True)
class LambConfig:
    """Lamb's problem run (SI units). ``h_m`` None: :func:`lamb_h_m` (the production rule).
    ``extent_m``: uniform y range (receivers on the y axis); ``x_extent_m``: uniform x range
    (shorter: the receivers need the x face only far enough that its echo comes after the
    direct pulse; 16 m gave the same peaks as 26 m to 0.01 %); ``deep_grading_from_m``:
    below this depth the elements grow to 4 h (body waves going down are not resolved);
    ``absorbing_beta_s``: the damped margins of :class:`highfi.mesh.MeshSpec`. The record
    (1 s) is long enough for the echoes of every face to reach every receiver."""

    h_m: float | None = None
    peak_frequency_hz: float = 12.0
    distances_m: tuple[float, ...] = LAMB_DISTANCES_M
    dt_s: float = 0.002
    duration_s: float = 1.0
    extent_m: float = 26.0
    x_extent_m: float | None = 16.0
    margin_m: float = 10.0
    depth_m: float = 25.0
    deep_grading_from_m: float | None = 8.0
    absorbing_beta_s: float = 0.01


LAMB_FULL = LambConfig()
#: Coarse and small: seconds. Receivers at 4 and 8 m only.
LAMB_QUICK = LambConfig(h_m=0.5, peak_frequency_hz=8.0, distances_m=(4.0, 8.0), dt_s=0.0025,
                        duration_s=0.35, extent_m=9.0, x_extent_m=None, margin_m=3.0,
                        depth_m=8.0, deep_grading_from_m=None, absorbing_beta_s=0.0)


def lamb_h_m() -> float:
    """Horizontal element size the production rule gives the Lamb half-space (1/3 m)."""
    from highfi.green import production_green

    return float(production_green(HOMOGENEOUS_LAMB).mesh.h_m)


def lamb_check(config: LambConfig = LAMB_FULL, out_dir: str | Path | None = None,
               progress=None) -> dict:
    """Run Lamb's problem; return per-distance errors and write ``DIR/lamb.npz``.

    ``boundary_reflection`` (largest |FE - exact| after the Rayleigh pulse, of the exact
    peak) is measured on ``t > t_r + 1.5 / f_p``; a record that ends before that (the
    ``--quick`` one) has no such window and the value is None (JSON null), not 0.
    ``max_boundary_reflection`` is the largest measured value, None if none was."""
    from highfi.ground import lamb_fe_run

    h = lamb_h_m() if config.h_m is None else float(config.h_m)
    run = lamb_fe_run(h_m=h, peak_frequency_hz=config.peak_frequency_hz,
                      distances_m=config.distances_m, dt_s=config.dt_s,
                      duration_s=config.duration_s, c_s_m_s=C_S, poisson_ratio=NU,
                      density_kg_m3=RHO, extent_m=config.extent_m,
                      x_extent_m=config.x_extent_m, margin_m=config.margin_m,
                      depth_m=config.depth_m, deep_grading_from_m=config.deep_grading_from_m,
                      absorbing_beta_s=config.absorbing_beta_s, progress=progress)
    ref = run.reference()
    t = run.t_s
    dt = t[1] - t[0]
    t0 = 1.5 / config.peak_frequency_hz  # Ricker centre (highfi.lamb.ricker default)
    width = 1.5 / config.peak_frequency_hz
    rows = []
    for i, r in enumerate(run.distances_m):
        fe, rf = run.velocity_z_m_s[i], ref[i]
        t_r = t0 + r / C_R
        main = t < t_r + width  # P, S and Rayleigh pulses, before any echo can follow
        pk_fe, pk_rf = np.max(np.abs(fe[main])), np.max(np.abs(rf[main]))
        tail = t > t_r + width
        # None: the record ends before the window opens, no reflection was measured
        reflection = float(np.max(np.abs(fe[tail] - rf[tail])) / pk_rf) if tail.any() else None
        rows.append({
            "distance_m": float(r),
            "peak_fe_m_s": float(pk_fe), "peak_exact_m_s": float(pk_rf),
            "peak_error": float(pk_fe / pk_rf - 1.0),
            "t_peak_fe_s": float(t[main][np.argmax(np.abs(fe[main]))]),
            "t_peak_exact_s": float(t[main][np.argmax(np.abs(rf[main]))]),
            "correlation": float(np.corrcoef(fe[main], rf[main])[0, 1]),
            "boundary_reflection": reflection,
            "t_p_s": float(t0 + r / C_P), "t_s_s": float(t0 + r / C_S), "t_r_s": float(t_r),
        })
    f_max = 2.5 * config.peak_frequency_hz
    measured = [r["boundary_reflection"] for r in rows if r["boundary_reflection"] is not None]
    summary = {"n_dofs": run.n_dofs, "h_m": run.h_m, "dt_s": float(dt), "f_max_hz": f_max,
               "elements_per_shear_wavelength_at_f_max": float(C_S / (f_max * run.h_m)),
               "timings_s": run.timings_s, "config": config.__dict__, "distances": rows,
               "max_abs_peak_error": max(abs(r["peak_error"]) for r in rows),
               "min_correlation": min(r["correlation"] for r in rows),
               "max_boundary_reflection": max(measured) if measured else None}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        _atomic_npz(out / "lamb.npz", t_s=t, distances_m=run.distances_m,
                    # positive in the load direction (the load pushes down, z is up)
                    vz_fe_m_s=-run.velocity_z_m_s, vz_exact_m_s=-ref, load_N=run.load_n,
                    youngs_modulus_pa=np.float64(run.youngs_modulus_pa),
                    poisson_ratio=np.float64(run.poisson_ratio),
                    density_kg_m3=np.float64(run.density_kg_m3))
        (out / "lamb.json").write_text(json.dumps(summary, indent=2))
        _plot_lamb(out / "lamb.png", t, run.distances_m, -run.velocity_z_m_s, -ref)
    return summary


def _atomic_npz(path: Path, **arrays) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _plot_lamb(path: Path, t, dist, fe, ref) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6))
    scale = 0.8 / np.max(np.abs(ref))
    step = float(np.min(np.diff(dist))) if len(dist) > 1 else 1.0
    for i, r in enumerate(dist):
        off = r / step
        ax.plot(t, off + scale * ref[i] * (r / dist[0]) ** 0.5, "k-", lw=1.5,
                label="closed form (Pekeris)" if i == 0 else None)
        ax.plot(t, off + scale * fe[i] * (r / dist[0]) ** 0.5, "r--", lw=1.0,
                label="FE (Hex1, Lysmer, Newmark)" if i == 0 else None)
    ax.set_yticks([r / step for r in dist], [f"{r:g} m" for r in dist])
    ax.set_xlabel("time [s]")
    ax.set_title("Lamb's problem: vertical surface velocity (scaled by sqrt(r))")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def superposition_check(soil: Soil = DUCARNE2017, spec: GreenSpec = TEST_GREEN,
                        scenario=None, progress=None) -> dict:
    """Direct FE run and Green's-function superposition of the same crossing, same mesh.

    Returns the relative PPV differences per component and distance and their maximum
    (``max_rel_ppv_diff``), over the components x, y, z and the maximum over components."""
    from highfi.pipeline import run
    from highfi.road import Hump
    from highfi.scenario import COMPONENTS, Scenario

    scenario = scenario or Scenario(Hump.default("flat-top"), 30 / 3.6, soil=soil.id)
    gf = compute_green_function(soil, spec)
    green = run(scenario, "green", green=gf)
    direct = run(scenario, "direct", green=gf, progress=progress)
    rel = {c: (green.ppv_m_s[c] / direct.ppv_m_s[c] - 1.0).tolist()
           for c in (*COMPONENTS, "max")}
    per_comp = {c: float(np.max(np.abs(v))) for c, v in rel.items()}
    return {"scenario": scenario.to_dict(), "distances_m": green.distances_m.tolist(),
            "n_dofs": gf.meta["n_dofs"], "rel_ppv_diff": rel,
            "max_rel_ppv_diff_per_component": per_comp,
            "max_rel_ppv_diff": max(per_comp.values()),
            "ppv_direct_mm_s": {c: (1e3 * direct.ppv_m_s[c]).tolist() for c in rel},
            "ppv_green_mm_s": {c: (1e3 * green.ppv_m_s[c]).tolist() for c in rel}}
