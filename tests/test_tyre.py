"""Rolling tyre: flat-road equivalence with point contact, enveloping of sharp edges."""

import numpy as np
import pytest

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
