"""Rolling tyre: flat-road equivalence with point contact, enveloping of sharp edges."""

import numpy as np
import pytest
from scipy.optimize import brentq

from highfi.errors import InputError
from highfi.road import Hump
from highfi.tyre import (
    _vertical_force_shape,
    effective_profile,
    flat_contact_length_m,
    radial_deflections,
)

R, D0 = 0.5, 0.026


def test_radial_deflection_on_flat_road_is_exact_geometry():
    # Centre lowered by d: the spring at angle t is compressed by R - (R - d)/cos t.
    d = 0.03
    defl = radial_deflections([0.0], [R - d], R, lambda x: 0 * x)[0]
    theta = np.linspace(-np.pi / 2, np.pi / 2, defl.size)
    exact = np.maximum(R - (R - d) / np.maximum(np.cos(theta), 1e-12), 0)
    np.testing.assert_allclose(defl, exact, atol=1e-12)
    # contact chord 2 sqrt(2 R d - d^2)
    touching = theta[defl > 0]
    chord = 2 * R * np.sin(touching.max())
    assert chord == pytest.approx(flat_contact_length_m(R, d), abs=2 * R * np.radians(0.5))


def test_flat_road_gives_point_contact_stiffness():
    """On a flat road (or the flat part of a hump's plateau) the effective profile is the
    road itself, so the tyre force is k_t (w - z) exactly as for point contact."""
    hump = Hump("flat-top", 0.054, 4.0)  # long plateau
    radial = effective_profile(hump, R, D0, "radial")
    x = np.array([-5.0, -3.0, 0.0, 3.0, 5.0])  # far before, on the plateau, far after
    np.testing.assert_allclose(radial.height(x), hump.z(x), atol=1e-9)


def test_radial_spring_force_is_monotone_in_deflection():
    forces = [_vertical_force_shape(radial_deflections([0.0], [R - d], R, lambda x: 0 * x))[0]
              for d in (0.005, 0.01, 0.02, 0.04)]
    assert np.all(np.diff(forces) > 0)
    # the radial-spring ring stiffens like d^1.5 for small d (analytic integral)
    ratio = forces[3] / forces[1]
    assert ratio == pytest.approx(4**1.5, rel=0.05)


def test_flat_road_force_is_the_radial_spring_integral():
    """The force shape against the closed-form integral of the radial-spring ring, not the
    code's sum. Springs uniformly spread in angle (density k per radian) are compressed by
    R - (R - d)/cos t for |t| < t* (cos t* = (R - d)/R) and push up with cos t, so

        F / k = int_{-t*}^{t*} (R cos t - (R - d)) dt = 2 (R sin t* - (R - d) t*),

    the quantity _vertical_force_shape returns (force per unit spring density, m rad;
    effective_profile only equates shapes, so the density is implicitly F_static / shape(d0)
    and the ring carries the static load at d0 = F_static / k_t). The code sums it over
    rays h = 0.5 deg apart: a trapezoid rule (the integrand is 0 at +-90 deg) of a function
    with a kink at each contact edge, where its slope is a = R sin t*. Off the grid, each
    kink costs -(a h^2 / 2) B2(frac) with B2(u) = u^2 - u + 1/6, |B2| <= 1/6
    (Euler-Maclaurin with offset), plus h^3 terms below R h^3 / 30: the tolerance.
    (Without the cos t projection the force is 0.4 % larger at d = 10 mm and 1.7 % at
    40 mm, 9 and 140 times the tolerance.)"""
    h = np.radians(0.5)
    for d in np.linspace(0.001, 0.04, 40):
        code = _vertical_force_shape(radial_deflections([0.0], [R - d], R, lambda x: 0 * x))[0]
        t_star = np.arccos((R - d) / R)
        exact = 2 * (R * np.sin(t_star) - (R - d) * t_star)
        tol = R * np.sin(t_star) * h**2 / 6 + R * h**3 / 30
        assert abs(code - exact) <= tol, (d, code, exact, tol)


def test_enveloping_smooths_a_step():
    """Over a 40 mm step (a tabulated steep ramp) the point follower jumps over 1 mm while
    the rolling tyre rises over roughly its contact length, without a kink."""
    hump = Hump.from_table([-2, -0.0005, 0.0005, 2, 2.001], [0, 0, 0.04, 0.04, 0])
    point = effective_profile(hump, R, D0, "point")
    radial = effective_profile(hump, R, D0, "radial")
    x = np.linspace(-0.6, 0.6, 1201)
    wp, wr = point.height(x), radial.height(x)

    def rise(w):  # 10-90 % rise distance
        return x[np.argmax(w > 0.036)] - x[np.argmax(w > 0.004)]

    assert rise(wp) < 0.002
    assert 0.1 < rise(wr) < 0.6
    # the enveloped rise starts before the edge: the tyre front touches it first
    assert x[np.argmax(wr > 1e-4)] < -0.1
    # and the slope is bounded (no jump): max slope well below the step's 40
    assert np.max(np.abs(np.gradient(wr, x))) < 1.0
    # both end on the step height
    assert radial.height(1.0) == pytest.approx(0.04, abs=1e-8)


def _ray_force(road_z, x_c, z_c, theta):
    """Radial-spring force shape (force per unit spring density, as in the flat-road test)
    of a tyre centred at (x_c, z_c), from the model's definition: along each ray t from the
    downward vertical, the first road point is the root of g(s) = z_c - s cos t -
    z(x_c + s sin t), found by bisection (g decreases along the ray while |z'| tan|t| < 1);
    the spring is compressed by R - s if s < R and pushes up with cos t; trapezoid rule over
    the rays. Returns (force, integrand)."""
    st, ct = np.sin(theta), np.cos(theta)

    def g(s):
        return z_c - s * ct - road_z(x_c + s * st)

    lo, hi = np.zeros_like(theta), np.full_like(theta, R)
    touch = g(hi) < 0
    for _ in range(50):  # R / 2^50
        mid = 0.5 * (lo + hi)
        below = g(mid) < 0
        lo, hi = np.where(below, lo, mid), np.where(below, mid, hi)
    f = np.where(touch, R - hi, 0.0) * ct
    return np.trapezoid(f, theta), f


@pytest.mark.parametrize("hump", [
    Hump.default("half-sine"),
    # asymmetric: the seed's 0.27 ramp up, a plateau, a 0.1 ramp down
    Hump.from_table([-0.7, -0.5, 0.5, 1.04], [0.0, 0.054, 0.054, 0.0]),
], ids=["half-sine", "ramps"])
def test_effective_profile_is_the_equal_force_centre_height(hump):
    """highfi.tyre's effective profile against a brute-force one: at each wheel position
    the centre height at which the radial-spring force on the road (_ray_force: rays
    0.05 deg apart, exact ray-road intersections) equals the flat-road force at the static
    deflection, by brentq, minus the flat-road centre height R - d0.

    Tolerance, position by position: the code sums the force over rays h = 0.5 deg apart;
    as on the flat road its error is that of the trapezoid rule at the kinks of the
    integrand at the contact edges, at most a h^2 / 12 per edge (a: the integrand's slope
    there, read off the dense reference) plus h^3 terms (allowance R h^3), on the road and
    on the flat-road target; the code's 4 fixed-point steps per ray s <- (z_c - z(x_c + s sin
    t)) / cos t, started at s = R, contract by q = max|z'| tan t, so they leave at most q^4
    of each spring's compression (q^4 F0 in all). Divided by the force's rate dF/dz_c (a
    central difference of the reference) that is the height error allowed, 6.5-16 um here,
    for actual errors below 0.4 of it; the reference's own quadrature (h / 10) adds 1 %."""
    prof = effective_profile(hump, R, D0, "radial")
    h, h_ref = np.radians(0.5), np.radians(0.05)
    x_road = np.linspace(hump.extent_m[0], hump.extent_m[1], 20001)
    z_road = hump.z(x_road)
    relief, max_slope = np.ptp(z_road), np.max(np.abs(np.diff(z_road) / np.diff(x_road)))
    # rays beyond t_reach cannot touch a road no higher than `relief`
    t_reach = np.arccos((R - D0 - relief - 2e-3) / R)
    assert max_slope * np.tan(t_reach) < 0.5  # g monotone along every ray: one root
    theta = np.linspace(-t_reach, t_reach, 2 * int(np.ceil(t_reach / h_ref)) + 1)
    f0, _ = _ray_force(lambda x: 0 * x, 0.0, R - D0, theta)
    t0 = np.arccos((R - D0) / R)
    assert f0 == pytest.approx(2 * (R * np.sin(t0) - (R - D0) * t0), rel=1e-6)
    for i in np.linspace(0, prof.x_m.size - 1, 30).astype(int):  # over the whole grid
        x_c = prof.x_m[i]
        z_c = brentq(lambda z, xc: _ray_force(hump.z, xc, z, theta)[0] - f0,
                     R - D0 - 1e-3, R - D0 + relief + 1e-3, args=(x_c,), xtol=1e-13)
        _, f = _ray_force(hump.z, x_c, z_c, theta)
        on = np.flatnonzero(f > 0)
        assert np.all(f[on[0]:on[-1] + 1] > 0)  # one contact patch: two edges
        a = (f[on[0] + 1] - f[on[0]] + f[on[-1] - 1] - f[on[-1]]) / (theta[1] - theta[0])
        rate = -(_ray_force(hump.z, x_c, z_c + 1e-6, theta)[0]
                 - _ray_force(hump.z, x_c, z_c - 1e-6, theta)[0]) / 2e-6
        q = max_slope * np.tan(np.max(np.abs(theta[on])))
        quadrature = (h**2 + h_ref**2) / 12 * (a + 2 * R * np.sin(t0)) + R * h**3
        tol = (quadrature + q**4 * f0) / rate
        assert abs(prof.w_m[i] - (z_c - (R - D0))) <= tol, (x_c, prof.w_m[i], z_c - R + D0, tol)


def _first_contact_force(road_z, x_c, z_c, theta, n_s=4000):
    """As _ray_force, but each ray's first road point (the smallest s with g(s) <= 0) is
    found by sampling g at n_s points along the ray, then bisecting the first bracket: right
    for roads steeper than the rays (several roots along one ray)."""
    st, ct = np.sin(theta), np.cos(theta)
    s = np.linspace(0.0, R, n_s)[:, None]
    below = (z_c - s * ct - road_z(x_c + s * st)) <= 0
    touch = below.any(axis=0)
    k = np.argmax(below, axis=0)
    hi = np.where(touch, s[k, 0], R)
    lo = np.where(touch, s[np.maximum(k - 1, 0), 0], R)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        b = (z_c - mid * ct - road_z(x_c + mid * st)) <= 0
        lo, hi = np.where(b, lo, mid), np.where(b, mid, hi)
    return np.trapezoid(np.where(touch, R - hi, 0.0) * ct, theta)


@pytest.mark.parametrize("hump", [
    Hump("flat-top", 0.2, 1.0),  # in the surrogate's domain: ramps of slope 1.7
    Hump.from_table([-0.6, -0.3, -0.29, 0.29, 0.3, 0.6],
                    [0.0, 0.0, 0.04, 0.04, 0.0, 0.0]),  # a 40 mm step, ramps of slope 4
], ids=["steep-flat-top", "step"])
def test_effective_profile_on_steep_roads(hump):
    """The effective profile against the equal-force centre height with each ray's first
    road point found by a search along the ray (_first_contact_force), at wheel positions
    over the ramps. 50 um: the quadrature error of the test above is 6.5-16 um. Up to code
    version 0.4.0 the 4 fixed-point steps alone were used; they diverge where the road is
    steeper than the ray (|z'| tan t > 1), and were 25 mm (flat-top) and 0.59 mm (step) off.
    (A vertical face is not tested: there one ray of the 0.5 degree fan switches from the
    face to the road below at once, and the force jumps by up to h cos t dt, 0.1-0.7 mm of
    centre height for a 40 mm step; that is the fan's resolution, not the search's.)"""
    prof = effective_profile(hump, R, D0, "radial")
    theta = np.radians(np.arange(-89.0, 89.0 + 1e-9, 0.05))
    f0 = _first_contact_force(lambda x: 0 * x, 0.0, R - D0, theta)
    relief = float(np.ptp(hump.z(np.linspace(*hump.extent_m, 4001))))
    x0 = hump.extent_m[0]
    for x_c in np.linspace(x0 - 0.2, x0 + 0.5, 15):
        i = int(np.argmin(np.abs(prof.x_m - x_c)))
        z_c = brentq(lambda z, xc: _first_contact_force(hump.z, xc, z, theta) - f0,
                     R - D0 - 1e-3, R - D0 + relief + 1e-3, args=(prof.x_m[i],), xtol=1e-12)
        assert abs(prof.w_m[i] - (z_c - (R - D0))) <= 50e-6, (prof.x_m[i], prof.w_m[i],
                                                              z_c - (R - D0))


def test_gentle_humps_need_no_search_and_steep_ones_do():
    """The search along a ray (code version 0.5.0) runs only where the fixed-point steps
    may not give the first road point; the seed's half-sine and Watts humps need none, so
    their profiles are those of 0.4.0 bit for bit; a steep flat-top needs it."""
    for shape in ("half-sine", "watts"):
        assert effective_profile(Hump.default(shape), R, D0, "radial").searched_rays == 0
    assert effective_profile(Hump("flat-top", 0.2, 1.0), R, D0, "radial").searched_rays > 0


def test_the_ray_search_knows_the_flat_road_around_a_table():
    """The road outside a table is 0: a dip's highest point is the road's 0, not the
    table's -10 mm, and a table that ends at 0.1 m (a kerb) has a vertical step there,
    which flags the rays for the search (review of session 33: without, a ray started its
    search below the road, and the kerb's rays took the flat road past the step)."""
    from highfi.tyre import road_bounds

    dip = road_bounds(Hump.from_table([-1, -.9, .9, 1], [-.01, -.1, -.1, -.01]))
    assert dip.z_max == 0.0 and dip.max_slope >= 0.09 / 0.1
    kerb = road_bounds(Hump.from_table([0, .1, .5, .8], [0, .1, .1, .1]))
    assert kerb.z_max == pytest.approx(0.1) and kerb.max_slope >= 0.1 / 1e-4 * 0.99
    flat_top = road_bounds(Hump("flat-top", 0.2, 1.0))
    assert flat_top.max_slope == pytest.approx(Hump("flat-top", 0.2, 1.0).max_slope, rel=1e-6)


def test_stiffer_tyre_envelops_less():
    hump = Hump.default("flat-top")
    soft = effective_profile(hump, R, D0, "radial")
    stiff = effective_profile(hump, R, D0 / 5, "radial")
    x = np.linspace(-1.2, 0, 1201)

    def slope(p):
        return np.max(np.abs(np.gradient(p.height(x), x)))

    assert slope(stiff) > slope(soft)
    assert slope(soft) < 0.27  # below the ramp's own slope: the envelope smooths it


def test_hump_shorter_than_contact_is_refused():
    with pytest.raises(InputError, match="shorter than the tyre contact length"):
        effective_profile(Hump("half-sine", 0.05, 0.25), R, D0, "radial")
    effective_profile(Hump("half-sine", 0.05, 0.25), R, D0, "point")  # allowed


def test_bad_contact_model():
    with pytest.raises(InputError, match="contact.*radial, point"):
        effective_profile(Hump.default("watts"), R, D0, "spring")


@pytest.mark.parametrize("shape", ["flat-top", "half-sine", "watts"])
def test_blocked_newton_equals_one_block(shape, monkeypatch):
    """The Newton iteration works on blocks of ROW_BLOCK wheel positions (for the cache);
    every operation is row by row, so the profile must be bit for bit that of one block
    holding every position, here with blocks that do not divide the grid (each computed
    afresh: the profile cache is cleared before each)."""
    import highfi.tyre as tyre

    hump = Hump(shape, 0.12, 3.3)
    monkeypatch.setattr(tyre, "ROW_BLOCK", 37)
    effective_profile.cache_clear()
    blocked = effective_profile(hump, 0.5, 0.03)
    monkeypatch.setattr(tyre, "ROW_BLOCK", 10**9)
    effective_profile.cache_clear()
    whole = effective_profile(hump, 0.5, 0.03)
    assert whole is not blocked
    assert blocked.x_m.size > 10 * 37
    assert np.array_equal(blocked.w_m, whole.w_m) and np.array_equal(blocked.dw_dx, whole.dw_dx)


@pytest.mark.parametrize("contact", ["radial", "point"])
def test_a_cached_profile_is_the_one_computed_afresh(contact):
    """effective_profile keeps its last profiles: the same arguments give the same object,
    read-only, with the numbers of a fresh computation; another deflection (another tyre
    factor) or another hump gives another profile."""
    hump = Hump("half-sine", 0.09, 4.1)
    effective_profile.cache_clear()
    first = effective_profile(hump, R, D0, contact)
    again = effective_profile(Hump("half-sine", 0.09, 4.1), R, D0, contact)
    assert again is first
    with pytest.raises(ValueError, match="read-only"):
        first.w_m[0] = 1.0
    effective_profile.cache_clear()
    fresh = effective_profile(hump, R, D0, contact)
    assert fresh is not first
    for a, b in ((first.x_m, fresh.x_m), (first.w_m, fresh.w_m), (first.dw_dx, fresh.dw_dx)):
        assert np.array_equal(a, b)
    stiffer = effective_profile(hump, R, D0 / 2, contact)
    lower = effective_profile(Hump("half-sine", 0.08, 4.1), R, D0, contact)
    if contact == "radial":   # the point contact's profile is the road's, whatever the tyre
        assert not np.array_equal(stiffer.w_m, fresh.w_m)
    assert lower.w_m.max() < fresh.w_m.max()
