"""Rolling tyre contact: radial-spring enveloping model and point contact (seed Fig. 3).

A tyre is not a point follower. In the radial-spring model (Davis 1974; the "assembly of
springs" of seed Fig. 3, after Fromm) the tread is a ring of radial springs around a rigid
rim of radius R; each spring whose tip would enter the road is compressed along its ray.
Over a sharp edge several springs share the load, so the tyre *envelops* the obstacle and
the wheel is lifted smoothly.

How the model is used here (the effective-road-profile method, Schmeitz 2004): for each
wheel-centre position x_c the radial-spring tyre is rolled quasi-statically over the road
at its constant static load; the height of its centre, minus the flat-road value, is the
effective profile w(x_c). The vertical tyre force in the vehicle model is then

    F = max(0, F_static + k_t (w(x_c) - z_axle) + c_t (v w'(x_c) - dz_axle/dt)),

with ``z_axle`` the axle displacement from its static position. On a flat road w = 0, so
the tyre has exactly the point-contact stiffness k_t of Table 1 and the static deflection
F_static / k_t, as DESIGN.md 3.2 asks; what the springs change is the *shape* of the input
over an obstacle. Point contact uses w(x) = z_road(x).

The radial spring density only sets the contact length; it is chosen so that the
radial-spring tyre has the static deflection d0 = F_static / k_t on a flat road. The
contact length on a flat road is then 2 sqrt(2 R d0 - d0^2) (chord of the deflected arc).

The radial profile costs 20-110 ms (the Newton iterations over every wheel position), and
it does not depend on the speed: :func:`effective_profile` keeps the last
:data:`PROFILE_CACHE_SIZE` profiles (each a few hundred KB at most), so the next crossing
of the same hump by the same tyre, at another speed, reuses it. A cached profile's arrays
are read-only, and it is the very object the first call returned, so the numbers are the
same bit for bit.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from highfi.errors import InputError, check_choice, check_range
from highfi.road import Hump

CONTACT_MODELS = ("radial", "point")
N_SPRINGS = 361  # springs over the lower half circumference, 0.5 degree (4.4 mm at R = 0.5 m)
ROW_BLOCK = 128  # wheel positions per block of (positions, springs) arrays: they stay in cache
PROFILE_CACHE_SIZE = 32  # effective profiles kept (per process): hump, tyre, contact, grid
RAY_TOL_M = 1e-6  # a ray whose fixed-point residual is below this keeps it (1 um of 26 mm)
RAY_SAMPLES = 16  # points along a ray searched for its first road point (<= R / 15 apart)


@dataclass(frozen=True)
class RoadBounds:
    """What the ray search needs to know of a road: its highest point (m) and steepest
    slope (-)."""

    z_max: float
    max_slope: float


@dataclass(frozen=True)
class EffectiveProfile:
    """The effective road profile of one tyre on one hump, tabulated on a uniform grid.

    ``x_m`` wheel-centre positions (m), ``w_m`` effective height (m), ``dw_dx`` its slope (-).
    ``searched_rays``: how many ray-road intersections, over the whole computation, the
    fixed-point steps alone did not give (:func:`_ray_lengths`); 0 means the profile is
    bit for bit that of code versions up to 0.4.0, which used the steps alone.
    """

    x_m: np.ndarray
    w_m: np.ndarray
    dw_dx: np.ndarray
    contact: str
    searched_rays: int = 0  # ray-road intersections found by a search (code version 0.5.0)

    def height(self, x_m) -> np.ndarray:
        return np.interp(x_m, self.x_m, self.w_m, left=0.0, right=0.0)

    def slope(self, x_m) -> np.ndarray:
        return np.interp(x_m, self.x_m, self.dw_dx, left=0.0, right=0.0)


def flat_contact_length_m(radius_m: float, deflection_m: float) -> float:
    """Chord of the tyre's contact with a flat road at static deflection d (m)."""
    d = deflection_m
    return 2.0 * math.sqrt(max(2.0 * radius_m * d - d * d, 0.0))


def _spring_angles(max_angle_rad: float = np.pi / 2) -> np.ndarray:
    """Spring angles from the downward vertical, 0.5 degree apart, within +-max_angle."""
    theta = np.linspace(-np.pi / 2, np.pi / 2, N_SPRINGS)
    return theta[np.abs(theta) <= max_angle_rad]


def _ray_lengths(x_c, z_c, radius_m: float, road_z, n_iter: int, max_angle_rad: float,
                 road: RoadBounds | None = None):
    """Length s along each spring's ray from the centre (x_c, z_c) to its first road point,
    R if the ray meets none within R: (n, n_springs), and the x of that point.

    ``n_iter`` fixed-point steps s <- (z_c - z(x_c + s sin t)) / cos t from s = R, which
    contract by |z'| tan|t| (exact on a flat road). A ray is then searched along
    (:func:`_first_road_points`) where that is not enough. With ``road`` (bounds of the
    road's height and slope): where the road may be steeper than half the ray's own
    steepness (the ray may cross it more than once, the steps may diverge), and where the
    last step moved by more than :data:`RAY_TOL_M` (elsewhere the steps contract by at most
    1/2, so the error is at most the last step). Without: where the residual is above
    :data:`RAY_TOL_M`, or the ray ends at R below the road. A ray whose steps converged
    keeps their value, bit for bit. Returns (s, x of the road point, rays searched)."""
    theta = _spring_angles(max_angle_rad)
    st, ct = np.sin(theta), np.cos(theta)
    xc = np.atleast_1d(np.asarray(x_c, float))[:, None]
    zc = np.atleast_1d(np.asarray(z_c, float))[:, None]
    R = radius_m
    s = np.full((xc.shape[0], theta.size), R)
    ct_safe = np.maximum(ct, 1e-9)
    s_prev = s
    for _ in range(n_iter):
        s_prev = s
        s_new = (zc - road_z(xc + s * st)) / ct_safe
        s = np.minimum(s_new, R)  # beyond R the spring does not touch: exact stop
    if road is None:  # any road: the residual, the height of the ray's point above it
        g = zc - s * ct - road_z(xc + s * st)
        suspect = np.where(s < R, np.abs(g) > RAY_TOL_M, g < 0)
    else:
        # where the road is at most half as steep as the ray, the steps contract by <= 1/2
        # (so the error is at most the last step) and the ray meets the road once
        steep = road.max_slope * np.abs(st) > 0.5 * ct   # per ray angle
        reach = (zc - road.z_max) / ct_safe < R          # the ray gets below the road's top
        suspect = (np.abs(s - s_prev) > RAY_TOL_M) | (steep & reach)
    n_searched = int(np.count_nonzero(suspect))
    if n_searched:
        i, j = np.nonzero(suspect)
        s[i, j] = _first_road_points(xc[i, 0], zc[i, 0], st[j], ct[j], R, road_z,
                                     None if road is None else road.z_max)
    return s, xc + s * st, n_searched


def _first_road_points(xc, zc, st, ct, R: float, road_z, z_max: float | None,
                       n_samples: int = RAY_SAMPLES) -> np.ndarray:
    """For rays (xc, zc, sin t, cos t), each of shape (m,): the smallest s in [0, R] at
    which the ray's point is at or below the road (R if none): g(s) = zc - s cos t -
    z(xc + s sin t) sampled at ``n_samples`` points from where the ray passes the road's top
    (``z_max``) to R, then solved in the first interval where g changes sign (Illinois), to
    1e-13 m."""
    # from where the ray is 1 pm below the road's top: a ray that meets a flat top there is
    # already below it at the first sample (its root within 1e-12 m of it), not just above
    # it by a rounding error with the top's far end before the next sample
    s0 = np.zeros_like(xc) if z_max is None else np.clip(
        (zc - (z_max - 1e-12)) / np.maximum(ct, 1e-9), 0.0, R)
    frac = np.linspace(0.0, 1.0, n_samples)
    ss = s0[:, None] + (R - s0)[:, None] * frac                      # (m, n_samples)
    below = (zc[:, None] - ss * ct[:, None] - road_z(xc[:, None] + ss * st[:, None])) <= 0
    touch = below.any(axis=1)
    k = np.argmax(below, axis=1)
    rows = np.arange(xc.size)
    hi = np.where(touch, ss[rows, k], R)
    lo = np.where(touch & (k > 0), ss[rows, np.maximum(k - 1, 0)], np.where(touch, s0, R))
    # Illinois (regula falsi that halves the weight of an end kept twice): g(lo) > 0 >= g(hi)
    def g(s, m):
        return zc[m] - s * ct[m] - road_z(xc[m] + s * st[m])

    m = np.flatnonzero(touch & (k > 0))
    a, b = lo[m], hi[m]
    ga, gb = g(a, m), g(b, m)
    side = np.zeros(m.size, dtype=np.int8)
    for _ in range(60):
        if m.size == 0:
            break
        c = np.clip(b - gb * (b - a) / (gb - ga), a, b)   # ga > 0 >= gb: gb - ga < 0
        gc = g(c, m)
        left = gc > 0          # the root is in [c, b]
        a, ga = np.where(left, c, a), np.where(left, gc, ga)
        b, gb = np.where(left, b, c), np.where(left, gb, gc)
        gb = np.where(left & (side == 1), 0.5 * gb, gb)
        ga = np.where(~left & (side == -1), 0.5 * ga, ga)
        side = np.where(left, 1, -1).astype(np.int8)
        done = (b - a <= 1e-13) | (np.abs(gc) <= 1e-15)
        lo[m], hi[m] = a, np.where(np.abs(gc) <= 1e-15, c, b)
        keep = ~done
        m, a, b, ga, gb, side = m[keep], a[keep], b[keep], ga[keep], gb[keep], side[keep]
    return np.where(touch, hi, R)


def radial_deflections(
    x_c, z_c, radius_m: float, road_z, n_iter: int = 4, max_angle_rad: float = np.pi / 2
) -> np.ndarray:
    """Radial compression (m) of every spring of a tyre centred at (x_c, z_c).

    ``x_c``, ``z_c`` may be arrays of shape (n,); returns (n, n_springs). ``road_z(x)`` is
    the road height; springs beyond ``max_angle_rad`` are left out (they cannot touch).
    The intersection of each spring's ray with the road is found by fixed-point iteration
    s = (z_c - z_road(x_c + s sin t)) / cos t from s = R, exact for a flat road and
    converging for road slopes well below the ray's steepness.
    """
    s, _, _ = _ray_lengths(x_c, z_c, radius_m, road_z, n_iter, max_angle_rad)
    return np.maximum(radius_m - s, 0.0)


def _vertical_force_shape(defl: np.ndarray, max_angle_rad: float = np.pi / 2) -> np.ndarray:
    """Sum over springs of deflection x cos(theta) x d_theta: force per unit spring density."""
    theta = _spring_angles(max_angle_rad)
    return (defl * np.cos(theta)).sum(axis=-1) * (theta[1] - theta[0])


def _force_residual_and_slope(x_c: np.ndarray, z_c: np.ndarray, radius_m: float, hump: Hump,
                              max_angle_rad: float, target: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray, int]:
    """Radial-spring force shape minus ``target``, and its derivative in the centre height,
    at centres (x_c, z_c): (n,), (n,). Raising the centre by dz shortens a contacting
    spring by dz / (cos t + s_road sin t), with s_road the road slope where its ray meets
    the road. Computed in blocks of :data:`ROW_BLOCK` centres, row by row the same
    operations as on the whole array (so the same numbers), but in cache."""
    theta = _spring_angles(max_angle_rad)
    dtheta = theta[1] - theta[0]
    road = road_bounds(hump)
    resid, slope = np.empty(x_c.size), np.empty(x_c.size)
    searched = 0
    for i in range(0, x_c.size, ROW_BLOCK):
        b = slice(i, i + ROW_BLOCK)
        s, x_hit, n = _ray_lengths(x_c[b], z_c[b], radius_m, hump.z, 4, max_angle_rad, road)
        searched += n
        defl = np.maximum(radius_m - s, 0.0)
        resid[b] = _vertical_force_shape(defl, max_angle_rad) - target
        ds_dz = 1.0 / np.maximum(np.cos(theta) + hump.slope(x_hit) * np.sin(theta), 1e-3)
        slope[b] = -np.maximum(((defl > 0) * np.cos(theta) * ds_dz).sum(axis=-1) * dtheta,
                               1e-6)
    return resid, slope, searched


@functools.lru_cache(maxsize=PROFILE_CACHE_SIZE)
def road_bounds(hump: Hump) -> RoadBounds:
    """The road's highest point and steepest slope: the hump on a 0.1 mm grid over its
    extent (and its table's nodes), the slope's kinks included, and the flat road (z = 0)
    around it, with the steps at a table's ends that do not come back to 0 (a kerb's).
    Only an upper bound of the slope matters (it flags rays for the search)."""
    x0, x1 = hump.extent_m
    x = np.linspace(x0, x1, max(int((x1 - x0) / 1e-4), 2) + 1)
    if len(hump.x_table_m):
        x = np.union1d(x, hump.x_table_m)
    x = np.concatenate([[x0 - 1e-4], x, [x1 + 1e-4]])   # the flat road on either side
    z = hump.z(x)
    slope = max(float(np.max(np.abs(hump.slope(x)))), float(hump.max_slope),
                float(np.max(np.abs(np.diff(z) / np.diff(x)))))
    return RoadBounds(max(float(np.max(z)), 0.0), slope)


def _read_only(profile: EffectiveProfile) -> EffectiveProfile:
    for a in (profile.x_m, profile.w_m, profile.dw_dx):
        a.flags.writeable = False
    return profile


@functools.lru_cache(maxsize=PROFILE_CACHE_SIZE)
def effective_profile(
    hump: Hump,
    radius_m: float,
    static_deflection_m: float,
    contact: str = "radial",
    dx_m: float = 0.005,
) -> EffectiveProfile:
    """Effective road profile w(x_c) (m) seen by a tyre of radius R and static deflection d0.

    For ``contact="radial"`` the wheel centre height is found, at every x_c of a uniform
    grid of spacing ``dx_m``, such that the radial-spring force equals the static load;
    for ``"point"`` w is the road height under the wheel centre.

    Cached (module docstring): the same arguments give the same, read-only, profile.
    """
    check_choice("contact", contact, CONTACT_MODELS)
    R = check_range("tyre radius", radius_m, 0.1, 2.0, "m")
    d0 = check_range("static tyre deflection", static_deflection_m, 0.0, 0.2 * R, "m", lo_open=True)
    x0, x1 = hump.extent_m
    half_contact = flat_contact_length_m(R, d0) / 2
    if contact == "radial" and (x1 - x0) < 2 * half_contact:
        raise InputError(
            f"hump length = {x1 - x0:g} m is shorter than the tyre contact length"
            f" {2 * half_contact:.3g} m; allowed range: longer than the contact length"
            " (or use point contact, which ignores the tyre's envelope)"
        )
    # A spring can touch only if the road rises into its arc: R (1 - cos t) <= d0 + relief.
    relief = float(np.ptp(hump.z(np.linspace(x0, x1, 2001))))
    theta_max = math.acos(max((R - d0 - relief) / R, 0.0)) + math.radians(1.0)
    margin = R * math.sin(min(theta_max, math.pi / 2)) + dx_m if contact == "radial" else dx_m
    x = np.arange(x0 - margin, x1 + margin + dx_m / 2, dx_m)
    if contact == "point":  # cheap: a 1 mm grid keeps kinks sharp
        x = np.arange(x0 - dx_m, x1 + dx_m, min(dx_m, 0.001))
        w = hump.z(x)
        return _read_only(EffectiveProfile(x, w, np.gradient(w, x), contact))

    flat = radial_deflections([0.0], [R - d0], R, lambda xx: 0 * xx, max_angle_rad=theta_max)
    target = _vertical_force_shape(flat, theta_max)
    # Safeguarded Newton on the centre height z_c, vectorised over all x_c.
    z_top = float(np.max(hump.z(x)))
    lo = np.full(x.shape, R - d0 + min(0.0, float(np.min(hump.z(x)))) - 1e-6)  # force >= target
    hi = np.full(x.shape, R + z_top + 1e-6)  # no spring touches: force 0
    z = R - d0 + hump.z(x)  # point-contact guess
    active = np.arange(x.size)  # points still iterating
    searched = 0
    for _ in range(40):
        xa, za = x[active], z[active]
        resid, slope, n = _force_residual_and_slope(xa, za, R, hump, theta_max, target)
        searched += n
        above = resid > 0
        lo[active] = np.where(above, za, lo[active])
        hi[active] = np.where(above, hi[active], za)
        z_new = za - resid / slope
        bad = (z_new < lo[active]) | (z_new > hi[active])
        z_new = np.where(bad, 0.5 * (lo[active] + hi[active]), z_new)
        z[active] = z_new
        active = active[np.abs(z_new - za) >= 1e-11]
        if active.size == 0:
            break
    w = z - (R - d0)
    w[np.abs(w) < 1e-12] = 0.0
    return _read_only(EffectiveProfile(x, w, np.gradient(w, x), contact, searched))
