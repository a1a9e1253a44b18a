"""Road profiles against their defining formulas (DESIGN.md 3.3, seed Fig. 4)."""

import math

import numpy as np
import pytest

from highfi.errors import InputError
from highfi.road import Hump, load_profile


def test_seed_defaults_and_flat_top_geometry():
    h = Hump.default("flat-top")
    assert (h.height_m, h.length_m) == (0.054, 1.7)
    assert h.plateau == pytest.approx(1.3)
    # Seed Fig. 4: ramps from +-0.85 m to +-0.65 m, plateau in between.
    x = np.array([-0.9, -0.85, -0.75, -0.65, 0.0, 0.65, 0.75, 0.85, 0.9])
    np.testing.assert_allclose(h.z(x), [0, 0, 0.027, 0.054, 0.054, 0.054, 0.027, 0, 0], atol=1e-12)
    np.testing.assert_allclose(h.slope([-0.75, 0.0, 0.75]), [0.27, 0.0, -0.27])
    assert Hump.default("half-sine").height_m == 0.1
    assert Hump.default("watts").length_m == 3.6


def test_flat_top_scales_ramps_with_length():
    h = Hump("flat-top", 0.054, 3.4)
    assert h.plateau == pytest.approx(2.6)
    assert h.max_slope == pytest.approx(0.054 / 0.4)


def test_half_sine_is_sin_squared_with_zero_edge_slope():
    h = Hump.default("half-sine")
    L = 3.6
    x = np.linspace(-L / 2, L / 2, 11)
    np.testing.assert_allclose(h.z(x), 0.1 * np.sin(np.pi * (x + L / 2) / L) ** 2, atol=1e-15)
    assert h.slope(-L / 2 + 1e-9) == pytest.approx(0.0, abs=1e-8)
    assert h.z(0.0) == pytest.approx(0.1)
    # slope: see test_slope_is_the_derivative_of_the_height


def test_watts_is_a_circular_arc():
    h = Hump.default("watts")
    R = (3.6**2 / 4 + 0.1**2) / 0.2
    assert h.watts_radius_m == pytest.approx(R)
    x = np.linspace(-1.8, 1.8, 9)
    # every point lies on the circle centred at (0, h - R)
    np.testing.assert_allclose(np.hypot(x, h.z(x) - (0.1 - R)), R, rtol=1e-12)
    assert h.z(1.8) == pytest.approx(0.0, abs=1e-12)
    # edge slope about 4 h / L (DESIGN.md 3.3)
    assert h.max_slope == pytest.approx(4 * 0.1 / 3.6, rel=0.02)


@pytest.mark.parametrize("hump", [
    Hump.default("flat-top"), Hump("flat-top", 0.08, 2.5, plateau_m=0.9),
    Hump.default("half-sine"), Hump("half-sine", 0.03, 1.1),
    Hump.default("watts"), Hump("watts", 0.2, 0.9),  # a deep arc: edge slope 1.1
    Hump.from_table([-1.0, -0.3, 0.2, 0.25, 1.4], [0.0, 0.04, 0.05, 0.01, 0.0]),
], ids=lambda h: f"{h.shape}-{h.height_m:g}-{h.length_m:g}")
def test_slope_is_the_derivative_of_the_height(hump):
    """Hump.slope against a fourth-order central difference of Hump.z, before, on and after
    the hump, for every shape, away from the kinks (edges, ramp ends, table nodes) where the
    slope is one-sided. Step e = 0.1 mm: truncation e^4 |z^(5)| / 30 (about 1e-12 here) and
    rounding 1.5 eps M / e, M the largest number in z's arithmetic (the Watts radius, 16 m:
    5e-11), both well below the tolerance 1e-9, against largest slopes of 0.09-1.1."""
    x0, x1 = hump.extent_m
    x = np.linspace(x0 - 0.2, x1 + 0.2, 401) + 1.234e-4  # off the round numbers of the kinks
    kinks = {"flat-top": [x0, -hump.plateau / 2, hump.plateau / 2, x1],
             "tabulated": list(hump.x_table_m)}.get(hump.shape, [x0, x1])
    x = x[np.min(np.abs(x[:, None] - np.array(kinks)), axis=1) > 3e-4]
    e = 1e-4
    fd = (hump.z(x - 2 * e) - 8 * hump.z(x - e) + 8 * hump.z(x + e) - hump.z(x + 2 * e)) / (12 * e)
    assert np.max(np.abs(fd)) > 0.5 * hump.max_slope  # the grid sees the steep parts
    np.testing.assert_allclose(hump.slope(x), fd, rtol=0, atol=1e-9)


def test_profiles_are_zero_outside_and_continuous():
    for shape in ("flat-top", "half-sine", "watts"):
        h = Hump.default(shape)
        x = np.linspace(-3, 3, 60001)
        z = h.z(x)
        assert np.all(z[np.abs(x) > h.length_m / 2] == 0)
        assert np.max(np.abs(np.diff(z))) < 1e-4  # no jumps on a 0.1 mm grid


def test_tabulated_profile(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("x_m,z_m\n-1,0\n0,0.05\n1,0\n")
    h = load_profile(f)
    assert h.shape == "tabulated"
    assert h.height_m == 0.05 and h.length_m == 2
    np.testing.assert_allclose(h.z([-2, -0.5, 0, 0.5, 2]), [0, 0.025, 0.05, 0.025, 0])
    np.testing.assert_allclose(h.slope([-0.5, 0.5]), [0.05, -0.05])


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(shape="flat-top", height_m=0.0, length_m=1.7), ["height", "0", "m"]),
        (dict(shape="flat-top", height_m=-0.05, length_m=1.7), ["height", "-0.05"]),
        (dict(shape="flat-top", height_m=math.nan, length_m=1.7), ["height", "nan"]),
        (dict(shape="half-sine", height_m=5.0, length_m=3.6), ["height", "5", "0.5"]),
        (dict(shape="watts", height_m=0.1, length_m=0.0), ["length", "0", "m"]),
        (dict(shape="watts", height_m=0.1, length_m=1e4), ["length", "10000"]),
        (dict(shape="watts", height_m=0.3, length_m=0.5), ["height", "Watts", "0.25"]),
        (dict(shape="bump", height_m=0.1, length_m=3.6), ["shape", "bump", "flat-top"]),
        (dict(shape="flat-top", height_m="high", length_m=1.7), ["height", "high", "number"]),
    ],
)
def test_bad_hump_messages(kwargs, words):
    with pytest.raises(InputError) as err:
        Hump(**kwargs)
    msg = str(err.value)
    for w in words:
        assert w in msg
    if "shape" not in kwargs or kwargs["shape"] != "bump":
        assert "allowed range" in msg


@pytest.mark.parametrize(
    "text, words",
    [
        ("x_m,z_m\n0,0\n1,oops\n2,0\n", ["line 3", "not two numbers"]),
        ("x_m,z_m\n0,0\n1,0.1,7\n2,0\n", ["line 3", "2 columns"]),
        ("x_m,z_m\n0,0\n2,0.1\n1,0\n", ["strictly increasing"]),
        ("x_m,z_m\n0,0\n1,nan\n2,0\n", ["finite"]),
        ("x_m,z_m\n0,0\n", ["at least 3"]),
        ("x_m,z_m\n0,0\n1,3\n2,0\n", ["z_m", "allowed range"]),
    ],
)
def test_bad_profile_files(tmp_path, text, words):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        load_profile(f)
    for w in words:
        assert w in str(err.value)
    assert "bad.csv" in str(err.value)


def test_missing_profile_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_profile(tmp_path / "nope.csv")
