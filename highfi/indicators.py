"""Vibration indicators: high-pass, PPV, KB weighting, KB_F and the DIN 4150 assessment tables.

Seed section 3 (Ducarne et al. 2017, Eqs. 7-8) and DESIGN.md section 3.7. SI units throughout:
velocity in m/s, time in s, frequency in Hz. The DIN tables are quoted in mm/s, as the
standards print them, and say so in their names.

Every record function works along the last axis of ``v`` (shape ``(..., nt)``, sampled every
``dt_s`` seconds, first sample at t = 0) and returns a float for a 1-D record, otherwise an
array of shape ``v.shape[:-1]`` (or ``v.shape`` for time histories). None of them applies the
seed's 0.5 Hz high-pass by itself: call :func:`highpass` first, as the pipeline does.

Sampling. A 200 Hz record under-reads the peak of a 30 Hz tone by up to 1 - cos(pi 30/200),
about 11 %. :func:`ppv` and the KB functions therefore work on a band-limited interpolant of the
record (Kaiser-windowed sinc, scipy.signal.resample_poly), which is exact for content below
about 0.45 times the sampling rate. The interpolation needs 16 samples on each side, so within
the first and last 16 samples of a record the PPV is the largest sampled value (the records of
this project start at rest and have decayed by their end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy  # scipy.signal etc. load at first use: 0.6 s less at the app's start

from highfi.errors import InputError, check_choice, check_range

__all__ = [
    "AREA_CATEGORIES",
    "BAND_LIMIT_HIGHPASS_HZ",
    "BAND_LIMIT_LOWPASS_HZ",
    "BAND_LIMIT_ORDER",
    "BUILDING_TYPES",
    "HIGHPASS_CORNER_HZ",
    "KBF_TAU_S",
    "KB_CORNER_HZ",
    "LimitCheck",
    "MIN_SAMPLES",
    "PERIODS",
    "din4150_2_limits",
    "din4150_2_limits_si",
    "din4150_3_guideline_ppv_mm_s",
    "dominant_frequency_hz",
    "highpass",
    "kb_weighting",
    "kb_weighting_response",
    "kbf",
    "kbf_from_weighted",
    "kbf_max",
    "limit_distance",
    "ppv",
    "ppv_components",
]

HIGHPASS_CORNER_HZ = 0.5
"""Seed section 3: high-pass applied to every record before the indicators (Hz)."""

KB_CORNER_HZ = 5.6
"""f0 of the KB weighting |H(f)| = 1/sqrt(1 + (f0/f)^2), DIN 45669-1 / DIN 4150-2 (Hz)."""

KBF_TAU_S = 0.125
"""Time constant of the KB_F running mean ("fast"), DIN 4150-2 and seed Eq. 8 (s)."""

BAND_LIMIT_HIGHPASS_HZ = 1.0
BAND_LIMIT_LOWPASS_HZ = 80.0
BAND_LIMIT_ORDER = 2
"""Band limits of the measuring chain (DIN 45669-1 measuring band 1-80 Hz).

Documented assumption: the standard's band limitation is modelled as a 2nd-order Butterworth
high-pass at 1 Hz in series with a 2nd-order Butterworth low-pass at 80 Hz (-3 dB at both
band edges, 12 dB per octave outside). The standard's text and its class-1 tolerance table
were not at hand, so neither the orders nor the tolerances are checked against it; replace
them here if a sourced realisation is found. Their effect at 10 Hz is a factor
1/sqrt(1 + (1/10)^4) * 1/sqrt(1 + (10/80)^4) = 0.99983 (0.017 %); at 1 Hz and at 80 Hz it
is 1/sqrt(2).
"""

MIN_SAMPLES = 8
"""Fewest samples a record may have along its time axis."""

AREA_CATEGORIES = ("industrial", "commercial", "mixed", "residential", "special")
PERIODS = ("day", "night")
BUILDING_TYPES = ("commercial", "residential", "sensitive")

# Band-limited interpolation: Kaiser-windowed sinc, 16 input samples each side, beta 8.
# Measured on sinusoids: peak error <= 2e-4 up to 0.42 fs, <= 2e-3 at 0.45 fs.
_INTERP_HALF_LENGTH = 16
_INTERP_KAISER_BETA = 8.0
_PPV_UPSAMPLE = 8
# The KB chain is run at U times the record's rate, U the smallest integer for which the
# digital response is within 1 % (complex, so magnitude and phase) of the analogue one.
_KB_MAX_RESPONSE_ERROR = 0.01
_USABLE_FRACTION_OF_FS = 0.45
_KB_MAX_DT_S = 0.05
_KB_MAX_OVERSAMPLING = 64


# --------------------------------------------------------------------------- validation


def _check_dt(dt_s: object, hi: float = math.inf) -> float:
    if math.isinf(hi):
        return check_range("dt_s", dt_s, 0.0, hi, "s", lo_open=True, hi_open=True)
    return check_range("dt_s", dt_s, 0.0, hi, "s", lo_open=True)


def _check_int(name: str, value: object, lo: int, hi: int) -> int:
    x = check_range(name, value, lo, hi, "")
    if x != int(x):
        raise InputError(f"{name} = {value!r} is not an integer; allowed range [{lo}, {hi}]")
    return int(x)


def _as_record(v: object, name: str = "v", min_samples: int = MIN_SAMPLES) -> np.ndarray:
    """Return ``v`` as a float array with a time axis last, or raise :class:`InputError`."""
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} is not an array of numbers (m/s): {exc}") from None
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)
    ):
        raise InputError(f"{name} must hold real numbers (velocity, m/s); got dtype {a.dtype}")
    if a.ndim == 0:
        raise InputError(f"{name} is a scalar; it must be a record with time along its last axis")
    if 0 in a.shape[:-1]:
        raise InputError(f"{name} has shape {a.shape}: an empty leading axis")
    nt = a.shape[-1]
    if nt < min_samples:
        raise InputError(
            f"{name} has {nt} samples along its last (time) axis; "
            f"allowed range [{min_samples}, inf) samples"
        )
    a = a.astype(float, copy=False)
    bad = int(np.count_nonzero(~np.isfinite(a)))
    if bad:
        raise InputError(f"{name} contains {bad} non-finite values (NaN or inf); m/s expected")
    return a


def _out(x: np.ndarray) -> float | np.ndarray:
    return float(x) if np.ndim(x) == 0 else x


# ------------------------------------------------------------------------ band-limited upsampling


@lru_cache(maxsize=32)
def _interp_filter(up: int) -> np.ndarray:
    """Low-pass FIR at the input Nyquist frequency for upsampling by ``up``."""
    return scipy.signal.firwin(
        2 * _INTERP_HALF_LENGTH * up + 1, 1.0 / up, window=("kaiser", _INTERP_KAISER_BETA)
    )


def _upsample(a: np.ndarray, up: int, padtype: str = "constant") -> np.ndarray:
    """Band-limited interpolation by an integer factor; sample k is at time k dt / up."""
    if up == 1:
        return a
    return scipy.signal.resample_poly(a, up, 1, axis=-1, window=_interp_filter(up), padtype=padtype)


def _refined_max_abs(y: np.ndarray, margin: int) -> np.ndarray:
    """max |y| along the last axis over y[..., margin:-margin], refined by a parabola.

    The parabola through the largest sample and its two neighbours recovers the peak between
    samples; the neighbours exist because margin >= 1.
    """
    n = y.shape[-1]
    core = np.abs(y[..., margin : n - margin])
    j = np.argmax(core, axis=-1)[..., None] + margin
    y1 = np.take_along_axis(y, j, axis=-1)
    s = np.where(y1 < 0, -1.0, 1.0)
    y0 = s * np.take_along_axis(y, j - 1, axis=-1)
    y2 = s * np.take_along_axis(y, j + 1, axis=-1)
    y1 = np.abs(y1)
    den = y0 - 2.0 * y1 + y2
    with np.errstate(divide="ignore", invalid="ignore"):
        refined = np.where(den < 0, y1 - (y0 - y2) ** 2 / (8.0 * den), y1)
    return refined[..., 0]


def _peak(raw: np.ndarray, up_rec: np.ndarray, up: int) -> np.ndarray:
    """Peak of |raw| using its upsampled version away from the record ends."""
    peak_raw = np.max(np.abs(raw), axis=-1)
    margin = _INTERP_HALF_LENGTH * up
    if up == 1 or up_rec.shape[-1] <= 2 * margin + 2:
        return peak_raw
    return np.maximum(peak_raw, _refined_max_abs(up_rec, margin))


# ------------------------------------------------------------------------------ high-pass


def highpass(
    v: object, dt_s: float, f_c_hz: float = HIGHPASS_CORNER_HZ, order: int = 4
) -> np.ndarray:
    """Zero-phase Butterworth high-pass along the last axis (seed section 3: 0.5 Hz).

    scipy.signal.butter (second-order sections) run forward and backward with
    scipy.signal.sosfiltfilt, so the phase is zero and the magnitude is the square of the
    Butterworth one: |H(f)| = 1 / (1 + (f_c / f)^(2 order)), i.e. one half at ``f_c_hz``.
    The record is extended at both ends by even (mirror) reflection over three periods of
    ``f_c_hz`` (at most the record length less one sample). Mirror reflection keeps the local
    level of a record that starts or ends in motion; odd reflection (scipy's default) would
    step the level by twice the end value there, and the 0.5 Hz filter would carry that step
    for seconds into the record. A sine switched on abruptly still has genuine low-frequency
    content which the filter removes (about 0.1 % of its amplitude 2 s in, at 0.5 Hz).

    Parameters
    ----------
    v : array_like, shape (..., nt)
        Velocity records (m/s), time along the last axis.
    dt_s : float
        Sampling interval (s).
    f_c_hz : float
        Corner frequency (Hz), 0 < f_c_hz < 1 / (2 dt_s).
    order : int
        Butterworth order of the one-way filter, 1-12.

    Returns
    -------
    numpy.ndarray, shape (..., nt)
        Filtered velocity (m/s).
    """
    a = _as_record(v)
    fs = 1.0 / _check_dt(dt_s)
    fc = check_range("f_c_hz", f_c_hz, 0.0, fs / 2, "Hz", lo_open=True, hi_open=True)
    n = _check_int("order", order, 1, 12)
    sos = scipy.signal.butter(n, fc, btype="highpass", fs=fs, output="sos")
    padlen = min(a.shape[-1] - 1, math.ceil(3.0 * fs / fc))
    return scipy.signal.sosfiltfilt(sos, a, axis=-1, padtype="even", padlen=padlen)


# ------------------------------------------------------------------------------------ PPV


def ppv(v: object, dt_s: float, *, upsample: int = _PPV_UPSAMPLE) -> float | np.ndarray:
    """Peak particle velocity max |v(t)| along the last axis, independent of the sampling.

    Seed Eq. 7. The record is interpolated band-limited by ``upsample`` (Kaiser-windowed sinc,
    16 input samples each side) and the largest value is refined by a parabola through its
    neighbours. For content below 0.42 / dt_s the error is below 0.02 %: a 30 Hz sine sampled at
    200 Hz reads its amplitude within 0.01 % at any phase, where the largest sample of a single
    30 Hz peak can be 11 % low. Within 16 samples of either end of the record only the sampled
    values are used.

    Parameters
    ----------
    v : array_like, shape (..., nt)
        Velocity records (m/s), time along the last axis.
    dt_s : float
        Sampling interval (s); only checked, the peak does not depend on it.
    upsample : int
        Interpolation factor, 1-64; 1 gives the largest sampled value.

    Returns
    -------
    float or numpy.ndarray, shape v.shape[:-1]
        PPV (m/s).
    """
    a = _as_record(v)
    _check_dt(dt_s)
    up = _check_int("upsample", upsample, 1, 64)
    return _out(_peak(a, _upsample(a, up), up))


def ppv_components(
    v_xyz: object, dt_s: float, *, upsample: int = _PPV_UPSAMPLE
) -> dict[str, float | np.ndarray]:
    """PPV of each component, their maximum, and the peak of the vector magnitude.

    Parameters
    ----------
    v_xyz : array_like, shape (3, ..., nt)
        Velocity components x (along the road), y (across), z (vertical) (m/s).
    dt_s : float
        Sampling interval (s).
    upsample : int
        Interpolation factor, 1-64 (see :func:`ppv`).

    Returns
    -------
    dict
        ``"x"``, ``"y"``, ``"z"``: PPV of each component (m/s); ``"max"``: the largest of the
        three; ``"vector"``: max of sqrt(vx^2 + vy^2 + vz^2) over time, taken on the same
        band-limited interpolant (m/s). Floats for 1-D components, else arrays of shape
        v_xyz.shape[1:-1].
    """
    a = _as_record(v_xyz, "v_xyz")
    if a.ndim < 2 or a.shape[0] != 3:
        raise InputError(
            f"v_xyz has shape {a.shape}; its first axis must hold the 3 components x, y, z"
        )
    _check_dt(dt_s)
    up = _check_int("upsample", upsample, 1, 64)
    u = _upsample(a, up)
    comp = _peak(a, u, up)
    vector = _peak(np.sqrt(np.sum(a**2, axis=0)), np.sqrt(np.sum(u**2, axis=0)), up)
    return {
        "x": _out(comp[0]),
        "y": _out(comp[1]),
        "z": _out(comp[2]),
        "max": _out(np.max(comp, axis=0)),
        "vector": _out(vector),
    }


# ------------------------------------------------------------------------------ KB weighting


def kb_weighting_response(f_hz: object, band_limits: bool = True) -> np.ndarray:
    """Analogue frequency response of the KB weighting chain that :func:`kb_weighting` follows.

    H_KB(s) = s / (s + w0), w0 = 2 pi 5.6 rad/s, so |H_KB(f)| = 1 / sqrt(1 + (5.6 / f)^2)
    (DIN 45669-1, DIN 4150-2). With ``band_limits`` it is multiplied by the documented
    measuring-band assumption (see :data:`BAND_LIMIT_ORDER`): 2nd-order Butterworth high-pass
    1 Hz and low-pass 80 Hz.

    Parameters
    ----------
    f_hz : array_like
        Frequencies (Hz), >= 0.
    band_limits : bool
        Include the 1-80 Hz band limits.

    Returns
    -------
    numpy.ndarray of complex
        H(j 2 pi f), dimensionless.
    """
    f = np.asarray(f_hz, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f < 0):
        raise InputError("f_hz must be finite frequencies; allowed range [0, inf) Hz")
    s = 2j * np.pi * f
    h = s / (s + 2 * np.pi * KB_CORNER_HZ)
    if band_limits:
        w1 = 2 * np.pi * BAND_LIMIT_HIGHPASS_HZ
        w2 = 2 * np.pi * BAND_LIMIT_LOWPASS_HZ
        h = h * s**2 / (s**2 + math.sqrt(2) * w1 * s + w1**2)
        h = h * w2**2 / (s**2 + math.sqrt(2) * w2 * s + w2**2)
    return h


def _kb_sos(fs: float, band_limits: bool) -> np.ndarray:
    # butter pre-warps its corner, so each corner is exact after the bilinear transform.
    sos = [scipy.signal.butter(1, KB_CORNER_HZ, btype="highpass", fs=fs, output="sos")]
    if band_limits:
        o = BAND_LIMIT_ORDER
        sos.append(scipy.signal.butter(o, BAND_LIMIT_HIGHPASS_HZ, btype="highpass", fs=fs,
                                       output="sos"))
        sos.append(scipy.signal.butter(o, BAND_LIMIT_LOWPASS_HZ, btype="lowpass", fs=fs,
                                       output="sos"))
    return np.vstack(sos)


@lru_cache(maxsize=64)
def _kb_design(fs: float, band_limits: bool) -> tuple[int, np.ndarray]:
    """Oversampling factor and SOS of the causal KB chain for a record sampled at ``fs``.

    The bilinear transform compresses the frequency axis towards Nyquist; running the filter at
    U fs, U chosen here, keeps its response within 1 % (complex) of the analogue chain from
    0.5 Hz to min(80 Hz, 0.45 fs).
    """
    f_top = min(BAND_LIMIT_LOWPASS_HZ, _USABLE_FRACTION_OF_FS * fs)
    f = np.geomspace(min(0.5, f_top / 2), f_top, 256)
    h_a = kb_weighting_response(f, band_limits)
    for up in range(1, _KB_MAX_OVERSAMPLING + 1):
        fs_up = up * fs
        if band_limits and BAND_LIMIT_LOWPASS_HZ >= _USABLE_FRACTION_OF_FS * fs_up:
            continue
        sos = _kb_sos(fs_up, band_limits)
        _, h_d = scipy.signal.sosfreqz(sos, worN=f, fs=fs_up)
        if np.max(np.abs(h_d / h_a - 1.0)) <= _KB_MAX_RESPONSE_ERROR:
            return up, sos
    return up, sos  # pragma: no cover - unreachable for fs >= 1 / _KB_MAX_DT_S


def _kb_oversampled(a: np.ndarray, dt_s: float, band_limits: bool) -> tuple[np.ndarray, int]:
    up, sos = _kb_design(1.0 / dt_s, bool(band_limits))
    # 'line' removes the straight line between the end samples before interpolating, so a
    # record that does not start or end at zero does not ring at its ends.
    u = _upsample(a, up, padtype="line")
    return scipy.signal.sosfilt(sos, u, axis=-1), up


def kb_weighting(v: object, dt_s: float, band_limits: bool = True) -> np.ndarray:
    """KB(t): velocity weighted by the DIN 45669-1 / DIN 4150-2 KB filter.

    H(s) = s / (s + w0), w0 = 2 pi 5.6 rad/s, a first-order high-pass with
    |H(f)| = 1 / sqrt(1 + (5.6 Hz / f)^2). It is realised as a causal IIR filter (bilinear
    transform with the corner pre-warped, scipy.signal.butter) starting from rest at t = 0,
    run on the record interpolated band-limited to U times its sampling rate, with U chosen so
    that the digital response is within 1 % of the analogue one in magnitude and phase from
    0.5 Hz to min(80 Hz, 0.45 / dt_s) (U = 2 at 200 Hz without band limits, 6 with them). The
    result is returned at the record's own sampling instants. The interpolation looks 16 input
    samples ahead; it moves no energy in time.

    Band limits (``band_limits=True``, the default): DIN 45669-1 specifies a 1-80 Hz measuring
    band. Documented assumption: a 2nd-order Butterworth high-pass at 1 Hz and low-pass at
    80 Hz (see :data:`BAND_LIMIT_ORDER` and :func:`kb_weighting_response`); they change the
    weighting by 0.017 % at 10 Hz, less than 0.2 % from 4 to 20 Hz, less than 0.5 % from 3.2
    to 25 Hz, and by 1/sqrt(2) at 1 Hz and 80 Hz.
    ``band_limits=False`` gives the pure KB weighting.

    Parameters
    ----------
    v : array_like, shape (..., nt)
        Unweighted velocity records (m/s), time along the last axis.
    dt_s : float
        Sampling interval (s), at most 0.05 s.
    band_limits : bool
        Apply the 1-80 Hz band limits of the measuring chain.

    Returns
    -------
    numpy.ndarray, shape (..., nt)
        KB(t) (m/s; DIN 4150-2 quotes KB values in mm/s: multiply by 1e3).
    """
    a = _as_record(v)
    dt = _check_dt(dt_s, _KB_MAX_DT_S)
    kb_up, up = _kb_oversampled(a, dt, band_limits)
    return kb_up[..., ::up]


# ------------------------------------------------------------------------------------ KB_F


def _running_mean_square(g: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """y(t) = (1/tau) int_0^t g(s) exp(-(t - s)/tau) ds, exact for piecewise-linear g.

    Over one step h, with a = exp(-h/tau) and x = h/tau:
    y[n] = a y[n-1] + c1 g[n] + c0 g[n-1], c1 = 1 - (1 - a)/x, c0 = (1 - a)/x - a,
    and y[0] = 0 (the integral starts at t = 0).
    """
    x = dt_s / tau_s
    a = math.exp(-x)
    if x < 1e-3:  # series: avoids the cancellation in 1 - (1 - a)/x
        c1 = x / 2 - x**2 / 6 + x**3 / 24
        c0 = x / 2 - x**2 / 3 + x**3 / 8
    else:
        q = -math.expm1(-x) / x
        c1 = 1.0 - q
        c0 = q - a
    zi = -c1 * g[..., :1]
    y, _ = scipy.signal.lfilter([c1, c0], [1.0, -a], g, axis=-1, zi=zi)
    return np.maximum(y, 0.0)


def _check_tau(tau_s: object) -> float:
    return check_range("tau_s", tau_s, 0.0, math.inf, "s", lo_open=True, hi_open=True)


def kbf_from_weighted(kb: object, dt_s: float, tau_s: float = KBF_TAU_S) -> np.ndarray:
    """KB_F(t) = sqrt((1/tau) int_0^t KB(s)^2 exp(-(t - s)/tau) ds) of an already weighted KB.

    Seed Eq. 8, DIN 4150-2. The integral is evaluated exactly for KB^2 linear between samples,
    with a one-pole recursion (scipy.signal.lfilter, a = exp(-dt/tau)); there is no step-size
    condition. Sampling: KB^2 of a tone of frequency f oscillates at 2f, which a 200 Hz record
    holds poorly above about 30 Hz, but the running mean passes that ripple attenuated by
    1/sqrt(1 + (4 pi f tau)^2) (1/47 at 30 Hz), so the mean level, which is exact, dominates.
    :func:`kbf` works on an oversampled KB for that reason.

    Parameters
    ----------
    kb : array_like, shape (..., nt)
        KB-weighted velocity (m/s), e.g. from :func:`kb_weighting`.
    dt_s : float
        Sampling interval (s).
    tau_s : float
        Time constant (s); DIN 4150-2 "fast": 0.125 s.

    Returns
    -------
    numpy.ndarray, shape (..., nt)
        KB_F(t) (m/s), zero at t = 0.
    """
    a = _as_record(kb, "kb")
    dt = _check_dt(dt_s)
    tau = _check_tau(tau_s)
    return np.sqrt(_running_mean_square(a * a, dt, tau))


def _kbf_oversampled(v, dt_s, tau_s, band_limits) -> tuple[np.ndarray, int]:
    a = _as_record(v)
    dt = _check_dt(dt_s, _KB_MAX_DT_S)
    tau = _check_tau(tau_s)
    kb_up, up = _kb_oversampled(a, dt, band_limits)
    return np.sqrt(_running_mean_square(kb_up * kb_up, dt / up, tau)), up


def kbf(v: object, dt_s: float, tau_s: float = KBF_TAU_S, band_limits: bool = True) -> np.ndarray:
    """KB_F(t) of a raw (unweighted) velocity record, the KB weighting included.

    KB_F(t) = sqrt((1/tau) int_0^t KB(s)^2 exp(-(t - s)/tau) ds) (seed Eq. 8, DIN 4150-2),
    with KB from :func:`kb_weighting`. The running mean is exact for KB^2 linear between the
    samples of the oversampled KB (see :func:`kb_weighting`), and returned at the record's
    sampling instants.

    Parameters
    ----------
    v : array_like, shape (..., nt)
        Unweighted velocity records (m/s), time along the last axis.
    dt_s : float
        Sampling interval (s), at most 0.05 s.
    tau_s : float
        Time constant (s), default 0.125 s.
    band_limits : bool
        Apply the 1-80 Hz band limits in the KB weighting.

    Returns
    -------
    numpy.ndarray, shape (..., nt)
        KB_F(t) (m/s; multiply by 1e3 for the DIN 4150-2 KB values in mm/s).
    """
    y, up = _kbf_oversampled(v, dt_s, tau_s, band_limits)
    return y[..., ::up]


def kbf_max(
    v: object, dt_s: float, tau_s: float = KBF_TAU_S, band_limits: bool = True
) -> float | np.ndarray:
    """KB_F,max: the maximum over time of :func:`kbf` (taken on the oversampled KB_F).

    Parameters
    ----------
    v : array_like, shape (..., nt)
        Unweighted velocity records (m/s).
    dt_s : float
        Sampling interval (s), at most 0.05 s.
    tau_s : float
        Time constant (s), default 0.125 s.
    band_limits : bool
        Apply the 1-80 Hz band limits in the KB weighting.

    Returns
    -------
    float or numpy.ndarray, shape v.shape[:-1]
        KB_F,max (m/s; compare 1e3 times it with the DIN 4150-2 A values).
    """
    y, _ = _kbf_oversampled(v, dt_s, tau_s, band_limits)
    return _out(np.max(y, axis=-1))


# ------------------------------------------------------------------------ dominant frequency


def dominant_frequency_hz(
    v: object, dt_s: float, f_min_hz: float = 1.0, f_max_hz: float | None = None
) -> float | np.ndarray:
    """Frequency of the largest peak of the amplitude spectrum |V(f)| (Hz).

    Choice: DIN 4150-3 pairs the PPV with the dominant frequency of the record; it can be read
    from the period of the peak half-cycle (zero crossings) or from the spectrum. The spectrum
    is used here because it is deterministic and insensitive to noise and small wiggles. The
    record is transformed whole (no window, it is a transient), zero-padded to at least 16 times
    its length, and the largest bin in [f_min_hz, f_max_hz] is refined by a parabola.

    Parameters
    ----------
    v : array_like, shape (..., nt)
        Velocity records (m/s).
    dt_s : float
        Sampling interval (s).
    f_min_hz : float
        Lowest frequency searched (Hz); DIN 4150-3 tables start at 1 Hz.
    f_max_hz : float, optional
        Highest frequency searched (Hz); default the Nyquist frequency 1 / (2 dt_s).

    Returns
    -------
    float or numpy.ndarray, shape v.shape[:-1]
        Dominant frequency (Hz).
    """
    a = _as_record(v)
    fs = 1.0 / _check_dt(dt_s)
    nyq = fs / 2
    fmin = check_range("f_min_hz", f_min_hz, 0.0, nyq, "Hz", hi_open=True)
    fmax = (
        nyq
        if f_max_hz is None
        else check_range("f_max_hz", f_max_hz, fmin, nyq, "Hz", lo_open=True)
    )
    nt = a.shape[-1]
    nfft = int(2 ** math.ceil(math.log2(16 * nt)))
    spec = np.abs(np.fft.rfft(a, n=nfft, axis=-1))
    f = np.fft.rfftfreq(nfft, d=1.0 / fs)
    sel = np.flatnonzero((f >= fmin) & (f <= fmax))
    if sel.size == 0:
        raise InputError(
            f"f_min_hz = {fmin:g} Hz and f_max_hz = {fmax:g} Hz leave no frequency to search; "
            f"allowed range [0, {nyq:g}] Hz"
        )
    k = sel[0] + np.argmax(spec[..., sel], axis=-1)
    km = np.clip(k - 1, 0, spec.shape[-1] - 1)
    kp = np.clip(k + 1, 0, spec.shape[-1] - 1)
    y0 = np.take_along_axis(spec, km[..., None], axis=-1)[..., 0]
    y1 = np.take_along_axis(spec, k[..., None], axis=-1)[..., 0]
    y2 = np.take_along_axis(spec, kp[..., None], axis=-1)[..., 0]
    den = y0 - 2 * y1 + y2
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where((den < 0) & (km < k) & (kp > k), 0.5 * (y0 - y2) / den, 0.0)
    return _out(np.clip((k + shift) * fs / nfft, fmin, fmax))


# ---------------------------------------------------------------------------- DIN 4150-2

# DIN 4150-2:1999-06, Tabelle 1: Anhaltswerte A_u, A_o, A_r for the assessment of vibration in
# dwellings and similarly used rooms, compared with KB_F,max (A_u, A_o) and the assessment
# value KB_FTr (A_r); KB values in mm/s. Rows by the area the building stands in (BauNVO):
#   1 industrial   Industriegebiete (section 9 BauNVO)
#   2 commercial   Gewerbegebiete (section 8)
#   3 mixed        Kern-, Misch-, Dorfgebiete (sections 5-7)
#   4 residential  reine/allgemeine Wohngebiete, Kleinsiedlungsgebiete (sections 2-4)
#   5 special      besonders schutzbeduerftige Einwirkungsorte, e.g. hospitals, spa clinics,
#                  in Sondergebieten (section 11)
# day 06:00-22:00, night 22:00-06:00. Values as given in the project brief; they agree with the
# table transcribed by an instrument maker's manual (Metra Mess- und Frequenztechnik,
# VibroMatrix documentation "Anhaltswerte", backup.mmf.de/vm-doc/anhaltswerte.htm), whose
# road-traffic listing however prints A_o = 0.3 for residential areas by day, which contradicts
# its own general rows (3) and is taken here as a misprint. The source-specific rules of
# DIN 4150-2 section 6.5 (rare events, rail, construction) are not applied.
_DIN4150_2_TABLE1_MM_S: dict[tuple[str, str], tuple[float, float, float]] = {
    ("industrial", "day"): (0.4, 6.0, 0.2),
    ("industrial", "night"): (0.3, 0.6, 0.15),
    ("commercial", "day"): (0.3, 6.0, 0.15),
    ("commercial", "night"): (0.2, 0.4, 0.1),
    ("mixed", "day"): (0.2, 5.0, 0.1),
    ("mixed", "night"): (0.15, 0.3, 0.07),
    ("residential", "day"): (0.15, 3.0, 0.07),
    ("residential", "night"): (0.1, 0.2, 0.05),
    ("special", "day"): (0.1, 3.0, 0.05),
    ("special", "night"): (0.1, 0.15, 0.05),
}


def din4150_2_limits(area: str, period: str) -> dict[str, float]:
    """DIN 4150-2 (1999) Table 1 guideline values for people in buildings, in mm/s.

    KB_F,max <= A_u: requirement met. KB_F,max > A_o: not met. In between: met if the
    assessment value KB_FTr <= A_r. Source and row meanings: see ``_DIN4150_2_TABLE1_MM_S``
    in this module.

    Parameters
    ----------
    area : str
        One of :data:`AREA_CATEGORIES`: "industrial", "commercial", "mixed", "residential",
        "special" (hospitals, spa clinics).
    period : str
        "day" (06-22 h) or "night" (22-06 h).

    Returns
    -------
    dict
        ``{"A_u": ..., "A_o": ..., "A_r": ...}`` in mm/s (KB values, as the standard prints
        them). :func:`din4150_2_limits_si` gives the same in m/s.
    """
    check_choice("area", area, AREA_CATEGORIES)
    check_choice("period", period, PERIODS)
    a_u, a_o, a_r = _DIN4150_2_TABLE1_MM_S[(area, period)]
    return {"A_u": a_u, "A_o": a_o, "A_r": a_r}


def din4150_2_limits_si(area: str, period: str) -> dict[str, float]:
    """:func:`din4150_2_limits` in m/s: keys ``"A_u_m_s"``, ``"A_o_m_s"``, ``"A_r_m_s"``."""
    mm = din4150_2_limits(area, period)
    return {f"{k}_m_s": 1e-3 * val for k, val in mm.items()}


# ---------------------------------------------------------------------------- DIN 4150-3

# DIN 4150-3:1999-02 (unchanged in DIN 4150-3:2016-12), Tabelle 1, columns 2-4: guideline values
# for the short-term vibration velocity v_i at the foundation, in mm/s, for 1-10 Hz, 10-50 Hz
# and 50-100 Hz ("bei Frequenzen ueber 100 Hz duerfen mindestens die Werte fuer 100 Hz
# angesetzt werden"). Column 5 (top floor, horizontal) is not included. Rows:
#   1 commercial   buildings used for commercial purposes, industrial buildings and similar
#   2 residential  dwellings and buildings of similar design and/or use
#   3 sensitive    structures particularly sensitive to vibration, not in rows 1-2, and of
#                  great intrinsic value (e.g. listed buildings)
# Within a band the value varies linearly with frequency between the nodes below (brief's
# reading; the standard's Figure 1 draws these lines on a logarithmic frequency axis).
_DIN4150_3_NODES_HZ = (10.0, 50.0, 100.0)
_DIN4150_3_TABLE1_MM_S: dict[str, tuple[float, float, float]] = {
    "commercial": (20.0, 40.0, 50.0),
    "residential": (5.0, 15.0, 20.0),
    "sensitive": (3.0, 8.0, 10.0),
}


def din4150_3_guideline_ppv_mm_s(building_type: str, frequency_hz: object) -> float | np.ndarray:
    """DIN 4150-3 Table 1 short-term guideline PPV at the foundation (mm/s).

    Constant below 10 Hz (the table's 1-10 Hz value, also used below 1 Hz, outside the table),
    linear in frequency from 10 to 50 Hz and from 50 to 100 Hz, and the 100 Hz value above
    100 Hz. Source: see ``_DIN4150_3_TABLE1_MM_S`` in this module.

    Parameters
    ----------
    building_type : str
        One of :data:`BUILDING_TYPES`: "commercial" (and industrial), "residential",
        "sensitive" (listed and vibration-sensitive structures).
    frequency_hz : float or array_like
        Dominant frequency (Hz), >= 0, e.g. from :func:`dominant_frequency_hz`.

    Returns
    -------
    float or numpy.ndarray
        Guideline PPV (mm/s), shaped like ``frequency_hz``.
    """
    check_choice("building_type", building_type, BUILDING_TYPES)
    try:
        f = np.asarray(frequency_hz, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"frequency_hz = {frequency_hz!r} is not a number; allowed range [0, inf) Hz"
        ) from None
    bad = ~np.isfinite(f) | (f < 0)
    if np.any(bad):
        first = f[bad].flat[0] if f.ndim else f
        raise InputError(f"frequency_hz = {first:g} Hz is out of range; allowed range [0, inf) Hz")
    values = np.interp(f, _DIN4150_3_NODES_HZ, _DIN4150_3_TABLE1_MM_S[building_type])
    return _out(values)


# ------------------------------------------------------ where a limit is met, over distance

@dataclass(frozen=True)
class LimitCheck:
    """Where a limit is met. ``status``: "everywhere" (met at every distance of the
    result), "beyond" (met at every distance >= ``distance_m``), "nowhere" (exceeded at the
    farthest distance of the result)."""

    status: str
    distance_m: float | None
    range_m: tuple[float, float]

    def text(self) -> str:
        lo, hi = self.range_m
        if self.status == "everywhere":
            return f"met at every distance ({lo:g}-{hi:g} m)"
        if self.status == "nowhere":
            return f"not met within {hi:g} m"
        return f"met beyond {self.distance_m:.1f} m"


def limit_distance(distances_m, values, limit: float) -> LimitCheck:
    """The distance beyond which ``values`` (over ``distances_m``, ascending) stay at or
    below ``limit``: log-log interpolation between the last receiver above the limit and
    the next one."""
    d = np.asarray(distances_m, dtype=float)
    v = np.asarray(values, dtype=float)
    rng = (float(d[0]), float(d[-1]))
    above = np.flatnonzero(v > limit)
    if above.size == 0:
        return LimitCheck("everywhere", float(d[0]), rng)
    i = int(above[-1])
    if i == len(d) - 1:
        return LimitCheck("nowhere", None, rng)
    v0, v1 = v[i], v[i + 1]
    if v0 > 0 and v1 > 0 and v0 != v1:
        t = math.log(v0 / limit) / math.log(v0 / v1)
        x = math.exp(math.log(d[i]) + t * (math.log(d[i + 1]) - math.log(d[i])))
    else:
        x = d[i + 1]
    return LimitCheck("beyond", float(min(max(x, d[i]), d[i + 1])), rng)
