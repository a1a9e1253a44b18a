"""The surrogate's training domain, its input encoding and its output layout, in one place.

SI units inside (m, m/s); the document units (mm, km/h) only at the edges. The domain is
the one of DESIGN.md section 5, which covers every case of the seed's sensitivity study:

    shape        flat-top | half-sine | watts   (categorical, one-hot)
    height       25-200 mm
    length       1-8 m
    speed        10-70 km/h
    tyre factor  0.5-5 (x the Table 1 tyre stiffness)

Outputs: PPV and KB_F,max (m/s) for components x, y, z and "max" at the 23 receivers
(2-24 m): 2 x 4 x 23 = 184 values per scenario. Table columns are named
``{indicator}_{component}_{distance:02d}m``, e.g. ``ppv_z_08m`` (PPV of the vertical
component at 8 m, m/s) or ``kbf_max_max_24m``.
"""

from __future__ import annotations

import math

import numpy as np

from highfi.errors import InputError
from highfi.road import Hump
from highfi.scenario import COMPONENTS, DISTANCES_M, Scenario
from highfi.vehicle import PRESETS

SHAPES = ("flat-top", "half-sine", "watts")
# (name of the Scenario attribute in SI, lower, upper, unit, document key, document factor)
CONTINUOUS = ("height_m", "length_m", "speed_m_s", "tyre_factor")
BOUNDS: dict[str, tuple[float, float]] = {
    "height_m": (0.025, 0.200),
    "length_m": (1.0, 8.0),
    "speed_m_s": (10.0 / 3.6, 70.0 / 3.6),
    "tyre_factor": (0.5, 5.0),
}
# How each continuous input is shown to a user (document key, factor from SI, unit).
DOC_UNITS = {
    "height_m": ("height_mm", 1e3, "mm"),
    "length_m": ("length_m", 1.0, "m"),
    "speed_m_s": ("speed_kmh", 3.6, "km/h"),
    "tyre_factor": ("tyre_factor", 1.0, "(-)"),
}
DEFAULT_VEHICLE = "volvo-fl6"
INDICATORS = ("ppv", "kbf_max")
OUT_COMPONENTS = (*COMPONENTS, "max")
DISTANCES = np.asarray(DISTANCES_M, dtype=float)
N_BASE_FEATURES = len(SHAPES) + len(CONTINUOUS)  # one-hot shape + ln inputs
N_OUTPUTS = len(INDICATORS) * len(OUT_COMPONENTS) * len(DISTANCES)
INPUT_COLUMNS = ("shape", *CONTINUOUS)


def output_columns() -> list[str]:
    """Names of the 184 output columns, in the model's output order
    (indicator, then component, then distance)."""
    return [f"{ind}_{c}_{int(d):02d}m" for ind in INDICATORS for c in OUT_COMPONENTS
            for d in DISTANCES]


OUTPUT_COLUMNS = tuple(output_columns())


def output_block(indicator: str, component: str) -> slice:
    """The 23 output columns (one per distance) of ``indicator`` and ``component``."""
    n_d = len(DISTANCES)
    j = (INDICATORS.index(indicator) * len(OUT_COMPONENTS)
         + OUT_COMPONENTS.index(component)) * n_d
    return slice(j, j + n_d)


def check_bounds(bounds: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """Validate a bounds mapping (SI) against the physical limits of ``highfi`` and the
    validity constraints of the shapes; return it with float values."""
    out = {}
    for name in CONTINUOUS:
        if name not in bounds:
            raise InputError(f"bounds: {name} missing; required keys: {', '.join(CONTINUOUS)}")
        lo, hi = (float(x) for x in bounds[name])
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise InputError(f"bounds: {name} = ({lo:g}, {hi:g}) must satisfy 0 < lower < upper")
        out[name] = (lo, hi)
    unknown = set(bounds) - set(CONTINUOUS)
    if unknown:
        raise InputError(f"bounds: unknown key(s) {', '.join(sorted(unknown))}; allowed: "
                         f"{', '.join(CONTINUOUS)}")
    # A circular (Watts) hump needs h < L / 2 everywhere in the box; the corner with the
    # highest and shortest hump is the binding one.
    h_max, l_min = out["height_m"][1], out["length_m"][0]
    if h_max >= l_min / 2:
        raise InputError(f"bounds: height up to {h_max:g} m with length from {l_min:g} m "
                         "contains Watts humps with h >= L/2 (not a circular arc); allowed: "
                         f"upper height < {l_min / 2:g} m")
    # Every corner of the box must be a valid Scenario (physical limits of highfi).
    for h in out["height_m"]:
        for length in out["length_m"]:
            for v in out["speed_m_s"]:
                for tf in out["tyre_factor"]:
                    for shape in SHAPES:
                        Scenario(Hump(shape, h, length), v, tf)
    return out


check_bounds(BOUNDS)  # the domain constants themselves satisfy the constraints


# ------------------------------------------------------------------ physics features
# A linear picture of the excitation, cheap enough for the hot path (0.2-0.4 ms for one
# scenario, vectorised over a batch): the Fourier transform of the hump profile seen by
# a wheel at speed v, filtered by a linear quarter car of each axle of the Volvo FL6
# (Table 1; sprung mass share from the cg position), gives the dynamic tyre force
# spectrum of each axle; the sum of both axles (the rear one delayed by wheelbase / v) is
# the force on the ground. Features: ln of the linear peak tyre force over the static
# load of each axle (above 1 the wheel would lose contact) and ln of the ground-force
# amplitude in 13 frequency bands between 0.5 and 45 Hz. The network learns the
# non-linear corrections (contact loss) and the soil's filtering.
_G = 9.81
_PLATEAU = 1.3 / 1.7           # flat-top plateau / length (highfi.road default)


def _quarter_cars(vehicle) -> tuple[tuple[float, ...], ...]:
    """(sprung mass share, unsprung mass, suspension k, suspension c, tyre k at factor 1)
    of the front and rear axle; the sprung shares from the position of the centre of
    gravity."""
    lb, a = vehicle.wheelbase_m, vehicle.cg_behind_front_m
    shares = (vehicle.body_mass_kg * (lb - a) / lb, vehicle.body_mass_kg * a / lb)
    return tuple((share, ax.mass_kg, ax.suspension_stiffness_n_m, ax.suspension_damping_n_s_m,
                  ax.tyre_stiffness_n_m) for share, ax in zip(shares, (vehicle.front,
                                                                      vehicle.rear),
                                                              strict=True))


_AXLES = _quarter_cars(PRESETS[DEFAULT_VEHICLE])
_WHEELBASE_M = PRESETS[DEFAULT_VEHICLE].wheelbase_m
_STATIC_N = tuple((a[0] + a[1]) * _G for a in _AXLES)
_FREQ_HZ = np.geomspace(0.5, 45.0, 96)
_OMEGA = 2 * np.pi * _FREQ_HZ
_DF_HZ = np.gradient(_FREQ_HZ)
_BANDS_HZ = np.array([0.5, 1.2, 2.5, 4, 6, 8, 10, 12.5, 15, 19, 24, 30, 38, 45])
_BAND_SUM = np.zeros((len(_FREQ_HZ), len(_BANDS_HZ) - 1))
for _j, (_lo, _hi) in enumerate(zip(_BANDS_HZ[:-1], _BANDS_HZ[1:], strict=True)):
    _BAND_SUM[(_FREQ_HZ >= _lo) & (_FREQ_HZ < _hi), _j] = 1.0
N_PHYSICS = 2 + len(_BANDS_HZ) - 1


def _profile_ft(shape_idx: np.ndarray, h: np.ndarray, length: np.ndarray,
                nu: np.ndarray) -> np.ndarray:
    """Fourier transform (m^2) of the profiles at spatial frequencies ``nu`` > 0 (n, k)
    (1/m); the Watts arc is taken as a parabola (h / L <= 0.2: within a few per cent)."""
    out = np.empty_like(nu)
    m = shape_idx == 0   # flat-top: trapezoid = rect(p + a) * rect(a) (convolution)
    if m.any():
        a = (1 - _PLATEAU) / 2 * length[m]
        w = _PLATEAU * length[m] + a
        pa, pw = np.pi * nu[m] * a, np.pi * nu[m] * w
        out[m] = h[m] * w * (np.sin(pw) / pw) * (np.sin(pa) / pa)
    m = shape_idx == 1   # half-sine: h sin^2(pi (x + L/2) / L) on [-L/2, L/2]
    if m.any():
        u = nu[m] * length[m]
        den = 1 - u * u
        near = np.abs(den) < 1e-9
        val = np.sin(np.pi * u) / (np.pi * u * np.where(near, 1.0, den))
        out[m] = h[m] * length[m] / 2 * np.where(near, 0.5, val)
    m = shape_idx == 2   # watts
    if m.any():
        u = np.pi * nu[m] * length[m]
        out[m] = 2 * h[m] * length[m] * (np.sin(u) - u * np.cos(u)) / u**3
    return out


def _axle_dynamics(axle) -> np.ndarray:
    """A(w) = m_u w^2 + S m_s w^2 / (S - m_s w^2), S = k_s + i w c_s: a linear quarter car's
    dynamic tyre force per road displacement is -k_t A / (k_t - A) (N/m)."""
    m_s, m_u, k_s, c_s, _ = axle
    s = k_s + 1j * _OMEGA * c_s
    w2 = _OMEGA**2
    return m_u * w2 + s * m_s * w2 / (s - m_s * w2)


_AXLE_A = tuple(_axle_dynamics(a).astype(np.complex64) for a in _AXLES)
# float32 from here on: these are features, not results, and float32 sin / cos / log are
# several times faster (batched prediction of 20,000 scenarios per second)
_FREQ32 = _FREQ_HZ.astype(np.float32)
_OMEGA32 = _OMEGA.astype(np.float32)
_DF32 = _DF_HZ.astype(np.float32)
_BAND_SUM32 = _BAND_SUM.astype(np.float32)


def _tyre_force_tf(axle_index: int, tyre_factor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(real, imaginary) part of the dynamic tyre force / road displacement (N/m) of a
    linear quarter car, in real arithmetic (n, k)."""
    a = _AXLE_A[axle_index]
    ar, ai = a.real, a.imag
    k_t = np.float32(_AXLES[axle_index][4]) * tyre_factor
    dr = k_t - ar
    g = -k_t / (dr * dr + ai * ai)
    return g * (ar * dr - ai * ai), g * (ai * dr + ar * ai)


def _physics_raw(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    h, length, v, tf = (cont[:, j:j + 1].astype(np.float32) for j in range(4))
    z = np.abs(_profile_ft(shape_idx, h, length, _FREQ32 / v) / v)  # input time spectrum
    fr_re, fr_im = _tyre_force_tf(0, tf)
    rr_re, rr_im = _tyre_force_tf(1, tf)
    peak_front = 2 * ((np.hypot(fr_re, fr_im) * z) @ _DF32) / np.float32(_STATIC_N[0])
    peak_rear = 2 * ((np.hypot(rr_re, rr_im) * z) @ _DF32) / np.float32(_STATIC_N[1])
    phase = _OMEGA32 * np.float32(_WHEELBASE_M) / v   # the rear axle, delayed by wheelbase / v
    cos, sin = np.cos(phase), np.sin(phase)
    g_re = fr_re + rr_re * cos + rr_im * sin
    g_im = fr_im + rr_im * cos - rr_re * sin
    energy = (g_re * g_re + g_im * g_im) * (z * z) * _DF32
    bands = 0.5 * np.log(energy @ _BAND_SUM32 + np.float32(1e-6))
    return np.column_stack([np.log(peak_front), np.log(peak_rear), bands]).astype(np.float64)


N_FEATURES = N_BASE_FEATURES + N_PHYSICS
PHYSICS_FEATURE_NAMES = (
    "ln:peak_tyre_force_front/static", "ln:peak_tyre_force_rear/static",
    *(f"ln:ground_force_{a:g}-{b:g}Hz"
      for a, b in zip(_BANDS_HZ[:-1], _BANDS_HZ[1:], strict=True)))


def scenario_inputs(scenarios) -> tuple[np.ndarray, np.ndarray]:
    """(shape index (n,) int, continuous (n, 4) float SI) of a list of scenarios; raise for a
    shape the surrogate does not cover."""
    n = len(scenarios)
    shape_idx = np.empty(n, dtype=np.int64)
    cont = np.empty((n, len(CONTINUOUS)))
    for i, s in enumerate(scenarios):
        if not isinstance(s, Scenario):
            raise InputError(f"scenarios[{i}] = {s!r} must be a highfi.Scenario")
        shape = s.hump.shape
        if shape not in SHAPES:
            raise InputError(f"shape = {shape!r} is not covered by the surrogate; allowed "
                             f"values: {', '.join(SHAPES)} (use the full solver, highfi run)")
        shape_idx[i] = SHAPES.index(shape)
        cont[i] = (s.hump.height_m, s.hump.length_m, s.speed_m_s, s.tyre_factor)
    return shape_idx, cont


def in_box(cont: np.ndarray, bounds: dict[str, tuple[float, float]] = BOUNDS,
           rtol: float = 1e-9) -> np.ndarray:
    """Boolean (n,): every continuous input within its bounds (with a relative tolerance
    for unit-conversion noise such as 70 / 3.6 * 3.6)."""
    cont = np.atleast_2d(cont)
    ok = np.ones(len(cont), dtype=bool)
    for j, name in enumerate(CONTINUOUS):
        lo, hi = bounds[name]
        ok &= (cont[:, j] >= lo * (1 - rtol)) & (cont[:, j] <= hi * (1 + rtol))
    return ok


def describe_outside(cont_row: np.ndarray, bounds: dict[str, tuple[float, float]] = BOUNDS
                     ) -> list[str]:
    """Human-readable reasons (document units) why one input row is outside the box."""
    out = []
    for j, name in enumerate(CONTINUOUS):
        lo, hi = bounds[name]
        key, f, unit = DOC_UNITS[name]
        x = cont_row[j]
        if not (lo * (1 - 1e-9) <= x <= hi * (1 + 1e-9)):
            out.append(f"{key} = {x * f:.6g} {unit} outside the training domain "
                       f"[{lo * f:.6g}, {hi * f:.6g}] {unit}")
    return out


def features(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """Raw model features (n, N_FEATURES): one-hot shape, the natural log of the four
    continuous inputs (SI), then the :data:`N_PHYSICS` physics features (see
    :func:`physics_features`), already mapped to about [-1, 1] over the training domain.
    The model scales the first seven to [-1, 1] with buffers of its own (the physics
    columns get the identity scaling there)."""
    shape_idx = np.asarray(shape_idx, dtype=np.int64)
    cont = np.atleast_2d(np.asarray(cont, dtype=float))
    x = np.zeros((len(shape_idx), N_FEATURES))
    x[np.arange(len(shape_idx)), shape_idx] = 1.0
    x[:, len(SHAPES):N_BASE_FEATURES] = np.log(cont)
    if len(shape_idx):
        x[:, N_BASE_FEATURES:] = physics_features(shape_idx, cont)
    return x


def physics_features(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """The physics features (n, N_PHYSICS) of :func:`_physics_raw`, mapped linearly to
    [-1, 1] over a fixed sample of the default domain (:data:`BOUNDS`); a fixed map, so the
    features of a scenario do not depend on the data a model was trained on."""
    return 2 * (_physics_raw(np.asarray(shape_idx, dtype=np.int64),
                             np.asarray(cont, dtype=float)) - _PHYS_LO) / (_PHYS_HI - _PHYS_LO) - 1


def _physics_range() -> tuple[np.ndarray, np.ndarray]:
    """Min and max of the raw physics features over a fixed pseudo-random sample (log
    uniform) of :data:`BOUNDS`, each shape."""
    rng = np.random.default_rng(12345)
    n = 3000
    lo = np.log([BOUNDS[k][0] for k in CONTINUOUS])
    hi = np.log([BOUNDS[k][1] for k in CONTINUOUS])
    cont = np.exp(lo + (hi - lo) * rng.random((n, len(CONTINUOUS))))
    raw = _physics_raw(np.arange(n) % len(SHAPES), cont)
    return raw.min(axis=0), raw.max(axis=0)


_PHYS_LO, _PHYS_HI = _physics_range()


def bounds_to_json(bounds: dict[str, tuple[float, float]]) -> dict[str, list[float]]:
    return {k: [float(v[0]), float(v[1])] for k, v in bounds.items()}


def bounds_from_json(doc: dict) -> dict[str, tuple[float, float]]:
    return check_bounds({k: tuple(v) for k, v in doc.items()})
