"""What the planning app computes and decides, as plain functions (no streamlit).

* soils on disk: every registered surrogate (``data/models/<id>/``), every stored Green's
  function (``data/green/<id>/green.npz``) and every soil description
  (``data/soils/*.toml``), with what each one lacks and the command that supplies it;
* a Scenario from the widget values (``highfi.Scenario.from_dict``: bad input raises
  ``InputError`` whose message names parameter, value, allowed range and unit);
* the surrogate estimate with its band (the checkpoint's calibrated interval, else +-2
  ensemble spreads) and the reasons, if any, to fall back to
  the full solver (outside the training box, untrained vehicle, ensemble spread above the
  checkpoint's threshold or above the app's own threshold);
* the full-solver estimate (``highfi.pipeline.run``) with velocity histories at every
  receiver of the Green's function;
* DIN 4150-3 / DIN 4150-2 limits and the distance beyond which each one is met;
* tables for the CSV download, and the summary of a list of scenarios (one row each);
* the current scenario at every speed of the surrogate's domain, and the highest speed at
  which each limit is met at the distance of interest (``speed_sweep``, ``speed_limit``).

Everything works on the result document of DESIGN.md section 4 (mm/s), over the
distances the result itself carries (the surrogate's 2-24 m, or the Green's function's).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from highfi.errors import InputError
from highfi.indicators import (
    AREA_CATEGORIES,
    BUILDING_TYPES,
    PERIODS,
    LimitCheck,
    din4150_2_limits,
    din4150_3_guideline_ppv_mm_s,
    dominant_frequency_hz,
    limit_distance,
)
from highfi.road import DEFAULTS
from highfi.scenario import COMPONENTS, SCENARIO_KEYS, Scenario

__all__ = [
    "AREA_CATEGORIES", "BUILDING_TYPES", "PERIODS", "SHAPES", "DEFAULT_INPUTS",
    "DEFAULT_MAX_UNCERTAINTY", "SoilInfo", "Estimate", "LimitCheck", "list_soils",
    "shape_defaults", "build_scenario", "scenario_key", "scenario_label", "short_labels",
    "source_label", "default_soil",
    "surrogate_estimate", "app_answers", "batch_frame", "full_solver_estimate",
    "limit_distance", "band_limit_range",
    "where_short",
    "value_at",
    "assessment", "result_frame", "comparison_frame", "spectrum", "history_frequency_hz",
    "file_stamp", "retrain_command", "missing_green_message",
    "SpeedSweep", "SpeedCheck", "sweep_speeds_kmh", "speed_sweep", "sweep_values",
    "speed_limit", "speed_assessment",
]

SHAPES = ("flat-top", "half-sine", "watts")
COMPONENTS_MAX = (*COMPONENTS, "max")
INDICATORS = {"ppv": ("ppv_mm_s", "PPV"), "kbf_max": ("kbf_max_mm_s", "KB_F,max")}
DEFAULT_INPUTS = {"soil": "ducarne2017", "vehicle": "volvo-fl6", "shape": "flat-top",
                  "height_mm": 54.0, "length_m": 1.7, "speed_kmh": 30.0, "tyre_factor": 1.0}
# The app falls back to the full solver when the ensemble spread (std of ln over the
# members, about a relative uncertainty) of PPV or KB_F,max "max" exceeds this anywhere.
DEFAULT_MAX_UNCERTAINTY = 0.10
BAND_SIGMAS = 2.0  # band of a checkpoint without a calibrated interval: x exp(+-2 spread)
SWEEP_STEP_KMH = 1.0  # the speed sweep's step


# ---------------------------------------------------------------------------- soils

@dataclass(frozen=True)
class SoilInfo:
    """A soil the app knows of, and what exists for it on disk."""

    id: str
    name: str = ""
    model_dir: Path | None = None
    green_file: Path | None = None
    soil_file: Path | None = None

    @property
    def has_model(self) -> bool:
        return self.model_dir is not None

    @property
    def has_green(self) -> bool:
        return self.green_file is not None

    def label(self) -> str:
        what = []
        if not self.has_model:
            what.append("no surrogate")
        if not self.has_green:
            what.append("no Green's functions")
        return self.id + (f" ({', '.join(what)})" if what else "")


def _soil_file_ids(soils_dir: Path) -> dict[str, tuple[Path, str]]:
    out: dict[str, tuple[Path, str]] = {}
    if not soils_dir.is_dir():
        return out
    for p in sorted(soils_dir.glob("*.toml")):
        try:
            doc = tomllib.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue  # not a readable soil file: not offered
        sid = doc.get("id", p.stem)
        if isinstance(sid, str) and sid:
            out.setdefault(sid, (p, str(doc.get("name", ""))))
    return out


def list_soils(root: str | Path) -> list[SoilInfo]:
    """Every soil under the data directory ``root``: registered surrogates first (what the
    planner normally picks), then soils with Green's functions only, then soil files only."""
    root = Path(root)
    models = root / "models"
    model_ids = sorted(p.name for p in models.iterdir()
                       if p.is_dir() and not p.name.startswith(".")) if models.is_dir() else []
    greens = root / "green"
    green_ids = sorted(p.name for p in greens.iterdir()
                       if (p / "green.npz").is_file()) if greens.is_dir() else []
    files = _soil_file_ids(root / "soils")
    ids = list(dict.fromkeys([*model_ids, *green_ids, *files]))
    out = []
    for sid in ids:
        f = files.get(sid)
        out.append(SoilInfo(sid, f[1] if f else "",
                            models / sid if sid in model_ids else None,
                            greens / sid / "green.npz" if sid in green_ids else None,
                            f[0] if f else None))
    order = {True: 0, False: 1}
    return sorted(out, key=lambda s: (order[s.has_model], order[s.has_green]))


def default_soil(soil_ids: list[str]) -> str | None:
    """The soil the page opens on: the seed paper's if it is there, else the first listed."""
    if DEFAULT_INPUTS["soil"] in soil_ids:
        return DEFAULT_INPUTS["soil"]
    return soil_ids[0] if soil_ids else None


def retrain_command(info: SoilInfo, repo_root: Path | None = None) -> str:
    """The command that computes the soil's Green's functions, training set and surrogate."""
    p = info.soil_file
    if p is None:
        return "surrogate retrain --soil site.toml"
    if repo_root is not None:
        try:
            p = p.resolve().relative_to(repo_root.resolve())
        except ValueError:
            pass
    return f"surrogate retrain --soil {p}"


def missing_green_message(info: SoilInfo, repo_root: Path | None = None) -> str:
    where = (f"a soil description exists ({info.soil_file.name})" if info.soil_file
             else "describe its layers in a TOML file (see data/soils/example_site.toml)")
    return (f"Soil **{info.id}** has no Green's functions yet, so the full solver cannot run "
            f"for it (expected `green/{info.id}/green.npz` in the data directory). The Green's "
            "functions are one finite-element run per soil, computed once; the same command "
            "then generates the training set and trains and registers the surrogate. "
            f"For this soil {where}; run (10-30 min on a 2-core machine, longer for very "
            "soft soils):\n\n"
            f"```\n{retrain_command(info, repo_root)}\n```")


def file_stamp(*paths: Path | None) -> tuple:
    """(path, mtime, size) of the files that exist: a cache key that changes when a
    model or a Green's function is replaced."""
    out = []
    for p in paths:
        if p is None:
            continue
        try:
            st = Path(p).stat()
        except OSError:
            continue
        out.append((str(p), st.st_mtime_ns, st.st_size))
    return tuple(out)


# ------------------------------------------------------------------------ scenarios

def shape_defaults(shape: str) -> tuple[float, float]:
    """(height mm, length m) of the seed's hump of that shape."""
    h, length = DEFAULTS[shape]
    return round(h * 1e3, 6), length


def build_scenario(values: dict) -> Scenario:
    """A validated Scenario from the app's inputs (document units); ``InputError`` else."""
    doc = {k: values[k] for k in SCENARIO_KEYS if k in values}
    for k in ("height_mm", "length_m", "speed_kmh", "tyre_factor"):
        if doc.get(k) is None:
            raise InputError(f"{k} is empty; enter a number")
    return Scenario.from_dict(doc)


def scenario_key(scenario: Scenario | dict) -> str:
    d = scenario.to_dict() if isinstance(scenario, Scenario) else scenario
    return json.dumps(d, sort_keys=True)


def scenario_label(d: dict) -> str:
    return (f"{d['shape']} {d['height_mm']:g} mm x {d['length_m']:g} m, "
            f"{d['speed_kmh']:g} km/h, tyre x{d['tyre_factor']:g}, {d['vehicle']}, {d['soil']}")


def short_labels(scenarios: list[dict]) -> list[str]:
    """Labels naming only what differs between the scenarios (all of it for a single one),
    for a comparison legend."""
    if len(scenarios) < 2:
        return [scenario_label(d) for d in scenarios]
    keys = [k for k in SCENARIO_KEYS if len({json.dumps(d.get(k)) for d in scenarios}) > 1]
    if not keys:
        return [scenario_label(d) for d in scenarios]
    parts = {"height_mm": lambda d: f"{d['height_mm']:g} mm",
             "length_m": lambda d: f"{d['length_m']:g} m",
             "speed_kmh": lambda d: f"{d['speed_kmh']:g} km/h",
             "tyre_factor": lambda d: f"tyre x{d['tyre_factor']:g}"}
    return [", ".join(parts[k](d) if k in parts else str(d[k]) for k in keys)
            for d in scenarios]


def source_label(source: str) -> str:
    return {"surrogate": "surrogate (instant estimate)",
            "highfi-green": "full solver (Green's functions)",
            "highfi-direct": "full solver (direct FE)"}.get(source, source)


@dataclass
class Estimate:
    """One answer for one scenario: the result document; surrogate only: the band (ln
    half-width per distance of the "max" curves: value x exp(+-band)), what it is
    (``band_note``) and the ensemble spread (std of ln over the members) it comes from;
    why the surrogate should not be trusted (empty if it can); notes that do not stop it
    (``notes``: a model trained on an older full solver); velocity histories (full
    solver only: ``t_s``, ``distances_m``, ``velocity_mm_s`` (3, n_dist, nt))."""

    doc: dict
    band: dict[str, list[float]] | None = None
    band_note: str = ""
    spread: dict[str, list[float]] | None = None
    reasons: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    histories: dict | None = None
    seconds: float = 0.0
    # surrogate only: whether its accuracy gate was applied and let it answer (None: the
    # model has no gate, or the app's setting switched it off)
    gate_passed: bool | None = None

    @property
    def source(self) -> str:
        return self.doc["source"]

    @property
    def trusted(self) -> bool:
        return not self.reasons


def surrogate_estimate(model, scenario: Scenario,
                       max_uncertainty: float = DEFAULT_MAX_UNCERTAINTY,
                       accuracy_gate: bool = True) -> Estimate:
    """The surrogate's estimate, its band and the reasons to fall back (if any): outside
    its domain, an ensemble spread above ``max_uncertainty``, or (``accuracy_gate``, for
    a model with a gate: ``surrogate gate``) a calibrated interval wider than the gate,
    where the surrogate's answers would miss the accuracy target."""
    from surrogate import domain

    results, pred = model.predict_with_arrays([scenario])
    res = results[0]
    shape = (len(domain.INDICATORS), len(domain.OUT_COMPONENTS), len(domain.DISTANCES))
    j = domain.OUT_COMPONENTS.index("max")
    sp = pred.spread.reshape(shape)[:, j]
    spread = {"ppv_rel": [float(x) for x in sp[0]], "kbf_max_rel": [float(x) for x in sp[1]]}
    if pred.half_width_ln is None:
        half = BAND_SIGMAS * sp
        note = (f"ensemble band, x exp(+-{BAND_SIGMAS:g} spread): not calibrated (this "
                "checkpoint has no calibrated interval; surrogate calibrate adds one)")
    else:
        half = pred.half_width_ln.reshape(shape)[:, j]
        cov = ((model.meta.get("metrics") or {}).get("test") or {}).get("interval")
        note = (f"calibrated {100 * model.interval_level:g} % interval (split conformal, on "
                "the validation split)"
                + (f"; it held the full solver's value in {100 * cov['coverage']:.1f} % of "
                   "the test cases" if cov else ""))
    band = {"ppv_rel": [float(x) for x in half[0]], "kbf_max_rel": [float(x) for x in half[1]]}
    reasons: list[str] = []
    if not res.in_domain:
        reasons = list(model.domain_report(scenario)) or [
            "outside the surrogate's domain of validity"]
    gate = getattr(model, "gate", None) if accuracy_gate else None
    passed = None if gate is None else bool(gate.answered(pred)[0])
    if passed is False and res.in_domain:
        reasons.append(gate_reason(gate, float(gate.score_of(pred)[0]), model.meta))
    worst = max(max(spread["ppv_rel"]), max(spread["kbf_max_rel"]))
    if worst > max_uncertainty:
        reasons.append(f"ensemble uncertainty {100 * worst:.3g} % above the app's threshold "
                       f"{100 * max_uncertainty:.3g} %")
    return Estimate(res.to_dict(), band=band, band_note=note, spread=spread, reasons=reasons,
                    notes=stale_model_notes(model.meta), gate_passed=passed)


def app_answers(model, pred, max_uncertainty: float = DEFAULT_MAX_UNCERTAINTY,
                accuracy_gate: bool = True) -> np.ndarray:
    """(n,) True where the app lets the surrogate answer: the rule of
    :func:`surrogate_estimate` (no reasons to fall back), for a whole list's
    :class:`surrogate.predict.Prediction` at once."""
    from surrogate import domain

    n = pred.value_m_s.shape[0]
    shape = (n, len(domain.INDICATORS), len(domain.OUT_COMPONENTS), len(domain.DISTANCES))
    worst = pred.spread.reshape(shape)[:, :, domain.OUT_COMPONENTS.index("max")].max(axis=(1, 2))
    gate = getattr(model, "gate", None) if accuracy_gate else None
    ok = pred.in_domain if gate is None else model.answered(pred)
    return np.asarray(ok, dtype=bool) & (worst <= max_uncertainty)


def batch_frame(docs: list[dict], building_type: str, frequency_hz: float, area: str,
                period: str, distance_m: float):
    """One row per scenario (pandas DataFrame): its inputs (not the soil: one per list),
    who answered, PPV and KB_F,max ("max" over components, mm/s) at ``distance_m``, and the
    distance beyond which each limit of :func:`assessment` is met."""
    import pandas as pd

    rows = []
    for k, doc in enumerate(docs):
        row = {"scenario": k, **{c: v for c, v in doc["scenario"].items() if c != "soil"},
               "source": "surrogate" if doc["source"] == "surrogate" else "full solver"}
        for key, name in INDICATORS.values():
            v = value_at(doc["distances_m"], doc[key]["max"], distance_m)
            row[f"{name} at {distance_m:g} m (mm/s)"] = None if v is None else float(f"{v:.4g}")
        for r in assessment(doc, building_type, frequency_hz, area, period):
            row[f"{r['limit']} ({r['value_mm_s']:g} mm/s) met beyond"] = where_short(r["check"])
        rows.append(row)
    return pd.DataFrame(rows)


def gate_reason(gate, score: float, meta: dict) -> str:
    """Why the accuracy gate sends a scenario to the full solver, in the app's words."""
    what = ("calibrated interval" if "half-width" in gate.score else "ensemble spread")
    test = ((meta.get("gate") or {}).get("test")) or {}
    served = (f" (on the test split the surrogate answered {100 * test['answered_fraction']:.0f} % "
              f"of the scenarios and the served answers' worst 95th percentile was "
              f"{100 * test['worst_p95']:.1f} %)" if test else "")
    if gate.threshold == -math.inf:
        return ("the accuracy gate of this model answers no scenario from the surrogate: "
                f"none met a median of {100 * gate.median:g} % and a 95th percentile of "
                f"{100 * gate.p95:g} % relative error in every cell on its validation split")
    return (f"the surrogate may miss its accuracy target here: its {what} reaches "
            f"x/{np.exp(score):.3f}, wider than the accuracy gate's "
            f"x/{np.exp(gate.threshold):.3f}, "
            f"set so that answers meet a median of {100 * gate.median:g} % and a 95th "
            f"percentile of {100 * gate.p95:g} % relative error in every cell{served}")


def stale_model_notes(meta: dict) -> list[str]:
    """Why a surrogate's numbers may differ from the full solver of this code: its training
    set was made by another code version whose numbers differ ([] if it was made by this
    one, by one with the same numbers (surrogate.dataset.SAME_RESULTS), by one whose
    numbers changed on steep humps only, which the model leaves to the full solver
    (surrogate.dataset.STEEP_HUMPS_CHANGED), or says nothing)."""
    import highfi
    from surrogate.dataset import STEEP_HUMPS_CHANGED, results_unchanged_since

    made_by = ((meta.get("dataset") or {}).get("code_version"))
    # a version whose numbers changed on steep humps only: the model takes those as
    # outside its domain (the full solver answers them), and agrees elsewhere (to 4e-4)
    if not made_by or results_unchanged_since(made_by) or made_by in STEEP_HUMPS_CHANGED:
        return []
    return [f"This surrogate was trained on full-solver results of code version {made_by}; "
            f"the full solver is now {highfi.__version__}, whose results can differ (see "
            "the README's 'Code versions'). The full solver ('Validate with full solver') "
            "gives this version's numbers; retrain to bring the surrogate up to date."]


def full_solver_estimate(scenario: Scenario, history_distances_m) -> Estimate:
    """``highfi.pipeline.run`` (Green's functions), histories at the given receivers."""
    from highfi.pipeline import run

    res = run(scenario, method="green", histories_at_m=list(history_distances_m))
    h = res.histories
    hist = None
    if h is not None:
        hist = {"t_s": np.asarray(h.t_s), "distances_m": np.asarray(h.distances_m),
                "velocity_mm_s": 1e3 * np.asarray(h.velocity_m_s)}
    return Estimate(res.to_dict(), histories=hist)


# ---------------------------------------------------------------------------- limits

def value_at(distances_m, values, distance_m: float) -> float | None:
    """Log-log interpolation of ``values`` at ``distance_m``; None outside the range."""
    d = np.asarray(distances_m, dtype=float)
    v = np.asarray(values, dtype=float)
    if not (d[0] - 1e-9 <= distance_m <= d[-1] + 1e-9) or np.any(v <= 0):
        return None
    return float(np.exp(np.interp(math.log(distance_m), np.log(d), np.log(v))))


def where_short(chk: LimitCheck) -> str:
    """"3.4 m", "<= 2 m" (met everywhere) or "> 24 m" (not met within the range)."""
    if chk.status == "everywhere":
        return f"<= {chk.range_m[0]:g} m"
    if chk.status == "nowhere":
        return f"> {chk.range_m[1]:g} m"
    return f"{chk.distance_m:.1f} m"


def band_limit_range(distances_m, values, half_width_ln, limit: float
                     ) -> tuple[LimitCheck, LimitCheck]:
    """Where ``limit`` is met for the lower and for the upper edge of a band
    (values x exp(-+half_width_ln)): the range of limit distances the band allows."""
    v = np.asarray(values, dtype=float)
    h = np.asarray(half_width_ln, dtype=float)
    return (limit_distance(distances_m, v * np.exp(-h), limit),
            limit_distance(distances_m, v * np.exp(h), limit))


def _limits(building_type: str, frequency_hz: float, area: str, period: str) -> list[tuple]:
    """(name, for what, indicator, value in mm/s, meaning) of each limit the app checks."""
    g = float(din4150_3_guideline_ppv_mm_s(building_type, frequency_hz))
    lim2 = din4150_2_limits(area, period)
    return [
        ("DIN 4150-3 guideline PPV", f"{building_type} building, {frequency_hz:g} Hz",
         "ppv", g, "short-term vibration: no damage expected below it"),
        ("DIN 4150-2 A_u", f"{area} area, {period}", "kbf_max", lim2["A_u"],
         "KB_F,max below it: requirement met"),
        ("DIN 4150-2 A_o", f"{area} area, {period}", "kbf_max", lim2["A_o"],
         "KB_F,max above it: not met; between A_u and A_o the KB_FTr <= A_r assessment decides"),
    ]


def assessment(doc: dict, building_type: str, frequency_hz: float, area: str,
               period: str, band: dict | None = None) -> list[dict]:
    """The DIN 4150-3 guideline PPV (against PPV "max") and DIN 4150-2 A_u, A_o (against
    KB_F,max "max"), each with the distance beyond which it is met; with a ``band``
    (:class:`Estimate`), also the range of that distance over the band (``"range"``: the
    :class:`LimitCheck` of its lower and upper edge, and in the ``"where"`` text)."""
    d = doc["distances_m"]
    rows = []
    for name, what, ind, value, meaning in _limits(building_type, frequency_hz, area, period):
        key, ind_name = INDICATORS[ind]
        chk = limit_distance(d, doc[key]["max"], value)
        row = {"limit": name, "for": what, "indicator": ind_name, "value_mm_s": value,
               "check": chk, "where": chk.text(), "meaning": meaning}
        half = (band or {}).get(f"{ind}_rel")
        if half is not None:
            lo, hi = band_limit_range(d, doc[key]["max"], half, value)
            row["range"] = (lo, hi)
            if (lo.status, lo.distance_m) != (hi.status, hi.distance_m):
                row["where"] += f" (over the band: {where_short(lo)} to {where_short(hi)})"
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- speed sweep

@dataclass(frozen=True)
class SpeedSweep:
    """One scenario at every speed of ``speeds_kmh`` (ascending): its result documents
    (``docs``: the surrogate's, each replaced by the full solver's once that is computed,
    ``full``), the surrogate's band of each (:class:`Estimate`'s ``band``), where the
    app's rule lets the surrogate answer (``answered``: domain, spread threshold, accuracy
    gate; :func:`app_answers`) and where the scenario is in the surrogate's domain."""

    speeds_kmh: np.ndarray
    docs: list[dict]
    bands: list[dict]
    answered: np.ndarray
    full: np.ndarray
    in_domain: np.ndarray

    def with_full_solver(self, docs: dict[int, dict]) -> SpeedSweep:
        """The sweep with the full solver's documents ``{speed index: document}``."""
        new = list(self.docs)
        full = self.full.copy()
        for k, doc in docs.items():
            new[k], full[k] = doc, True
        return replace(self, docs=new, full=full)

    @property
    def unsure(self) -> np.ndarray:
        """Indices of the speeds the app would send to the full solver and that still
        have the surrogate's numbers."""
        return np.flatnonzero(~self.answered & ~self.full)


def sweep_speeds_kmh(bounds: dict, step_kmh: float = SWEEP_STEP_KMH) -> np.ndarray:
    """The speeds (km/h) of a sweep over a surrogate's speed range ``bounds["speed_m_s"]``:
    whole multiples of ``step_kmh`` inside it, and both ends."""
    lo, hi = (3.6 * float(b) for b in bounds["speed_m_s"])
    inner = np.arange(math.ceil(lo / step_kmh), math.floor(hi / step_kmh) + 1) * step_kmh
    return np.unique(np.round(np.concatenate([[lo], inner, [hi]]), 9))


def speed_sweep(model, scenario: Scenario, speeds_kmh,
                max_uncertainty: float = DEFAULT_MAX_UNCERTAINTY,
                accuracy_gate: bool = True) -> SpeedSweep:
    """``scenario`` at each speed of ``speeds_kmh`` (everything else kept), by the
    surrogate in one batch, with the app's rule for each speed."""
    from surrogate import domain

    speeds = np.asarray(speeds_kmh, dtype=float)
    scenarios = [replace(scenario, speed_m_s=float(v) / 3.6) for v in speeds]
    results, pred = model.predict_with_arrays(scenarios)
    n = len(scenarios)
    shape = (n, len(domain.INDICATORS), len(domain.OUT_COMPONENTS), len(domain.DISTANCES))
    half = pred.half_width_ln if pred.half_width_ln is not None else BAND_SIGMAS * pred.spread
    half = half.reshape(shape)[:, :, domain.OUT_COMPONENTS.index("max")]
    bands = [{"ppv_rel": h[0].tolist(), "kbf_max_rel": h[1].tolist()} for h in half]
    return SpeedSweep(speeds, [r.to_dict() for r in results], bands,
                      app_answers(model, pred, max_uncertainty, accuracy_gate),
                      np.zeros(n, dtype=bool), np.asarray(pred.in_domain, dtype=bool))


def sweep_values(sweep: SpeedSweep, indicator: str, distance_m: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(value, band's lower edge, upper edge), each (n,) mm/s: the "max" component of
    ``indicator`` at ``distance_m`` (log-log interpolated, as :func:`value_at`) at every
    speed; a full-solver document has no band (its edges are its value). NaN where a
    result does not reach ``distance_m``. The results of one set of receivers (all the
    surrogate's) are interpolated together."""
    key = INDICATORS[indicator][0]
    out = np.full((3, len(sweep.docs)), np.nan)
    groups: dict[tuple, list[int]] = {}
    for k, doc in enumerate(sweep.docs):
        groups.setdefault(tuple(doc["distances_m"]), []).append(k)
    for dists, ks in groups.items():
        d = np.asarray(dists, dtype=float)
        if not d[0] - 1e-9 <= distance_m <= d[-1] + 1e-9:
            continue
        ld = np.log(d)
        x = min(max(math.log(distance_m), ld[0]), ld[-1])
        j = min(int(np.searchsorted(ld, x, side="right")) - 1, d.size - 2)
        w = (x - ld[j]) / (ld[j + 1] - ld[j])
        v = np.array([sweep.docs[k][key]["max"] for k in ks], dtype=float)[:, j:j + 2]
        ok = np.all(v > 0, axis=1)
        lv = np.log(np.where(v > 0, v, 1.0))
        val = np.exp(lv[:, 0] + w * (lv[:, 1] - lv[:, 0]))
        # the band's ln half-width, linear in ln r like the values (none for the solver's)
        h = np.array([(0.0, 0.0) if sweep.full[k] else sweep.bands[k][f"{indicator}_rel"]
                      [j:j + 2] for k in ks], dtype=float)
        h = h[:, 0] + w * (h[:, 1] - h[:, 0])
        ks = np.asarray(ks)[ok]
        out[:, ks] = val[ok], (val * np.exp(-h))[ok], (val * np.exp(h))[ok]
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class SpeedCheck:
    """Where a limit is met along a speed sweep at one distance. ``status``: "all" (met at
    every speed of the sweep), "none" (exceeded at the slowest already) or "up_to" (met at
    every speed up to ``speed_kmh``, interpolated log-linearly between the sweep's speeds);
    ``above``: whether it is met again at some faster speed (the indicators do not always
    grow with the speed); ``range_kmh``: the sweep's speeds."""

    status: str
    speed_kmh: float | None
    range_kmh: tuple[float, float]
    above: bool = False

    def text(self) -> str:
        lo, hi = self.range_kmh
        if self.status == "all":
            return f"met at every speed from {lo:g} to {hi:g} km/h"
        if self.status == "none":
            return (f"exceeded already at {lo:g} km/h"
                    + (" (met at some faster speeds)" if self.above else ""))
        return (f"met up to {self.speed_kmh:.1f} km/h"
                + (" (and again at some faster speeds)" if self.above else ""))

    def short(self) -> str:
        lo, hi = self.range_kmh
        if self.status == "all":
            return f">= {hi:g} km/h"
        if self.status == "none":
            return f"< {lo:g} km/h"
        return f"{self.speed_kmh:.1f} km/h"


def speed_limit(speeds_kmh, values, limit: float) -> SpeedCheck:
    """The highest speed up to which ``values`` (mm/s, one per speed of an ascending
    sweep) stay at or below ``limit`` at every speed (NaN values are skipped)."""
    v = np.asarray(values, dtype=float)
    s = np.asarray(speeds_kmh, dtype=float)
    ok = np.isfinite(v)
    s, v = s[ok], v[ok]
    if s.size == 0:
        raise InputError("speed_limit: no value to check (the results do not reach the "
                         "distance)")
    rng = (float(s[0]), float(s[-1]))
    over = np.flatnonzero(v > limit)
    if over.size == 0:
        return SpeedCheck("all", None, rng)
    k = int(over[0])
    if k == 0:
        return SpeedCheck("none", None, rng, above=bool(np.any(v <= limit)))
    a, b = math.log(v[k - 1]), math.log(v[k])
    frac = (math.log(limit) - a) / (b - a)
    return SpeedCheck("up_to", float(s[k - 1] + frac * (s[k] - s[k - 1])), rng,
                      above=bool(np.any(v[k:] <= limit)))


def speed_assessment(sweep: SpeedSweep, distance_m: float, building_type: str,
                     frequency_hz: float, area: str, period: str) -> list[dict]:
    """For each limit of :func:`assessment`: the highest speed at which it is met at
    ``distance_m``, for the sweep's values and for the upper edge of its band."""
    rows, values = [], {ind: sweep_values(sweep, ind, distance_m) for ind in INDICATORS}
    for name, _, ind, value, _ in _limits(building_type, frequency_hz, area, period):
        v, _, hi = values[ind]
        rows.append({"limit": name, "indicator": INDICATORS[ind][1], "value_mm_s": value,
                     "check": speed_limit(sweep.speeds_kmh, v, value),
                     "check_band": speed_limit(sweep.speeds_kmh, hi, value)})
    return rows


# ---------------------------------------------------------------------------- tables

def result_frame(doc: dict, band: dict | None = None, label: str | None = None):
    """One row per distance (pandas DataFrame): PPV and KB_F,max per component (mm/s),
    the band of the "max" curves (ln half-width, ``*_max_band_ln``), source, scenario."""
    import pandas as pd

    cols: dict[str, object] = {"distance_m": doc["distances_m"]}
    for key in ("ppv_mm_s", "kbf_max_mm_s"):
        stem = key.removesuffix("_mm_s")
        for c in COMPONENTS_MAX:
            cols[f"{stem}_{c}_mm_s"] = doc[key][c]
    if band:
        for k, v in band.items():
            cols[f"{k.removesuffix('_rel')}_max_band_ln"] = v
    df = pd.DataFrame(cols)
    df.insert(0, "source", doc["source"])
    for k, v in reversed(list(doc["scenario"].items())):
        df.insert(0, k, v)
    if label is not None:
        df.insert(0, "label", label)
    return df


def comparison_frame(entries: list[dict]):
    """Entries ``{"label", "doc", "band"}`` stacked into one table (pandas DataFrame)."""
    import pandas as pd

    if not entries:
        return pd.DataFrame()
    return pd.concat([result_frame(e["doc"], e.get("band"), e["label"]) for e in entries],
                     ignore_index=True)


# ----------------------------------------------------------------------- histories

def spectrum(t_s, v, f_max_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude spectrum |V(f)| (units of v times s) of records ``v`` (..., nt)."""
    t = np.asarray(t_s, dtype=float)
    dt = float(t[1] - t[0])
    v = np.asarray(v, dtype=float)
    f = np.fft.rfftfreq(v.shape[-1], dt)
    a = np.abs(np.fft.rfft(v, axis=-1)) * dt
    if f_max_hz is not None:
        keep = f <= f_max_hz
        f, a = f[keep], a[..., keep]
    return f, a


def history_frequency_hz(t_s, v_mm_s) -> float:
    """Dominant frequency (Hz) of the component with the largest peak (DIN 4150-3)."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_mm_s, dtype=float)
    i = int(np.argmax(np.abs(v).max(axis=-1)))
    return float(dominant_frequency_hz(v[i], float(t[1] - t[0])))
