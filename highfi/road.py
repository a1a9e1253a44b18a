"""Road profiles: the obstacle a vehicle crosses (seed Fig. 4, DESIGN.md 3.3).

A hump of height h and base length L is centred at x = 0 on an otherwise flat road:

- ``flat-top`` (trapezoidal): linear ramps and a plateau; defaults h = 54 mm, L = 1.7 m,
  plateau 1.3 m (0.2 m ramps). Changing L scales ramps and plateau in proportion.
- ``half-sine``: z = h sin^2(pi (x + L/2) / L), zero slope at both edges (the seed's
  "initial slope of the sine-shaped profile is zero"); defaults 100 mm, 3.6 m.
- ``watts``: circular arc of chord L and height h, radius R = (L^2/4 + h^2) / (2 h);
  edge slope about 4 h / L; defaults 100 mm, 3.6 m.
- ``tabulated``: a user profile (x, z), linearly interpolated, zero outside it.

All lengths in metres. ``Hump.z(x)`` and ``Hump.slope(x)`` are vectorised.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from highfi.errors import InputError, check_choice, check_range

SHAPES = ("flat-top", "half-sine", "watts", "tabulated")

# Defaults of the seed (Fig. 4): (height_m, length_m)
DEFAULTS = {"flat-top": (0.054, 1.7), "half-sine": (0.100, 3.6), "watts": (0.100, 3.6)}
FLAT_TOP_PLATEAU_FRACTION = 1.3 / 1.7  # plateau / base length of the seed's plateau

# Physical limits accepted by the library (the surrogate's domain is narrower).
HEIGHT_RANGE_M = (0.001, 0.5)
LENGTH_RANGE_M = (0.2, 30.0)


@dataclass(frozen=True)
class Hump:
    """A road obstacle centred at x = 0.

    Parameters
    ----------
    shape : one of ``SHAPES``
    height_m : hump height h (m)
    length_m : base length L (m)
    plateau_m : flat-top only, plateau length (m); default ``L * 1.3 / 1.7``
    x_table_m, z_table_m : tabulated only, profile points (m), x strictly increasing
    """

    shape: str
    height_m: float
    length_m: float
    plateau_m: float | None = None
    x_table_m: tuple[float, ...] = field(default=(), repr=False)
    z_table_m: tuple[float, ...] = field(default=(), repr=False)

    def __post_init__(self) -> None:
        check_choice("shape", self.shape, SHAPES)
        if self.shape == "tabulated":
            _check_table(np.asarray(self.x_table_m), np.asarray(self.z_table_m))
            return
        h = check_range("height", self.height_m, *HEIGHT_RANGE_M, "m")
        L = check_range("length", self.length_m, *LENGTH_RANGE_M, "m")
        if self.shape == "flat-top":
            p = self.plateau
            check_range("plateau", p, 0.0, L, "m", hi_open=True)
        if self.shape == "watts" and h >= L / 2:
            raise InputError(
                f"height = {h:g} m is too large for a circular (Watts) hump of length {L:g} m;"
                f" allowed range (0, {L / 2:g}) m (the arc cannot exceed a half circle)"
            )

    # -- constructors -------------------------------------------------------------------
    @classmethod
    def default(cls, shape: str) -> Hump:
        """The seed's default hump of that shape."""
        check_choice("shape", shape, tuple(DEFAULTS))
        h, L = DEFAULTS[shape]
        return cls(shape, h, L)

    @classmethod
    def from_table(cls, x_m, z_m) -> Hump:
        """A tabulated profile; height and length are derived from the table."""
        x = np.asarray(x_m, dtype=float)
        z = np.asarray(z_m, dtype=float)
        _check_table(x, z)
        return cls(
            "tabulated",
            float(z.max()),
            float(x[-1] - x[0]),
            x_table_m=tuple(x.tolist()),
            z_table_m=tuple(z.tolist()),
        )

    # -- geometry -----------------------------------------------------------------------
    @property
    def plateau(self) -> float:
        """Plateau length of a flat-top hump (m)."""
        if self.plateau_m is not None:
            return float(self.plateau_m)
        return FLAT_TOP_PLATEAU_FRACTION * self.length_m

    @property
    def extent_m(self) -> tuple[float, float]:
        """(x_start, x_end) of the part of the road that is not flat."""
        if self.shape == "tabulated":
            return self.x_table_m[0], self.x_table_m[-1]
        return -self.length_m / 2, self.length_m / 2

    @property
    def watts_radius_m(self) -> float:
        h, L = self.height_m, self.length_m
        return (L * L / 4 + h * h) / (2 * h)

    def z(self, x_m) -> np.ndarray:
        """Road height (m) at positions ``x_m`` (m)."""
        x = np.asarray(x_m, dtype=float)
        h, L = self.height_m, self.length_m
        if self.shape == "tabulated":
            return np.interp(x, self.x_table_m, self.z_table_m, left=0.0, right=0.0)
        inside = np.abs(x) <= L / 2
        if self.shape == "flat-top":
            ramp = (L - self.plateau) / 2
            return h * np.clip((L / 2 - np.abs(x)) / ramp, 0.0, 1.0)
        if self.shape == "half-sine":
            return np.where(inside, h * np.sin(np.pi * (x + L / 2) / L) ** 2, 0.0)
        R = self.watts_radius_m
        xi = np.where(inside, x, 0.0)
        return np.where(inside, np.sqrt(R * R - xi * xi) - (R - h), 0.0)

    def slope(self, x_m) -> np.ndarray:
        """Road slope dz/dx (-) at ``x_m``; one-sided values are not defined at kinks."""
        x = np.asarray(x_m, dtype=float)
        h, L = self.height_m, self.length_m
        if self.shape == "tabulated":
            xt = np.asarray(self.x_table_m)
            s = np.diff(np.asarray(self.z_table_m)) / np.diff(xt)
            i = np.searchsorted(xt, x, side="right") - 1
            ok = (i >= 0) & (i < len(s))
            return np.where(ok, s[np.clip(i, 0, len(s) - 1)], 0.0)
        inside = np.abs(x) < L / 2
        if self.shape == "flat-top":
            ramp = (L - self.plateau) / 2
            on_ramp = inside & (np.abs(x) > self.plateau / 2)
            return np.where(on_ramp, -np.sign(x) * h / ramp, 0.0)
        if self.shape == "half-sine":
            return np.where(inside, (np.pi * h / L) * np.sin(2 * np.pi * (x + L / 2) / L), 0.0)
        R = self.watts_radius_m
        xi = np.where(inside, x, 0.0)
        return np.where(inside, -xi / np.sqrt(R * R - xi * xi), 0.0)

    @property
    def max_slope(self) -> float:
        """Largest |dz/dx| of the profile (-)."""
        h, L = self.height_m, self.length_m
        if self.shape == "flat-top":
            return h / ((L - self.plateau) / 2)
        if self.shape == "half-sine":
            return math.pi * h / L
        if self.shape == "watts":
            return (L / 2) / (self.watts_radius_m - h)
        return float(np.max(np.abs(np.diff(self.z_table_m) / np.diff(self.x_table_m))))


def check_watts_height_mm(name: str, shape: str, height_mm: float, length_m: float) -> None:
    """At the edges (mm): a Watts arc must be lower than half its chord."""
    if shape == "watts" and height_mm >= 500.0 * length_m:
        raise InputError(f"{name} = {height_mm:g} mm is too large for a circular (Watts) hump "
                         f"of length {length_m:g} m; allowed range (0, {500.0 * length_m:g}) mm "
                         "(the arc cannot exceed a half circle)")


def _check_table(x: np.ndarray, z: np.ndarray) -> None:
    if x.ndim != 1 or z.ndim != 1 or len(x) != len(z):
        raise InputError(
            f"profile table: x and z must be 1-D and of equal length; got shapes"
            f" {x.shape} and {z.shape}"
        )
    if len(x) < 3:
        raise InputError(f"profile table: {len(x)} points given; at least 3 are needed")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
        raise InputError("profile table: x_m and z_m must be finite numbers (found NaN or inf)")
    if np.any(np.diff(x) <= 0):
        i = int(np.argmax(np.diff(x) <= 0))
        raise InputError(
            f"profile table: x_m must be strictly increasing; x[{i + 1}] = {x[i + 1]:g} m"
            f" follows x[{i}] = {x[i]:g} m"
        )
    lo, hi = HEIGHT_RANGE_M
    if z.min() < -hi or z.max() > hi:
        raise InputError(
            f"profile table: z_m spans [{z.min():g}, {z.max():g}] m; allowed range"
            f" [{-hi:g}, {hi:g}] m"
        )
    span = x[-1] - x[0]
    check_range("profile table length (x_m[-1] - x_m[0])", span, *LENGTH_RANGE_M, "m")


def load_profile(path: str | Path) -> Hump:
    """Read a tabulated profile from a CSV file with columns ``x_m, z_m`` (header optional)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"profile file {str(path)!r} is a directory; give a CSV file")
    if not path.is_file():
        raise InputError(f"profile file {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"profile file {str(path)!r} is not UTF-8 text (byte "
                         f"0x{exc.object[exc.start]:02x} at position {exc.start}); save it as "
                         "UTF-8 CSV") from None
    xs: list[float] = []
    zs: list[float] = []
    for lineno, row in enumerate(csv.reader(io.StringIO(text, newline="")), start=1):
        cells = [c.strip() for c in row if c.strip()]
        if not cells or cells[0].startswith("#"):
            continue
        if len(cells) != 2:
            raise InputError(
                f"profile file {path.name}, line {lineno}: expected 2 columns (x_m, z_m),"
                f" found {len(cells)}"
            )
        try:
            x, z = float(cells[0]), float(cells[1])
        except ValueError:
            if not xs and lineno == 1:  # header line
                continue
            raise InputError(
                f"profile file {path.name}, line {lineno}: {row!r} is not two numbers"
                " (x_m, z_m in metres)"
            ) from None
        xs.append(x)
        zs.append(z)
    try:
        return Hump.from_table(xs, zs)
    except InputError as exc:
        raise InputError(f"profile file {path.name}: {exc}") from None
