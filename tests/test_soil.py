"""Soil data: seed tables, derived speeds, TOML round trip and strict validation."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from highfi.errors import InputError
from highfi.soil import (
    DUCARNE2017,
    HOMOGENEOUS_LAMB,
    Layer,
    Soil,
    dump_soil,
    load_soil,
    rayleigh_speed,
    to_toml,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "soils"

# Seed Table 2: thickness m, E MPa, nu, rho kg/m3, beta s (nu = 1/2 -> 0.49, documented).
SEED_TABLE_2 = [
    (0.46, 57, 1 / 3, 1900, 8e-4),
    (0.67, 133, 1 / 3, 1900, 6e-4),
    (1.35, 223, 1 / 3, 1900, 4e-4),
    (5.72, 322, 0.49, 2000, 4e-4),
    (math.inf, 1288, 0.49, 2000, 4e-4),
]
# Seed Table 3: asphalt, crushed stone, crushed concrete.
SEED_TABLE_3 = [(0.15, 9150, 1 / 3, 2100), (0.19, 500, 0.49, 2000), (0.25, 200, 0.49, 1800)]


def test_preset_equals_seed_tables():
    assert DUCARNE2017.id == "ducarne2017"
    assert len(DUCARNE2017.layers) == 5
    for lay, (h, e, nu, rho, beta) in zip(DUCARNE2017.layers, SEED_TABLE_2, strict=True):
        assert lay.thickness_m == h
        assert lay.youngs_modulus_pa == pytest.approx(e * 1e6, rel=1e-15)
        assert lay.poisson_ratio == pytest.approx(nu, rel=1e-15)
        assert lay.density_kg_m3 == rho
        assert lay.damping_beta_s == beta
    for lay, (h, e, nu, rho) in zip(DUCARNE2017.road_layers, SEED_TABLE_3, strict=True):
        assert (lay.thickness_m, lay.youngs_modulus_pa, lay.density_kg_m3) == (h, e * 1e6, rho)
        assert lay.poisson_ratio == pytest.approx(nu, rel=1e-15)
        assert lay.damping_beta_s == DUCARNE2017.layers[0].damping_beta_s
    assert DUCARNE2017.road_width_m == 6.0
    assert DUCARNE2017.road_thickness_m == pytest.approx(0.59)


def test_derived_speeds():
    top = DUCARNE2017.layers[0]
    g = 57e6 / (2 * (1 + 1 / 3))
    assert top.shear_modulus_pa == pytest.approx(g)
    assert top.c_s_m_s == pytest.approx(math.sqrt(g / 1900))
    assert top.c_s_m_s == pytest.approx(106.1, abs=0.1)
    # nu = 1/3: c_P = 2 c_S exactly
    assert top.c_p_m_s == pytest.approx(2 * top.c_s_m_s, rel=1e-12)
    # nu = 0.49 layer 4: P-wave speed of a water-saturated soil (order 1.5 km/s)
    assert 1400 < DUCARNE2017.layers[3].c_p_m_s < 1800
    assert DUCARNE2017.min_shear_speed_m_s == pytest.approx(top.c_s_m_s)
    # lambda + 2 mu = E (1 - nu) / ((1 + nu)(1 - 2 nu))
    lay = DUCARNE2017.layers[4]
    nu = lay.poisson_ratio
    assert lay.p_wave_modulus_pa == pytest.approx(
        lay.youngs_modulus_pa * (1 - nu) / ((1 + nu) * (1 - 2 * nu)), rel=1e-12)


def test_rayleigh_speed_known_values():
    # nu = 1/4: c_R / c_S = sqrt(2 - 2/sqrt(3)) = 0.919402 (exact root)
    assert HOMOGENEOUS_LAMB.layers[0].c_r_m_s / 100.0 == pytest.approx(
        math.sqrt(2 - 2 / math.sqrt(3)), rel=1e-10)
    # nu -> 1/2: 0.9553
    assert rayleigh_speed(1.0, 1e6) == pytest.approx(0.95531, abs=2e-5)
    # Viktorov's approximation (0.862 + 1.14 nu) / (1 + nu), within 0.5 %
    for nu in (0.2, 1 / 3, 0.45):
        cs, cp = 1.0, math.sqrt((2 - 2 * nu) / (1 - 2 * nu))
        assert rayleigh_speed(cs, cp) == pytest.approx((0.862 + 1.14 * nu) / (1 + nu), rel=5e-3)


def test_shipped_files_load():
    assert load_soil(DATA / "ducarne2017.toml") == DUCARNE2017
    ex = load_soil(DATA / "example_site.toml")
    assert ex.id == "example-site" and ex.layers[-1].is_half_space and len(ex.road_layers) == 2


def test_toml_round_trip(tmp_path):
    for soil in (DUCARNE2017, HOMOGENEOUS_LAMB):
        p = tmp_path / f"{soil.id}.toml"
        dump_soil(soil, p)
        assert load_soil(p) == soil
    assert "[[road_layer]]" in to_toml(DUCARNE2017)


GOOD = """id = "t"
name = "test"
[[layer]]
thickness_m = 1.0
youngs_modulus_pa = 50e6
poisson_ratio = 0.3
density_kg_m3 = 1900
damping_beta_s = 1e-3
[[layer]]
youngs_modulus_pa = 200e6
poisson_ratio = 0.3
density_kg_m3 = 2000
damping_beta_s = 1e-3
"""


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


def test_good_minimal(tmp_path):
    s = load_soil(_write(tmp_path, GOOD))
    assert s.layers[0].thickness_m == 1.0 and math.isinf(s.layers[1].thickness_m)
    s2 = load_soil(_write(tmp_path, GOOD.replace("[[layer]]\nyoungs", '[[layer]]\nthickness_m '
                                                 '= "inf"\nyoungs')))
    assert s2 == s


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("youngs_modulus_pa = 50e6\n", "", ["layer]] 1", "youngs_modulus_pa", "missing"]),
        ("damping_beta_s = 1e-3\n[[layer]]", "damping_beta_s = 1e-3\ncolour = 1\n[[layer]]",
         ["layer]] 1", "colour", "unknown"]),
        ("youngs_modulus_pa = 50e6", "youngs_modulus_pa = -5e6", ["layer]] 1",
         "youngs_modulus_pa", "Pa"]),
        ("youngs_modulus_pa = 50e6", "youngs_modulus_pa = 0", ["layer]] 1",
         "youngs_modulus_pa"]),
        ("poisson_ratio = 0.3\ndensity_kg_m3 = 1900", "poisson_ratio = 0.5\n"
         "density_kg_m3 = 1900", ["layer]] 1", "poisson_ratio", "0.5"]),
        ("poisson_ratio = 0.3\ndensity_kg_m3 = 1900", "poisson_ratio = -1.0\n"
         "density_kg_m3 = 1900", ["layer]] 1", "poisson_ratio"]),
        ("thickness_m = 1.0", "thickness_m = 0.0", ["layer]] 1", "thickness_m"]),
        ("thickness_m = 1.0", "thickness_m = -2.0", ["layer]] 1", "thickness_m"]),
        ("thickness_m = 1.0", 'thickness_m = "inf"', ["layer]] 1", "thickness_m", "inf"]),
        ("youngs_modulus_pa = 50e6", 'youngs_modulus_pa = "soft"', ["layer]] 1",
         "youngs_modulus_pa", "not a number"]),
        ("density_kg_m3 = 2000", "density_kg_m3 = true", ["layer]] 2", "density_kg_m3"]),
        ("damping_beta_s = 1e-3\n[[layer]]", "damping_beta_s = -1e-3\n[[layer]]",
         ["layer]] 1", "damping_beta_s"]),
        ('id = "t"\n', "", ["missing", "id"]),
        ('name = "test"\n', 'name = "test"\nsoil_colour = 3\n', ["unknown", "soil_colour"]),
    ],
)
def test_bad_files_name_the_field(tmp_path, old, new, words):
    assert old in GOOD
    p = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(InputError) as exc:
        load_soil(p)
    msg = str(exc.value)
    assert "bad.toml" in msg
    for w in words:
        assert w in msg, msg


def test_bad_file_cases_structural(tmp_path):
    with pytest.raises(InputError, match="no \\[\\[layer\\]\\]"):
        load_soil(_write(tmp_path, 'id = "t"\nname = "x"\n'))
    with pytest.raises(InputError, match="not valid TOML"):
        load_soil(_write(tmp_path, "id = \n"))
    with pytest.raises(InputError, match="cannot be read"):
        load_soil(tmp_path / "missing.toml")
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(GOOD.replace('name = "', 'name = "Gel\u00e4nde ').encode("cp1252"))
    with pytest.raises(InputError, match="latin1.toml'.*not UTF-8 text \\(byte 0xe4"):
        load_soil(latin1)
    # last layer with a finite thickness: not a half-space
    with pytest.raises(InputError, match="layer\\]\\] 2.*thickness_m"):
        load_soil(_write(tmp_path, GOOD.replace("[[layer]]\nyoungs",
                                                "[[layer]]\nthickness_m = 3.0\nyoungs")))
    # road layer without thickness
    road = '[[road_layer]]\nyoungs_modulus_pa = 1e9\npoisson_ratio = 0.3\n' \
           'density_kg_m3 = 2000\ndamping_beta_s = 0.0\n'
    with pytest.raises(InputError, match="road_layer\\]\\] 1.*thickness_m"):
        load_soil(_write(tmp_path, GOOD + road))
    # InputError is a ValueError (contract of DESIGN section 4)
    assert issubclass(InputError, ValueError)


def test_dataclass_validation():
    with pytest.raises(InputError, match="poisson_ratio"):
        Layer("x", 1.0, 1e6, 0.5, 1000.0, 0.0)
    with pytest.raises(InputError, match="half-space"):
        Soil("x", "x", (Layer("a", 1.0, 1e6, 0.3, 1000.0),))
    with pytest.raises(InputError, match="only the last"):
        Soil("x", "x", (Layer("a", math.inf, 1e6, 0.3, 1000.0),
                        Layer("b", math.inf, 1e6, 0.3, 1000.0)))
    with pytest.raises(InputError, match="at least one"):
        Soil("x", "x", ())
