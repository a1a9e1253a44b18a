"""The full solver: scenario -> vehicle loads -> ground response -> indicators.

``run(scenario, method="green" | "direct") -> Result``

1. the vehicle crosses the hump (highfi.vehicle.simulate) on the Green's function's time
   step; the whole vehicle starts outside the load path, so no load appears abruptly;
2. the axle loads are tapered at the ends of the finite load path |x| <= P (the same loads
   for both methods) and carried to the receivers by superposition of the stored Green's
   function (``green``, a fraction of a second) or by the direct moving-load FE run on the
   same mesh (``direct``, the reference: many minutes on the production mesh);
3. every velocity record is band-limited to the mesh's f_max (zero-phase 4th-order
   Butterworth low-pass: the mesh does not resolve higher frequencies), high-passed at
   0.5 Hz (the seed), decimated to 4 samples per f_max period, and PPV and KB_F,max are
   taken per component (x, y, z) and over components ("max"). PPV and KB_F use
   band-limited upsampling, so the decimation does not change them.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy  # scipy.signal etc. load at first use: 0.6 s less at the app's start

from highfi.errors import InputError, check_choice
from highfi.green import (
    GreenFunction,
    green_mesh_spec,
    green_soil,
    load_green,
    superpose,
    tapered_axle_forces,
)
from highfi.indicators import highpass, kbf_max, ppv
from highfi.road import Hump
from highfi.scenario import COMPONENTS, Histories, Result, Scenario, check_distances
from highfi.vehicle import DEFAULT_INTEGRATOR, get_vehicle, simulate, simulate_linear

__all__ = ["Hump", "Scenario", "Result", "run", "data_dir", "green_path", "get_green",
           "scenario_loads", "indicators_from_velocity", "postprocess", "decimated"]

METHODS = ("green", "direct")
MIN_DURATION_S = 5.0  # the seed's record length
TAIL_S = 2.0  # record kept after the rear axle leaves the hump
F_CUT_FACTOR = 2.0  # superposition band 2 f_max: the f_max low-pass removes > 48 dB there
SAMPLES_PER_F_MAX = 4.0


def data_dir() -> Path:
    """The project's data directory (``$HUMPVIB_DATA_DIR`` overrides ``<repo>/data``)."""
    env = os.environ.get("HUMPVIB_DATA_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "data"


def green_path(soil_id: str) -> Path:
    return data_dir() / "green" / soil_id / "green.npz"


@functools.lru_cache(maxsize=4)
def _load_green_cached(path: str, mtime_ns: int) -> GreenFunction:
    return load_green(path)


def get_green(soil: str | Path | GreenFunction) -> GreenFunction:
    """A Green's function from a soil id (``data/green/<id>/green.npz``), a file path, or
    as given; loaded once and cached."""
    if isinstance(soil, GreenFunction):
        return soil
    p = Path(soil)
    if p.suffix != ".npz":
        p = green_path(str(soil))
        if not p.is_file():
            raise InputError(
                f"soil = {str(soil)!r} has no Green's functions (expected {p}); compute them"
                f" with `highfi green --soil {soil}` or, for a new site,"
                " `surrogate retrain --soil site.toml`")
    if not p.is_file():
        raise InputError(f"Green's function file {str(p)!r} does not exist")
    return _load_green_cached(str(p.resolve()), p.stat().st_mtime_ns)


def scenario_loads(scenario: Scenario, gf: GreenFunction, *, linear_vehicle: bool = False,
                   integrator: str = DEFAULT_INTEGRATOR):
    """Axle loads of the scenario on the Green's function's time grid.

    The front axle starts at the path end x = -P (the rear axle further back), so every
    load enters the path through its taper; the record lasts until ``TAIL_S`` after the
    rear axle has crossed the hump, and at least ``MIN_DURATION_S``. ``linear_vehicle``:
    the linear vehicle model, whose tyres may pull (:func:`highfi.vehicle.simulate_linear`:
    the same loads unless a wheel lifts off). ``integrator``: that of
    :func:`highfi.vehicle.simulate` ("foh", the default from 0.4.0, or "dop853")."""
    vehicle = get_vehicle(scenario.vehicle)
    t_front, duration = _record_timing(vehicle.wheelbase_m, scenario.speed_m_s, gf)
    kw = dict(tyre_factor=scenario.tyre_factor, contact=scenario.contact, duration_s=duration,
              dt_s=gf.dt_s, front_at_hump_s=t_front)
    if linear_vehicle:
        return simulate_linear(vehicle, scenario.hump, scenario.speed_m_s, **kw)
    return simulate(vehicle, scenario.hump, scenario.speed_m_s, integrator=integrator, **kw)


def _record_timing(wheelbase_m: float, speed_m_s: float, gf: GreenFunction
                   ) -> tuple[float, float]:
    """(time at which the front axle passes the hump, record duration), both s."""
    t_front = float(gf.meta["spec"]["mesh"]["x_range_m"][1]) / speed_m_s
    return t_front, max(MIN_DURATION_S, t_front + wheelbase_m / speed_m_s + TAIL_S)


def band_limit(v: np.ndarray, dt_s: float, f_max_hz: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass at the mesh's f_max (along the last axis)."""
    sos = scipy.signal.butter(4, f_max_hz, btype="low", fs=1.0 / dt_s, output="sos")
    return scipy.signal.sosfiltfilt(sos, v, axis=-1)


def decimation_factor(dt_s: float, f_max_hz: float) -> int:
    """Keep every q-th sample after the f_max low-pass: at least SAMPLES_PER_F_MAX samples
    per period of f_max (PPV and KB_F are computed on band-limited upsampled records)."""
    return max(1, int(1.0 / (dt_s * SAMPLES_PER_F_MAX * f_max_hz)))


def postprocess(v: np.ndarray, dt_s: float, f_max_hz: float) -> np.ndarray:
    """Band limit at f_max and 0.5 Hz high-pass, both zero phase (records at dt_s)."""
    return highpass(band_limit(v, dt_s, f_max_hz), dt_s)


def decimated(v: np.ndarray, dt_s: float, f_max_hz: float) -> tuple[np.ndarray, float]:
    """Every q-th sample of band-limited records, for the indicators: (records, dt)."""
    q = decimation_factor(dt_s, f_max_hz)
    return np.ascontiguousarray(v[..., ::q]), dt_s * q


def indicators_from_velocity(v_xyz: np.ndarray, dt_s: float) -> tuple[dict, dict]:
    """PPV and KB_F,max (m/s) per component and "max" of (3, n_dist, nt) filtered records."""
    ppv_c = {c: np.asarray(ppv(v_xyz[i], dt_s)) for i, c in enumerate(COMPONENTS)}
    kbf_c = {c: np.asarray(kbf_max(v_xyz[i], dt_s)) for i, c in enumerate(COMPONENTS)}
    ppv_c["max"] = np.max([ppv_c[c] for c in COMPONENTS], axis=0)
    kbf_c["max"] = np.max([kbf_c[c] for c in COMPONENTS], axis=0)
    return ppv_c, kbf_c


def _direct_velocity(gf: GreenFunction, loads, forces, progress, spreading: str | None = None
                     ) -> np.ndarray:
    from highfi.ground import DEFAULT_SPREADING, direct_moving_load, model_from_mesh
    from highfi.mesh import build_mesh

    meta = gf.meta
    model = model_from_mesh(build_mesh(green_soil(gf), green_mesh_spec(gf)),
                            mass=meta["spec"]["mass"])
    resp = direct_moving_load(model, loads.t_s, loads.x_m, forces, gf.wheel_track_y_m,
                              gf.distances_m, solver=meta["spec"]["solver"], progress=progress,
                              spreading=spreading or DEFAULT_SPREADING,
                              line_range_m=(float(gf.path_x_m[0]), float(gf.path_x_m[-1])))
    return resp.velocity_m_s


def free_field_velocity(gf: GreenFunction, loads, method: str = "green", *,
                        progress: Callable[[int, int], None] | None = None,
                        spreading: str | None = None) -> np.ndarray:
    """The band-limited, high-passed free-field velocity (3, n_dist, nt) m/s of the axle
    loads ``loads`` (on ``gf``'s time grid, :func:`scenario_loads`): the ground stage of
    :func:`run`, by superposition ("green") or the direct FE run ("direct")."""
    half = float(gf.meta["spec"]["mesh"]["x_range_m"][1])
    forces = tapered_axle_forces(loads.x_m, loads.force_n, half, gf.taper_m)
    if method == "green":
        v = superpose(gf, loads.x_m, forces, f_cut_hz=F_CUT_FACTOR * gf.f_max_hz,
                      spreading=spreading)
    else:
        v = _direct_velocity(gf, loads, forces, progress, spreading)
    return postprocess(v, gf.dt_s, gf.f_max_hz)


def run(scenario: Scenario, method: str = "green", *,
        green: str | Path | GreenFunction | None = None,
        histories_at_m=None,
        progress: Callable[[int, int], None] | None = None,
        linear_vehicle: bool = False, spreading: str | None = None,
        integrator: str = DEFAULT_INTEGRATOR) -> Result:
    """Full-solver result of one scenario.

    ``method``: "green" (superposition of the stored Green's function) or "direct" (FE
    run of the moving loads on the same mesh). ``green``: the Green's function to use
    (default: that of ``scenario.soil`` in ``data/green``). ``histories_at_m``: distances
    (m) at which to keep the filtered velocity histories. ``progress(n, total)`` is called
    during the direct FE run. ``linear_vehicle``: tyres that may pull instead of lifting
    off (:func:`scenario_loads`), a reference for how much the lift-off changes.
    ``spreading``: how an axle load between two path nodes is spread on them (None: the
    default, "cubic" from 0.3.0; "linear" is what 0.2.0 and earlier did,
    :func:`highfi.ground.spreading_weights`). ``integrator``: the vehicle's time integrator,
    "foh" (the default from 0.4.0: exact for the piecewise-linear model, what the shipped
    ducarne2017 set is made with) or "dop853" (adaptive Runge-Kutta, the default up to
    0.3.0; :func:`highfi.vehicle.simulate`).
    """
    check_choice("method", method, METHODS)
    if not isinstance(scenario, Scenario):
        raise InputError(f"scenario = {scenario!r} must be a highfi.Scenario")
    gf = get_green(scenario.soil if green is None else green)
    if green is None and gf.soil_id != scenario.soil:
        raise InputError(f"Green's function is of soil {gf.soil_id!r}, scenario asks for"
                         f" {scenario.soil!r}")
    loads = scenario_loads(scenario, gf, linear_vehicle=linear_vehicle, integrator=integrator)
    v = free_field_velocity(gf, loads, method, progress=progress, spreading=spreading)
    ppv_c, kbf_c = indicators_from_velocity(*decimated(v, gf.dt_s, gf.f_max_hz))
    hist = None
    if histories_at_m is not None:
        d = check_distances(histories_at_m)
        idx = [int(np.argmin(np.abs(gf.distances_m - x))) for x in d]
        hist = Histories(loads.t_s.copy(), d, v[:, idx, :].copy())
    source = f"highfi-{method}" + ("-linear-vehicle" if linear_vehicle else "")
    return Result(scenario, gf.distances_m.copy(), ppv_c, kbf_c, source,
                  histories=hist)
