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
from highfi.vehicle import PRESETS, TYRE_FACTOR_RANGE, damped_modes
from surrogate import config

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


def component_j(component: str) -> np.ndarray:
    """Positions in :data:`OUTPUT_COLUMNS` of ``component``'s columns, both indicators
    (46: 2 x 23 distances)."""
    return np.concatenate([np.arange(N_OUTPUTS)[output_block(ind, component)]
                           for ind in INDICATORS])


# the 46 "max" columns, and the 138 x, y and z ones (in OUTPUT_COLUMNS order) that a set
# stores (format 3) and a "components" network predicts; "max" is the largest of them
MAX_J = component_j("max")
COMPONENT_J = np.setdiff1d(np.arange(N_OUTPUTS), MAX_J)
MAX_COLUMNS = tuple(OUTPUT_COLUMNS[j] for j in MAX_J)
COMPONENT_COLUMNS = tuple(OUTPUT_COLUMNS[j] for j in COMPONENT_J)
N_COMPONENT_OUTPUTS = len(COMPONENT_J)
# what a network may predict (ModelConfig.outputs, TrainConfig.outputs): all 184 columns,
# or the 138 x, y, z ones
NETWORK_OUTPUTS = {"all": np.arange(N_OUTPUTS), "components": COMPONENT_J}
# a network with heads (ModelConfig.heads): the positions, among the "components"
# network's 138 outputs, that each head predicts
HEAD_GROUPS = {"component": [np.flatnonzero(np.isin(COMPONENT_J, component_j(c)))
                             for c in COMPONENTS]}
assert ("none", *HEAD_GROUPS) == config.NETWORK_HEADS
# the heads of a member run as one batch (surrogate.model.run_heads): equal sizes
assert all(len({len(g) for g in groups}) == 1 for groups in HEAD_GROUPS.values())
assert tuple(NETWORK_OUTPUTS) == config.NETWORK_OUTPUTS


def max_of_components(logs: np.ndarray) -> np.ndarray:
    """Set the "max" columns of ``logs`` (..., 184 outputs in :data:`OUTPUT_COLUMNS` order,
    ln values) to the largest of the x, y and z columns of the same indicator and distance,
    in place; returns ``logs``. That is how the full solver defines the "max" component
    (``highfi.indicators``: the largest of the three), so a prediction made this way never
    shows a "max" below one of its components. Applied to each member before the ensemble's
    mean and spread."""
    for ind in INDICATORS:
        out = logs[..., output_block(ind, "max")]     # a view: written in place
        first, *rest = (logs[..., output_block(ind, c)] for c in COMPONENTS)
        np.maximum(first, rest[0], out=out)
        for block in rest[1:]:
            np.maximum(out, block, out=out)
    return logs


def complete_outputs(logs: np.ndarray) -> np.ndarray:
    """A network's ln outputs (..., 184 in :data:`OUTPUT_COLUMNS` order, or ..., 138 in
    :data:`COMPONENT_COLUMNS` order) -> (..., 184) whose "max" columns are the largest of
    x, y and z (:func:`max_of_components`; the 184 are overwritten in place)."""
    if logs.shape[-1] == N_OUTPUTS:
        return max_of_components(logs)
    if logs.shape[-1] != N_COMPONENT_OUTPUTS:
        raise ValueError(f"expected {N_OUTPUTS} or {N_COMPONENT_OUTPUTS} output columns, "
                         f"got {logs.shape[-1]}")
    out = np.empty((*logs.shape[:-1], N_OUTPUTS), dtype=logs.dtype)
    out[..., COMPONENT_J] = logs
    return max_of_components(out)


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


def _profile_ft_one(shape: int, h: np.ndarray, length: np.ndarray,
                    nu: np.ndarray) -> np.ndarray:
    """Fourier transform (m^2) of the profiles of one shape at spatial frequencies ``nu`` > 0
    (n, k) (1/m); the Watts arc is taken as a parabola (h / L <= 0.2: within a few per
    cent)."""
    if shape == 0:   # flat-top: trapezoid = rect(p + a) * rect(a) (convolution)
        pa = (np.pi * (1 - _PLATEAU) / 2 * length) * nu
        pw = (np.pi * (1 + _PLATEAU) / 2 * length) * nu
        return (h / np.pi) * np.sin(pw) * np.sin(pa) / (pa * nu)
    if shape == 1:   # half-sine: h sin^2(pi (x + L/2) / L) on [-L/2, L/2]
        # sin(pi u) = sin(pi (1 - u)): the zero of numerator and denominator at u = 1 then
        # cancels to rounding also a few ulps away from it
        u = nu * length
        one_minus_u = 1 - u
        num = (h * length) * np.sin(np.pi * one_minus_u)
        den = (2 * np.pi) * u * one_minus_u * (1 + u)
        if den.all():
            return num / den
        near = den == 0  # u = 1, where the transform is h L / 4
        return np.where(near, h * length / 4, num / np.where(near, 1, den))
    u = np.pi * nu * length   # watts
    return (2 * h * length) * (np.sin(u) - u * np.cos(u)) / (u * u * u)


def _profile_ft(shape_idx: np.ndarray, h: np.ndarray, length: np.ndarray,
                nu: np.ndarray) -> np.ndarray:
    """:func:`_profile_ft_one` of each row's shape (n, k)."""
    if len(shape_idx) == 0:
        return np.empty_like(nu)
    first = int(shape_idx[0])
    if (shape_idx == first).all():  # one scenario, or a batch of one shape
        return _profile_ft_one(first, h, length, nu)
    out = np.empty_like(nu)
    for k in range(len(SHAPES)):
        m = shape_idx == k
        if m.any():
            out[m] = _profile_ft_one(k, h[m], length[m], nu[m])
    return out


def _axle_dynamics(axle) -> np.ndarray:
    """A(w) = m_u w^2 + S m_s w^2 / (S - m_s w^2), S = k_s + i w c_s: a linear quarter car's
    dynamic tyre force per road displacement is -k_t A / (k_t - A) (N/m)."""
    m_s, m_u, k_s, c_s, _ = axle
    s = k_s + 1j * _OMEGA * c_s
    w2 = _OMEGA**2
    return m_u * w2 + s * m_s * w2 / (s - m_s * w2)


_AXLE_A = tuple(_axle_dynamics(a) for a in _AXLES)
# float32 from here on: these are features, not results, and float32 sin / cos / log are
# several times faster (batched prediction of 20,000 scenarios per second); real
# arithmetic, since numpy's complex64 division and exp are several times slower again
_FREQ32 = _FREQ_HZ.astype(np.float32)
# per axle: Re A, (Im A)^2, -Im A, |A| and the tyre stiffness at factor 1
_AXLE_PARTS32 = tuple(tuple(np.asarray(x, dtype=np.float32) for x in
                            (a.real, a.imag**2, -a.imag, np.abs(a), ax[4]))
                      for a, ax in zip(_AXLE_A, _AXLES, strict=True))
_LAG_OMEGA32 = (-_OMEGA * _WHEELBASE_M).astype(np.float32)  # rear axle phase x speed
# the peak force: 2 sum |F| df / static load; the band amplitude: sum |G|^2 df over a band
_PEAK_DF32 = tuple((2 * _DF_HZ / s).astype(np.float32) for s in _STATIC_N)
_BAND_DF32 = (_BAND_SUM * _DF_HZ[:, None]).astype(np.float32)


def _tyre_force_tf(axle_index: int, tyre_factor: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(real part, imaginary part, modulus) of the dynamic tyre force / road displacement
    (N/m) of a linear quarter car, -k_t A / (k_t - A) with k_t the tyre stiffness times
    ``tyre_factor``, (n, k) each."""
    a_re, a_im2, neg_a_im, a_abs, k_t1 = _AXLE_PARTS32[axle_index]
    k_t = k_t1 * tyre_factor
    d = a_re - k_t
    q = 1 / (d * d + a_im2)   # 1 / |A - k_t|^2
    kq = k_t * q
    return kq * (a_re * d + a_im2), (k_t * kq) * neg_a_im, (k_t * a_abs) * np.sqrt(q)


def _physics_raw(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    c = cont.astype(np.float32)
    h, length, v, tf = c[:, 0:1], c[:, 1:2], c[:, 2:3], c[:, 3:4]
    inv_v = 1 / v
    z = np.abs(_profile_ft(shape_idx, h, length, _FREQ32 * inv_v)) * inv_v  # time spectrum
    f_re, f_im, f_abs = _tyre_force_tf(0, tf)
    r_re, r_im, r_abs = _tyre_force_tf(1, tf)
    out = np.empty((len(c), N_PHYSICS), dtype=np.float32)
    out[:, 0] = (f_abs * z) @ _PEAK_DF32[0]
    out[:, 1] = (r_abs * z) @ _PEAK_DF32[1]
    # the ground force: both axles, the rear one delayed by wheelbase / v
    lag = _LAG_OMEGA32 * inv_v
    cos, sin = np.cos(lag), np.sin(lag)
    g_re = f_re + r_re * cos - r_im * sin
    g_im = f_im + r_re * sin + r_im * cos
    energy = (g_re * g_re + g_im * g_im) * (z * z)
    out[:, 2:] = np.sqrt(energy @ _BAND_DF32 + np.float32(1e-6))
    return np.log(out).astype(np.float64)


N_FEATURES = N_BASE_FEATURES + N_PHYSICS   # the "physics" feature set
PHYSICS_FEATURE_NAMES = (
    "ln:peak_tyre_force_front/static", "ln:peak_tyre_force_rear/static",
    *(f"ln:ground_force_{a:g}-{b:g}Hz"
      for a, b in zip(_BANDS_HZ[:-1], _BANDS_HZ[1:], strict=True)))


# -------------------------------------------------------------- modal phase features
# Where a wheel meets a kink of the profile (the hump's start and end, and a flat-top's
# ramp ends), the truck's modes ring; how the ringing of one kink meets that of the next
# decides the peak force and so the PPV. For a lag tau between two kinks (of one wheel,
# or of the front wheel and the rear one) and a mode of damped angular frequency w and
# decay rate s, the ringing left by the first kink is exp(-s tau) (cos w tau, sin w tau).
# The wheel-hop frequencies move from 8 to 25 Hz with the tyre factor, so a fixed set of
# frequencies cannot stand in for them: the modes are those of the linear 4-DoF truck
# (highfi.vehicle.damped_modes) at each scenario's tyre factor, interpolated in ln(tyre
# factor) over a table that spans every tyre factor a Scenario admits. An MLP of the
# plain inputs fits these oscillations poorly (its error on its own training rows was as
# large as on the test rows, whatever its width: docs/surrogate.md).
_MODE_LN_TF = np.linspace(*np.log(TYRE_FACTOR_RANGE), 129)


def _mode_table(vehicle) -> np.ndarray:
    """(129, 2, N_MODES): damped angular frequency (rad/s) and decay rate (1/s) of each mode
    over the tyre factors exp(_MODE_LN_TF)."""
    return np.array([damped_modes(vehicle.with_tyre_factor(float(f)))
                     for f in np.exp(_MODE_LN_TF)])


_MODE_TABLE = _mode_table(PRESETS[DEFAULT_VEHICLE])
_MODE_PER_LN_TF = (len(_MODE_LN_TF) - 1) / (_MODE_LN_TF[-1] - _MODE_LN_TF[0])
N_MODES = _MODE_TABLE.shape[2]
# the lags between the kinks met by the two wheels, in metres of road (divided by v):
# the flat-top's ramp a = c L and plateau L - 2a, L - a, L, the wheelbase b, and b
# combined with a, L - a and L (for the other shapes a is a fixed fraction of L too);
# each is |alpha L + beta|
LAG_NAMES = ("a", "L-2a", "L-a", "L", "b", "|b-a|", "b+a", "|b-(L-a)|", "b+L-a", "|b-L|",
             "b+L")
_C = (1 - _PLATEAU) / 2
_LAG_ALPHA = np.array([_C, 1 - 2 * _C, 1 - _C, 1, 0, -_C, _C, -(1 - _C), 1 - _C, -1, 1])
_LAG_BETA = np.array([0, 0, 0, 0, *[_WHEELBASE_M] * 7])
N_MODAL = 2 * N_MODES * len(LAG_NAMES)


def _lags_m(length: np.ndarray) -> np.ndarray:
    """The :data:`LAG_NAMES` distances (n, 11) in m for hump lengths ``length`` (n,)."""
    return np.abs(length[:, None] * _LAG_ALPHA + _LAG_BETA)


def _modes_at(ln_tf: np.ndarray) -> np.ndarray:
    """(n, 2, N_MODES) of :data:`_MODE_TABLE` linearly interpolated at ``ln_tf`` (n,) (the
    grid is uniform: one index and weight per row for all the columns)."""
    u = (ln_tf - _MODE_LN_TF[0]) * _MODE_PER_LN_TF
    # (truncation, then the clamp: the floor within the table; np.clip costs 3 times this)
    j = np.minimum(np.maximum(u.astype(np.int64), 0), len(_MODE_LN_TF) - 2)
    f = (u - j)[:, None, None]
    return _MODE_TABLE[j] * (1 - f) + _MODE_TABLE[j + 1] * f


def modal_features(cont: np.ndarray) -> np.ndarray:
    """(n, N_MODAL): exp(-s_k tau_j) cos(w_k tau_j), then the same with sin, for the modes k
    at the row's tyre factor and the lags tau_j = :func:`_lags_m` / speed; in [-1, 1].
    The oscillating part in float32 (2.5 times faster than float64; the phase is at most
    about 700 rad, so off by < 1e-4 rad, where exp(-s tau) has long made it moot)."""
    cont = np.atleast_2d(np.asarray(cont, dtype=float))
    modes = _modes_at(np.log(cont[:, 3])).astype(np.float32)        # (n, 2, modes)
    tau = (_lags_m(cont[:, 1]) / cont[:, 2:3]).astype(np.float32)   # (n, lags) s
    phase = modes[:, 0, :, None] * tau[:, None, :]                  # (n, modes, lags)
    amp = np.exp(-modes[:, 1, :, None] * tau[:, None, :])
    out = np.empty((len(cont), 2, N_MODES, len(LAG_NAMES)), dtype=np.float32)
    np.multiply(amp, np.cos(phase), out=out[:, 0])
    np.multiply(amp, np.sin(phase), out=out[:, 1])
    return out.reshape(len(cont), N_MODAL)


# The lags between kinks a shape has. A flat-top has four kinks (the ends of its two
# ramps), so all of LAG_NAMES; a half-sine and a Watts hump (a circular arc) only two, at
# its ends, so the lags L, b, |b-L| and b+L: for them the others are the lags of kinks
# that are not there (the flat-top's ramp fraction applied to a smooth profile).
SHAPE_LAGS = {"flat-top": LAG_NAMES, "half-sine": ("L", "b", "|b-L|", "b+L"),
              "watts": ("L", "b", "|b-L|", "b+L")}
# (shapes, N_MODAL): 1 where the modal feature's lag is one of the shape's (the layout of
# modal_features: cos then sin, each mode by lag)
_KINK_MASK = np.array([np.tile([lag in SHAPE_LAGS[shape] for lag in LAG_NAMES], 2 * N_MODES)
                       for shape in SHAPES], dtype=np.float32)


def kink_modal_features(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """:func:`modal_features` with the lags a row's shape does not have (SHAPE_LAGS) set to
    0: a half-sine's or Watts hump's ringing left by a kink it has not got."""
    return modal_features(cont) * _KINK_MASK[np.asarray(shape_idx, dtype=np.int64)]


# The feature sets a model can be trained on (its meta.json records which):
#   "physics"      one-hot shape, ln inputs, the physics features (format version 2 models)
#   "modal"        the same, then the modal phase features
#   "modal-kinks"  the same, with each shape's modal phase features of its own kinks only
#                  (the others 0; kink_modal_features)
FEATURE_SETS = {"physics": N_FEATURES, "modal": N_FEATURES + N_MODAL,
                "modal-kinks": N_FEATURES + N_MODAL}
assert tuple(FEATURE_SETS) == config.FEATURE_SETS


def n_features(feature_set: str) -> int:
    """The number of raw features of ``feature_set`` (:data:`FEATURE_SETS`)."""
    try:
        return FEATURE_SETS[feature_set]
    except (KeyError, TypeError):
        raise InputError(f"features = {feature_set!r} is not known; allowed values: "
                         f"{', '.join(FEATURE_SETS)}") from None


def scenario_inputs(scenarios) -> tuple[np.ndarray, np.ndarray]:
    """(shape index (n,) int, continuous (n, 4) float SI) of a list of scenarios; raise for
    the first entry that is not a Scenario or has a shape the surrogate does not cover."""
    try:
        if not all(isinstance(s, Scenario) for s in scenarios):
            raise TypeError
        shape_idx = np.fromiter((_SHAPE_INDEX[s.hump.shape] for s in scenarios),
                                dtype=np.int64, count=len(scenarios))
    except (TypeError, KeyError):
        for i, s in enumerate(scenarios):
            if not isinstance(s, Scenario):
                raise InputError(f"scenarios[{i}] = {s!r} must be a highfi.Scenario") from None
            if s.hump.shape not in _SHAPE_INDEX:
                raise InputError(f"scenarios[{i}]: shape = {s.hump.shape!r} is not covered by "
                                 f"the surrogate; allowed values: {', '.join(SHAPES)} (use the "
                                 "full solver, highfi run)") from None
        raise
    cont = np.array([(s.hump.height_m, s.hump.length_m, s.speed_m_s, s.tyre_factor)
                     for s in scenarios], dtype=float).reshape(len(scenarios), len(CONTINUOUS))
    return shape_idx, cont


_SHAPE_INDEX = {shape: i for i, shape in enumerate(SHAPES)}


def max_slopes(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """(n,) the largest |dz/dx| of each scenario's hump (highfi.road.Hump.max_slope, in
    closed form per shape): the flat-top's ramps (with the seed's plateau fraction), the
    half-sine's pi h / L, the Watts arc's edge slope."""
    from highfi.road import FLAT_TOP_PLATEAU_FRACTION

    shape_idx = np.asarray(shape_idx)
    h, length = np.asarray(cont)[:, 0], np.asarray(cont)[:, 1]
    radius = (length**2 / 4 + h**2) / (2 * h)
    return np.select(
        [shape_idx == 0, shape_idx == 1, shape_idx == 2],
        [h / (length * (1 - FLAT_TOP_PLATEAU_FRACTION) / 2), np.pi * h / length,
         (length / 2) / (radius - h)])


def in_box(cont: np.ndarray, bounds: dict[str, tuple[float, float]] = BOUNDS,
           rtol: float = 1e-9) -> np.ndarray:
    """Boolean (n,): every continuous input within its bounds (with a relative tolerance
    for unit-conversion noise such as 70 / 3.6 * 3.6)."""
    lo, hi = np.array([bounds[name] for name in CONTINUOUS]).T
    cont = np.atleast_2d(cont)
    return ((cont >= lo * (1 - rtol)) & (cont <= hi * (1 + rtol))).all(axis=1)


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


def features(shape_idx: np.ndarray, cont: np.ndarray, dtype=np.float64,
             feature_set: str = "physics") -> np.ndarray:
    """Raw model features (n, n_features(feature_set)) of type ``dtype``: one-hot shape, the
    natural log of the four continuous inputs (SI), then the :data:`N_PHYSICS` physics
    features (see :func:`physics_features`), already mapped to about [-1, 1] over the
    training domain, and for ``feature_set="modal"`` the :data:`N_MODAL` modal phase
    features (:func:`modal_features`, in [-1, 1]; "modal-kinks": those of the row's
    shape's own kinks, :func:`kink_modal_features`). The model scales the first seven to
    [-1, 1] with buffers of its own (the other columns get the identity scaling there).
    Computed in float64 and rounded once, so float32 features equal float64 ones cast to
    float32."""
    width = n_features(feature_set)
    shape_idx = np.asarray(shape_idx, dtype=np.int64)
    cont = np.atleast_2d(np.asarray(cont, dtype=float))
    x = np.zeros((len(shape_idx), width), dtype=dtype)
    x[np.arange(len(shape_idx)), shape_idx] = 1.0
    x[:, len(SHAPES):N_BASE_FEATURES] = np.log(cont)
    if len(shape_idx):
        x[:, N_BASE_FEATURES:N_FEATURES] = physics_features(shape_idx, cont)
        if feature_set == "modal-kinks":
            x[:, N_FEATURES:] = kink_modal_features(shape_idx, cont)
        elif width > N_FEATURES:
            x[:, N_FEATURES:] = modal_features(cont)
    return x


def physics_features(shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """The physics features (n, N_PHYSICS) of :func:`_physics_raw`, mapped linearly to
    [-1, 1] over a fixed sample of the default domain (:data:`BOUNDS`); a fixed map, so the
    features of a scenario do not depend on the data a model was trained on."""
    raw = _physics_raw(np.asarray(shape_idx, dtype=np.int64), np.asarray(cont, dtype=float))
    return raw * _PHYS_SCALE + _PHYS_OFFSET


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
# 2 (raw - lo) / (hi - lo) - 1 = raw * scale + offset
_PHYS_SCALE = 2 / (_PHYS_HI - _PHYS_LO)
_PHYS_OFFSET = -_PHYS_LO * _PHYS_SCALE - 1


def bounds_to_json(bounds: dict[str, tuple[float, float]]) -> dict[str, list[float]]:
    return {k: [float(v[0]), float(v[1])] for k, v in bounds.items()}


def bounds_from_json(doc: dict) -> dict[str, tuple[float, float]]:
    return check_bounds({k: tuple(v) for k, v in doc.items()})
