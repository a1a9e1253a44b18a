"""Horizontally layered soil and road structure: data, derived wave speeds, TOML files.

A :class:`Soil` is a stack of :class:`Layer` objects from the ground surface down; the last
soil layer has ``thickness_m = math.inf`` (the half-space). Road layers (from the top of
the road down) are embedded in the soil over the road strip ``|y| <= road_width_m / 2``:
the ground surface is flat (``z = 0`` is the top of the road and of the free field) and the
road structure replaces the top ``sum(road thicknesses)`` of the soil under the road. This
is how the ground model (:mod:`highfi.mesh`) uses them.

Preset :data:`DUCARNE2017` is seed Table 2 (soil) and Table 3 (road), from Lombaert &
Degrande (2003), with two documented changes:

* ``nu = 1/2`` (incompressible, water-saturated layers) cannot be used in a displacement
  FE model; it is replaced by ``nu = 0.49``, which gives P-wave speeds of 1.7-3.3 km/s in
  soil layers 4-5 (of the order of the 1.5 km/s of water-saturated soil) while the shear
  and Rayleigh speeds are those of nu = 1/2 to 0.34 % and 0.2 % (E is kept, so
  G = E / (2 (1 + nu)) is 0.7 % higher than E / 3);
* the seed gives no damping for the road layers: they get the stiffness-proportional
  coefficient of soil layer 1, ``beta = 8e-4 s`` (damping ratio ``pi f beta``: 2.5 % at
  10 Hz; asphalt and granular base courses have loss factors of a few percent).

Units: SI (m, Pa, kg/m3, s).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from scipy.optimize import brentq

from highfi.errors import InputError, check_range

__all__ = [
    "Layer",
    "Soil",
    "DUCARNE2017",
    "HOMOGENEOUS_LAMB",
    "load_soil",
    "soil_from_dict",
    "to_toml",
    "dump_soil",
    "rayleigh_speed",
    "SOIL_PRESETS",
]

#: Poisson's ratio used in place of the seed's nu = 1/2 (see module docstring).
NEAR_INCOMPRESSIBLE_NU = 0.49


def rayleigh_speed(c_s: float, c_p: float) -> float:
    """Rayleigh-wave speed of a homogeneous half-space (root of the Rayleigh equation).

    Solves ``(2 - xi^2)^2 - 4 sqrt(1 - xi^2 c_s^2 / c_p^2) sqrt(1 - xi^2) = 0`` for
    ``xi = c_R / c_S`` in (0, 1) and returns ``xi * c_s``.
    """
    k2 = (c_s / c_p) ** 2

    def f(xi: float) -> float:
        x2 = xi * xi
        return (2.0 - x2) ** 2 - 4.0 * math.sqrt(1.0 - x2 * k2) * math.sqrt(1.0 - x2)

    # f(0+) = 0 (trivial root); f < 0 just above 0 and f(1) = 1 > 0: bracket away from 0.
    return c_s * brentq(f, 0.5, 1.0, xtol=1e-14, rtol=1e-14)


@dataclass(frozen=True)
class Layer:
    """One homogeneous isotropic layer (or the half-space when ``thickness_m`` is inf).

    ``damping_beta_s`` is the stiffness-proportional viscous damping coefficient
    (C = beta K; damping ratio beta * omega / 2).
    """

    name: str
    thickness_m: float
    youngs_modulus_pa: float
    poisson_ratio: float
    density_kg_m3: float
    damping_beta_s: float = 0.0

    def __post_init__(self) -> None:
        where = f"layer {self.name!r}"
        if not (isinstance(self.thickness_m, int | float) and self.thickness_m == math.inf):
            check_range(f"{where}: thickness_m", self.thickness_m, 0.0, 1e5, "m", lo_open=True)
        check_range(f"{where}: youngs_modulus_pa", self.youngs_modulus_pa, 0.0, 1e13, "Pa",
                    lo_open=True)
        check_range(f"{where}: poisson_ratio", self.poisson_ratio, -1.0, 0.5, "",
                    lo_open=True, hi_open=True)
        check_range(f"{where}: density_kg_m3", self.density_kg_m3, 0.0, 1e5, "kg/m3",
                    lo_open=True)
        check_range(f"{where}: damping_beta_s", self.damping_beta_s, 0.0, 1.0, "s")
        for f in ("thickness_m", "youngs_modulus_pa", "poisson_ratio", "density_kg_m3",
                  "damping_beta_s"):
            object.__setattr__(self, f, float(getattr(self, f)))

    @property
    def is_half_space(self) -> bool:
        return math.isinf(self.thickness_m)

    @property
    def shear_modulus_pa(self) -> float:
        return self.youngs_modulus_pa / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lame_lambda_pa(self) -> float:
        nu = self.poisson_ratio
        return self.youngs_modulus_pa * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))

    @property
    def p_wave_modulus_pa(self) -> float:
        return self.lame_lambda_pa + 2.0 * self.shear_modulus_pa

    @property
    def c_p_m_s(self) -> float:
        return math.sqrt(self.p_wave_modulus_pa / self.density_kg_m3)

    @property
    def c_s_m_s(self) -> float:
        return math.sqrt(self.shear_modulus_pa / self.density_kg_m3)

    @property
    def c_r_m_s(self) -> float:
        """Rayleigh speed of a half-space made of this material."""
        return rayleigh_speed(self.c_s_m_s, self.c_p_m_s)


@dataclass(frozen=True)
class Soil:
    """Layered soil (top down, last layer a half-space) plus optional road layers."""

    id: str
    name: str
    layers: tuple[Layer, ...]
    road_layers: tuple[Layer, ...] = field(default=())
    road_width_m: float = 6.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "layers", tuple(self.layers))
        object.__setattr__(self, "road_layers", tuple(self.road_layers))
        if not self.id or not isinstance(self.id, str):
            raise InputError(f"soil id = {self.id!r} must be a non-empty string")
        if not self.layers:
            raise InputError(f"soil {self.id!r}: layers = () must hold at least one layer")
        for i, lay in enumerate(self.layers[:-1]):
            if lay.is_half_space:
                raise InputError(
                    f"soil {self.id!r}: layer {i + 1} ({lay.name!r}) thickness_m = inf; only "
                    f"the last layer may be a half-space (allowed: (0, 1e5] m)")
        if not self.layers[-1].is_half_space:
            raise InputError(
                f"soil {self.id!r}: last layer ({self.layers[-1].name!r}) thickness_m = "
                f"{self.layers[-1].thickness_m:g} m; the last layer must be the half-space "
                f"(thickness_m = inf)")
        for i, lay in enumerate(self.road_layers):
            if lay.is_half_space:
                raise InputError(
                    f"soil {self.id!r}: road layer {i + 1} ({lay.name!r}) thickness_m = inf; "
                    f"road layers must be finite (allowed: (0, 1e5] m)")
        check_range(f"soil {self.id!r}: road_width_m", self.road_width_m, 0.0, 1e3, "m",
                    lo_open=True)
        object.__setattr__(self, "road_width_m", float(self.road_width_m))

    @property
    def road_thickness_m(self) -> float:
        return float(sum(lay.thickness_m for lay in self.road_layers))

    @property
    def interface_depths_m(self) -> tuple[float, ...]:
        """Depths (positive down) of the soil layer interfaces below the free surface."""
        d, out = 0.0, []
        for lay in self.layers[:-1]:
            d += lay.thickness_m
            out.append(d)
        return tuple(out)

    @property
    def road_interface_depths_m(self) -> tuple[float, ...]:
        d, out = 0.0, []
        for lay in self.road_layers:
            d += lay.thickness_m
            out.append(d)
        return tuple(out)

    def layer_index_at_depth(self, depth_m: float) -> int:
        """Index into ``layers`` of the soil layer at ``depth_m`` (> 0, free field)."""
        d = 0.0
        for i, lay in enumerate(self.layers):
            d += lay.thickness_m
            if depth_m < d:
                return i
        return len(self.layers) - 1

    @property
    def all_materials(self) -> tuple[Layer, ...]:
        """Soil layers followed by road layers (the material table of the FE model)."""
        return self.layers + self.road_layers

    @property
    def min_shear_speed_m_s(self) -> float:
        return min(lay.c_s_m_s for lay in self.all_materials)

    @property
    def max_p_speed_m_s(self) -> float:
        return max(lay.c_p_m_s for lay in self.all_materials)

    def describe(self) -> str:
        rows = [f"soil {self.id} ({self.name})",
                f"{'layer':<20}{'h [m]':>8}{'E [MPa]':>10}{'nu':>7}{'rho':>7}"
                f"{'beta [s]':>10}{'cS':>8}{'cP':>8}{'cR':>8}"]
        for kind, group in (("", self.layers), ("road: ", self.road_layers)):
            for lay in group:
                rows.append(
                    f"{kind + lay.name:<20}{lay.thickness_m:>8.3g}"
                    f"{lay.youngs_modulus_pa / 1e6:>10.4g}{lay.poisson_ratio:>7.3g}"
                    f"{lay.density_kg_m3:>7.0f}{lay.damping_beta_s:>10.2g}"
                    f"{lay.c_s_m_s:>8.1f}{lay.c_p_m_s:>8.1f}{lay.c_r_m_s:>8.1f}")
        return "\n".join(rows)


def _nu(x: float) -> float:
    return NEAR_INCOMPRESSIBLE_NU if x == 0.5 else x


# Seed Table 2 (soil, from Lombaert & Degrande 2003); nu = 1/2 -> 0.49 (module docstring).
DUCARNE2017 = Soil(
    id="ducarne2017",
    name="Layered soil of Ducarne et al. (2017), Table 2 and road Table 3 "
         "(Lombaert & Degrande 2003); nu = 1/2 replaced by 0.49",
    layers=(
        Layer("soil 1", 0.46, 57e6, 1 / 3, 1900.0, 8e-4),
        Layer("soil 2", 0.67, 133e6, 1 / 3, 1900.0, 6e-4),
        Layer("soil 3", 1.35, 223e6, 1 / 3, 1900.0, 4e-4),
        Layer("soil 4", 5.72, 322e6, _nu(0.5), 2000.0, 4e-4),
        Layer("soil 5 (half-space)", math.inf, 1288e6, _nu(0.5), 2000.0, 4e-4),
    ),
    road_layers=(
        # Table 3; the seed gives no road damping: beta of soil layer 1 (documented choice).
        Layer("asphalt", 0.15, 9150e6, 1 / 3, 2100.0, 8e-4),
        Layer("crushed stone", 0.19, 500e6, _nu(0.5), 2000.0, 8e-4),
        Layer("crushed concrete", 0.25, 200e6, _nu(0.5), 1800.0, 8e-4),
    ),
    road_width_m=6.0,
)

#: Homogeneous half-space with nu = 1/4 and c_S = 100 m/s, for Lamb's-problem checks.
HOMOGENEOUS_LAMB = Soil(
    id="lamb-halfspace",
    name="Homogeneous half-space, nu = 1/4, rho = 2000 kg/m3, c_S = 100 m/s, undamped",
    layers=(Layer("half-space", math.inf, 2000.0 * 100.0**2 * 2.5, 0.25, 2000.0, 0.0),),
)

SOIL_PRESETS: dict[str, Soil] = {s.id: s for s in (DUCARNE2017, HOMOGENEOUS_LAMB)}


# ----------------------------------------------------------------------------- TOML

_REQUIRED = ("youngs_modulus_pa", "poisson_ratio", "density_kg_m3", "damping_beta_s")
_OPTIONAL = ("name", "thickness_m")
_TOP_KEYS = ("id", "name", "layer", "road_layer", "road_width_m")


def _number(where: str, key: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where}: {key} = {value!r} is not a number")
    return float(value)


def _parse_layer(where: str, tab: object, index: int, *, last: bool, kind: str) -> Layer:
    if not isinstance(tab, dict):
        raise InputError(f"{where}: [[{kind}]] {index} is not a table")
    unknown = sorted(set(tab) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise InputError(
            f"{where}: [[{kind}]] {index}: unknown field(s) {', '.join(unknown)}; allowed: "
            f"{', '.join(_OPTIONAL + _REQUIRED)}")
    for key in _REQUIRED:
        if key not in tab:
            raise InputError(f"{where}: [[{kind}]] {index}: missing field {key}")
    lw = f"{where}: [[{kind}]] {index}"
    if "thickness_m" in tab:
        th = tab["thickness_m"]
        if isinstance(th, str) and th.strip().lower() in ("inf", "infinity", "half-space"):
            th = math.inf
        else:
            th = _number(lw, "thickness_m", th)
    else:
        if not last or kind != "layer":
            raise InputError(f"{lw}: missing field thickness_m (only the last soil layer, "
                             "the half-space, may omit it)")
        th = math.inf
    if math.isinf(th) and not (last and kind == "layer"):
        raise InputError(f"{lw}: thickness_m = inf, but only the last soil layer may be the "
                         "half-space; allowed range (0, 1e5] m")
    if last and kind == "layer" and not math.isinf(th):
        raise InputError(f"{lw}: thickness_m = {th:g} m: the last soil layer is the half-space; "
                         "omit thickness_m or set it to \"inf\"")
    name = tab.get("name", f"{kind.replace('_', ' ')} {index}")
    if not isinstance(name, str):
        raise InputError(f"{lw}: name = {name!r} is not a string")
    vals = {k: _number(lw, k, tab[k]) for k in _REQUIRED}
    try:
        return Layer(name=name, thickness_m=th, **vals)
    except InputError as exc:
        raise InputError(f"{lw}: {exc}") from None


def soil_from_dict(doc: dict, where: str = "soil") -> Soil:
    """Build a :class:`Soil` from a parsed TOML document (see :func:`load_soil`)."""
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                         f"{', '.join(_TOP_KEYS)}")
    for key in ("id", "name"):
        if key not in doc:
            raise InputError(f"{where}: missing key {key}")
        if not isinstance(doc[key], str) or not doc[key].strip():
            raise InputError(f"{where}: {key} = {doc[key]!r} must be a non-empty string")
    layers = doc.get("layer")
    if not layers:
        raise InputError(f"{where}: no [[layer]] tables; at least one (the half-space) needed")
    if not isinstance(layers, list):
        raise InputError(f"{where}: layer must be an array of tables ([[layer]])")
    soil_layers = tuple(
        _parse_layer(where, t, i + 1, last=(i == len(layers) - 1), kind="layer")
        for i, t in enumerate(layers))
    road = doc.get("road_layer", [])
    if not isinstance(road, list):
        raise InputError(f"{where}: road_layer must be an array of tables ([[road_layer]])")
    road_layers = tuple(_parse_layer(where, t, i + 1, last=False, kind="road_layer")
                        for i, t in enumerate(road))
    width = _number(where, "road_width_m", doc.get("road_width_m", 6.0))
    try:
        return Soil(id=doc["id"], name=doc["name"], layers=soil_layers,
                    road_layers=road_layers, road_width_m=width)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def load_soil(path: str | Path) -> Soil:
    """Read a soil TOML file; raise :class:`InputError` (a ValueError) on any bad content.

    Format::

        id = "my-site"
        name = "Free text"
        road_width_m = 6.0            # optional
        [[layer]]                     # top layer first
        name = "clay"                 # optional
        thickness_m = 1.2             # omit (or "inf") for the last layer = half-space
        youngs_modulus_pa = 60e6
        poisson_ratio = 0.33
        density_kg_m3 = 1900
        damping_beta_s = 8e-4
        [[road_layer]]                # optional, top down, same fields, finite thickness
    """
    p = Path(path)
    where = f"soil file {str(p)!r}"
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{where}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at "
                         f"position {exc.start}); a soil file is TOML text in UTF-8") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: not valid TOML ({exc})") from None
    return soil_from_dict(doc, where)


def _fmt_float(x: float) -> str:
    if math.isinf(x):
        return '"inf"'
    return repr(float(x))


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_toml(soil: Soil) -> str:
    """TOML text that :func:`load_soil` reads back to an equal :class:`Soil`."""
    lines = [f"id = {_toml_str(soil.id)}", f"name = {_toml_str(soil.name)}",
             f"road_width_m = {_fmt_float(soil.road_width_m)}", ""]
    for kind, group in (("layer", soil.layers), ("road_layer", soil.road_layers)):
        for lay in group:
            lines.append(f"[[{kind}]]")
            lines.append(f"name = {_toml_str(lay.name)}")
            if not lay.is_half_space:
                lines.append(f"thickness_m = {_fmt_float(lay.thickness_m)}")
            for f in fields(Layer):
                if f.name in ("name", "thickness_m"):
                    continue
                lines.append(f"{f.name} = {_fmt_float(getattr(lay, f.name))}")
            lines.append("")
    return "\n".join(lines)


def dump_soil(soil: Soil, path: str | Path) -> None:
    Path(path).write_text(to_toml(soil), encoding="utf-8")
