"""A scenario (what crosses what, how fast, on which soil) and the result document.

``Scenario`` holds SI values; ``Scenario.from_dict`` / ``to_dict`` speak the result
document's units (height in mm, speed in km/h), the same keys as the CLI flags:

    {"shape": "flat-top", "height_mm": 54, "length_m": 1.7, "speed_kmh": 30,
     "tyre_factor": 1.0, "vehicle": "volvo-fl6", "soil": "ducarne2017"}

``Result.to_dict`` gives the result document of DESIGN.md section 4 (PPV and KB_F,max in
mm/s, as practitioners quote them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from highfi.errors import InputError, check_choice, check_range
from highfi.road import DEFAULTS, HEIGHT_RANGE_M, LENGTH_RANGE_M, Hump, check_watts_height_mm
from highfi.tyre import CONTACT_MODELS
from highfi.vehicle import PRESETS, SPEED_RANGE_M_S, TYRE_FACTOR_RANGE

DISTANCES_M = tuple(float(d) for d in range(2, 25))  # receivers, m from the road axis
COMPONENTS = ("x", "y", "z")
SCENARIO_KEYS = ("shape", "height_mm", "length_m", "speed_kmh", "tyre_factor", "vehicle",
                 "soil")
OPTIONAL_KEYS = ("contact",)


@dataclass(frozen=True)
class Scenario:
    """One crossing: hump, speed (m/s), tyre stiffness factor (-), vehicle id, soil id,
    tyre contact model. Validated on construction (messages name parameter, value, range,
    unit)."""

    hump: Hump
    speed_m_s: float
    tyre_factor: float = 1.0
    vehicle: str = "volvo-fl6"
    soil: str = "ducarne2017"
    contact: str = "radial"

    def __post_init__(self) -> None:
        if not isinstance(self.hump, Hump):
            raise InputError(f"hump = {self.hump!r} must be a highfi.Hump")
        check_range("speed", self.speed_m_s, *SPEED_RANGE_M_S, "m/s")
        check_range("tyre_factor", self.tyre_factor, *TYRE_FACTOR_RANGE, "(-)")
        check_choice("vehicle", self.vehicle, tuple(PRESETS))
        check_choice("contact", self.contact, CONTACT_MODELS)
        if not isinstance(self.soil, str) or not self.soil:
            raise InputError(f"soil = {self.soil!r} must be a soil id (for example ducarne2017)")

    @property
    def speed_kmh(self) -> float:
        return self.speed_m_s * 3.6

    @classmethod
    def from_dict(cls, doc: dict) -> Scenario:
        """Build from the result document's ``scenario`` part (mm, m, km/h)."""
        if not isinstance(doc, dict):
            raise InputError(f"scenario must be a mapping of {', '.join(SCENARIO_KEYS)}")
        unknown = set(doc) - set(SCENARIO_KEYS) - set(OPTIONAL_KEYS)
        if unknown:
            raise InputError(f"scenario: unknown key(s) {', '.join(sorted(unknown))}; allowed:"
                             f" {', '.join(SCENARIO_KEYS + OPTIONAL_KEYS)}")
        shape = doc.get("shape", "flat-top")
        check_choice("shape", shape, tuple(DEFAULTS))
        h_default, l_default = DEFAULTS[shape]
        h_mm = check_range("height_mm", doc.get("height_mm", h_default * 1e3),
                           HEIGHT_RANGE_M[0] * 1e3, HEIGHT_RANGE_M[1] * 1e3, "mm")
        length = check_range("length_m", doc.get("length_m", l_default), *LENGTH_RANGE_M, "m")
        check_watts_height_mm("height_mm", shape, h_mm, length)
        speed = check_range("speed_kmh", doc.get("speed_kmh", 30.0),
                            SPEED_RANGE_M_S[0] * 3.6, SPEED_RANGE_M_S[1] * 3.6, "km/h")
        tyre = check_range("tyre_factor", doc.get("tyre_factor", 1.0), *TYRE_FACTOR_RANGE, "(-)")
        return cls(Hump(shape, h_mm / 1e3, length), speed / 3.6, tyre,
                   doc.get("vehicle", "volvo-fl6"), doc.get("soil", "ducarne2017"),
                   doc.get("contact", "radial"))

    def to_dict(self) -> dict:
        d = {"shape": self.hump.shape, "height_mm": _round(self.hump.height_m * 1e3),
             "length_m": _round(self.hump.length_m), "speed_kmh": _round(self.speed_kmh),
             "tyre_factor": _round(self.tyre_factor), "vehicle": self.vehicle,
             "soil": self.soil}
        if self.contact != "radial":
            d["contact"] = self.contact
        return d


def _round(x: float) -> float:
    """Undo unit-conversion noise (30 / 3.6 * 3.6 = 29.999999999999996)."""
    return float(f"{x:.12g}")


@dataclass(frozen=True)
class Histories:
    """Velocity time histories at chosen distances: ``velocity_m_s`` (3, n_dist, nt)."""

    t_s: np.ndarray
    distances_m: np.ndarray
    velocity_m_s: np.ndarray


@dataclass(frozen=True)
class Result:
    """Indicators versus distance, SI units (m/s). ``ppv_m_s`` and ``kbf_max_m_s`` map
    "x", "y", "z", "max" to arrays over ``distances_m``."""

    scenario: Scenario
    distances_m: np.ndarray
    ppv_m_s: dict[str, np.ndarray]
    kbf_max_m_s: dict[str, np.ndarray]
    source: str
    in_domain: bool | None = None
    uncertainty: dict[str, np.ndarray] | None = None
    histories: Histories | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """The result document (PPV and KB_F,max in mm/s)."""
        def mm(d: dict[str, np.ndarray]) -> dict[str, list[float]]:
            return {k: [float(f"{1e3 * x:.6g}") for x in d[k]] for k in (*COMPONENTS, "max")}

        doc = {"scenario": self.scenario.to_dict(),
               "distances_m": [float(d) for d in self.distances_m],
               "ppv_mm_s": mm(self.ppv_m_s), "kbf_max_mm_s": mm(self.kbf_max_m_s),
               "source": self.source}
        if self.in_domain is not None:
            doc["in_domain"] = bool(self.in_domain)
        if self.uncertainty is not None:
            doc["uncertainty"] = {k: [float(f"{x:.6g}") for x in v]
                                  for k, v in self.uncertainty.items()}
        return doc


def check_distances(distances_m) -> np.ndarray:
    d = np.atleast_1d(np.asarray(distances_m, dtype=float))
    for x in d:
        check_range("distance", x, DISTANCES_M[0], DISTANCES_M[-1], "m")
        if not math.isclose(x, round(x)):
            raise InputError(f"distance = {x:g} m: receivers are every metre; allowed: integers"
                             f" {DISTANCES_M[0]:g}-{DISTANCES_M[-1]:g} m")
    return d
