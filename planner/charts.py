"""Vega-Lite chart specifications for the planning app (``st.vega_lite_chart(spec=...)``).

Plain dictionaries, built directly: an altair chart of the same content costs about
150 ms to build and validate, a dict well under a millisecond, and the app has to redraw
within 300 ms of a widget change. Log scales for the indicators, limits as dashed rules.
"""

from __future__ import annotations

import numpy as np

from planner.core import COMPONENTS_MAX, INDICATORS, spectrum

COMPONENT_COLOURS = {"x": "#1f77b4", "y": "#2ca02c", "z": "#ff7f0e", "max": "#000000"}
LIMIT_COLOURS = ("#d62728", "#9467bd", "#8c564b")
HEIGHT = 420  # the whole chart (streamlit fits it): plot, axes and legend
X_DISTANCE_TITLE = "distance from the road axis (m)"


def _x_distance(distances) -> dict:
    return {"field": "distance_m", "type": "quantitative", "title": X_DISTANCE_TITLE,
            "scale": {"domain": [float(min(distances)), float(max(distances))],
                      "nice": False}}


def _y_log(title: str, field: str = "value") -> dict:
    return {"field": field, "type": "quantitative", "title": title,
            "scale": {"type": "log"}}


def _limit_layer(limits) -> dict | None:
    limits = [(str(n), float(v)) for n, v in limits]
    if not limits:
        return None
    return {
        "data": {"values": [{"limit": n, "value": v} for n, v in limits]},
        "mark": {"type": "rule", "strokeDash": [6, 4], "size": 1.5},
        "encoding": {
            "y": {"field": "value", "type": "quantitative"},
            "color": {"field": "limit", "type": "nominal",
                      "scale": {"domain": [n for n, _ in limits],
                                "range": list(LIMIT_COLOURS[:len(limits)])},
                      "legend": {"title": "limit", "orient": "bottom"}},
            "tooltip": [{"field": "limit", "type": "nominal"},
                        {"field": "value", "type": "quantitative", "format": ".3g",
                         "title": "mm/s"}],
        },
    }


def _spec(layers: list[dict], title: str | None, height: int = HEIGHT,
          description: str | None = None) -> dict:
    spec = {"title": title} if title else {}
    return spec | {"description": description or title, "height": height,
                   "layer": [la for la in layers if la],
                   "resolve": {"scale": {"color": "independent"}},
                   "autosize": {"type": "fit", "contains": "padding"}}


def indicator_chart(doc: dict, indicator: str, band: dict | None = None,
                    limits=(), title: str | None = None) -> dict:
    """Components x, y, z and "max" of one result versus distance, log scale; the ensemble
    band (value x exp(+-band), ln half-widths per distance: :class:`planner.core.Estimate`)
    around "max"; limits as dashed rules."""
    key, name = INDICATORS[indicator]
    d = [float(x) for x in doc["distances_m"]]
    rows = [{"distance_m": x, "component": c, "value": float(doc[key][c][i])}
            for c in COMPONENTS_MAX for i, x in enumerate(d)]
    layers = []
    rel = (band or {}).get(f"{indicator}_rel")
    if rel is not None:
        m = np.asarray(doc[key]["max"], dtype=float)
        s = np.asarray(rel, dtype=float)
        layers.append({
            "data": {"values": [{"distance_m": x, "lo": float(lo), "hi": float(hi)}
                                for x, lo, hi in zip(d, m * np.exp(-s), m * np.exp(s),
                                                     strict=True)]},
            "mark": {"type": "area", "opacity": 0.18, "color": "#000000"},
            "encoding": {"x": _x_distance(d), "y": _y_log("", "lo"),
                         "y2": {"field": "hi"}},
        })
    layers.append({
        "data": {"values": rows},
        "mark": {"type": "line", "point": {"size": 18}},
        "encoding": {
            "x": _x_distance(d), "y": _y_log(f"{name} (mm/s)"),
            "color": {"field": "component", "type": "nominal",
                      "scale": {"domain": list(COMPONENT_COLOURS),
                                "range": list(COMPONENT_COLOURS.values())},
                      "legend": {"title": "component", "orient": "bottom"}},
            "strokeWidth": {"condition": {"test": "datum.component == 'max'", "value": 2.5},
                            "value": 1.2},
            "tooltip": [{"field": "component", "type": "nominal"},
                        {"field": "distance_m", "type": "quantitative", "title": "m"},
                        {"field": "value", "type": "quantitative", "format": ".3g",
                         "title": "mm/s"}],
        },
    })
    layers.append(_limit_layer(limits))
    return _spec(layers, title or f"{name} versus distance")


def comparison_chart(entries: list[dict], indicator: str, limits=()) -> dict:
    """The "max" component of several results (``{"label", "doc"}``) on one chart."""
    key, name = INDICATORS[indicator]
    rows, dists = [], []
    for e in entries:
        doc = e["doc"]
        for i, x in enumerate(doc["distances_m"]):
            rows.append({"scenario": e["label"], "distance_m": float(x),
                         "value": float(doc[key]["max"][i]), "source": doc["source"]})
            dists.append(float(x))
    lines = {
        "data": {"values": rows},
        "mark": {"type": "line", "point": {"size": 18}},
        "encoding": {
            "x": _x_distance(dists or [2.0, 24.0]),
            "y": _y_log(f"{name} (mm/s)"),
            "color": {"field": "scenario", "type": "nominal", "scale": {"scheme": "category10"},
                      "legend": {"orient": "bottom", "direction": "vertical",
                                 "labelLimit": 420, "title": "scenario"}},
            "tooltip": [{"field": "scenario", "type": "nominal"},
                        {"field": "source", "type": "nominal"},
                        {"field": "distance_m", "type": "quantitative", "title": "m"},
                        {"field": "value", "type": "quantitative", "format": ".3g",
                         "title": "mm/s"}],
        },
    }
    # no vega title: with the tall legend streamlit clips it (the page puts a heading above)
    return _spec([lines, _limit_layer(limits)], None, description=f"{name}: comparison")


def batch_chart(docs: list[dict], indicator: str, distance_m: float, limits=()) -> dict:
    """A list of results (``surrogate.serve`` documents): one point per scenario (its row
    number in the summary on the x axis, what it is in the tooltip), the "max" component at
    ``distance_m`` (log-log interpolated; a scenario whose result does not reach that
    distance is left out), coloured by who answered, the limits as rules. Points, not
    bars: a bar on a log scale has no base."""
    from planner.core import short_labels, value_at

    key, name = INDICATORS[indicator]
    labels = short_labels([d["scenario"] for d in docs])
    rows = []
    for k, (doc, label) in enumerate(zip(docs, labels, strict=True)):
        v = value_at(doc["distances_m"], doc[key]["max"], distance_m)
        if v is not None:
            rows.append({"row": k, "scenario": label, "value": v,
                         "source": "surrogate" if doc["source"] == "surrogate"
                         else "full solver"})
    points = {
        "data": {"values": rows},
        "mark": {"type": "point", "filled": True, "size": 90},
        "encoding": {
            "x": {"field": "row", "type": "ordinal", "title": "scenario (row of the summary)",
                  "axis": {"labelAngle": 0}},
            "y": _y_log(f"{name} at {distance_m:g} m (mm/s)"),
            "color": {"field": "source", "type": "nominal",
                      "scale": {"domain": ["surrogate", "full solver"],
                                "range": ["#4c78a8", "#f58518"]},
                      "legend": {"title": "answered by", "orient": "bottom"}},
            "tooltip": [{"field": "row", "type": "ordinal"},
                        {"field": "scenario", "type": "nominal"},
                        {"field": "source", "type": "nominal"},
                        {"field": "value", "type": "quantitative", "format": ".3g",
                         "title": "mm/s"}],
        },
    }
    return _spec([points, _limit_layer(limits)], None,
                 description=f"{name} at {distance_m:g} m: the list")


SWEEP_SOURCES = {"surrogate": "#4c78a8", "surrogate, unsure": "#bab0ac",
                 "full solver": "#f58518"}


def speed_chart(sweep, indicator: str, distance_m: float, limits=()) -> dict:
    """A :class:`planner.core.SpeedSweep`: the "max" component at ``distance_m`` versus
    speed, the surrogate's band around it, a point per speed coloured by who answered
    (grey: the surrogate where the app's rule would send the scenario to the full solver),
    the limits as rules."""
    from planner.core import sweep_values

    _, name = INDICATORS[indicator]
    v, lo, hi = sweep_values(sweep, indicator, distance_m)
    who = list(SWEEP_SOURCES)
    rows = [{"speed_kmh": float(s), "value": float(a), "lo": float(b), "hi": float(c),
             "source": who[2] if full else who[0] if ok else who[1]}
            for s, a, b, c, ok, full in zip(sweep.speeds_kmh, v, lo, hi, sweep.answered,
                                            sweep.full, strict=True) if np.isfinite(a)]
    x = {"field": "speed_kmh", "type": "quantitative", "title": "speed (km/h)",
         "scale": {"domain": [float(sweep.speeds_kmh[0]), float(sweep.speeds_kmh[-1])],
                   "nice": False}}
    band = {"data": {"values": rows},
            "mark": {"type": "area", "opacity": 0.18, "color": "#000000"},
            "encoding": {"x": x, "y": _y_log("", "lo"), "y2": {"field": "hi"}}}
    line = {"data": {"values": rows}, "mark": {"type": "line", "color": "#000000"},
            "encoding": {"x": x, "y": _y_log(f"{name} at {distance_m:g} m (mm/s)")}}
    points = {
        "data": {"values": rows},
        "mark": {"type": "point", "filled": True, "size": 40},
        "encoding": {
            "x": x, "y": _y_log(f"{name} at {distance_m:g} m (mm/s)"),
            "color": {"field": "source", "type": "nominal",
                      "scale": {"domain": who, "range": list(SWEEP_SOURCES.values())},
                      "legend": {"title": "answered by", "orient": "bottom"}},
            "tooltip": [{"field": "speed_kmh", "type": "quantitative", "title": "km/h"},
                        {"field": "source", "type": "nominal"},
                        {"field": "value", "type": "quantitative", "format": ".3g",
                         "title": "mm/s"}],
        },
    }
    return _spec([band, line, points, _limit_layer(limits)], None,
                  description=f"{name} at {distance_m:g} m versus speed")


def _component_lines(x, ys, xfield: str, xtitle: str, ytitle: str, title: str) -> dict:
    rows = [{xfield: float(xv), "value": float(yv), "component": c}
            for i, c in enumerate(("x", "y", "z")) for xv, yv in zip(x, ys[i], strict=True)]
    return {"title": title, "height": 260, "data": {"values": rows},
            "mark": {"type": "line", "strokeWidth": 1},
            "encoding": {
                "x": {"field": xfield, "type": "quantitative", "title": xtitle},
                "y": {"field": "value", "type": "quantitative", "title": ytitle},
                "color": {"field": "component", "type": "nominal",
                          "scale": {"domain": ["x", "y", "z"],
                                    "range": [COMPONENT_COLOURS[c] for c in "xyz"]},
                          "legend": {"orient": "bottom"}}}}


def history_chart(t_s, v_mm_s, distance_m: float) -> dict:
    """Velocity histories x, y, z (mm/s) at one distance."""
    return _component_lines(np.asarray(t_s), np.asarray(v_mm_s), "t_s", "time (s)",
                            "velocity (mm/s)", f"velocity at {distance_m:g} m (full solver)")


def spectrum_chart(t_s, v_mm_s, distance_m: float, f_max_hz: float = 60.0) -> dict:
    """Amplitude spectra |V(f)| (mm/s x s) of the three components at one distance."""
    f, a = spectrum(t_s, v_mm_s, f_max_hz)
    return _component_lines(f, a, "f_hz", "frequency (Hz)", "|V(f)| (mm/s x s)",
                            f"amplitude spectrum at {distance_m:g} m")
