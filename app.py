"""Planning app: instant estimates of ground vibration from a truck crossing a speed hump.

    streamlit run app.py

Choose the soil (every registered surrogate, every soil with Green's functions or a soil
description under ``data/``), the vehicle, the hump and the speed; the surrogate gives at
once PPV and KB_F,max versus distance with its ensemble band, the DIN 4150-3 / DIN 4150-2
limits and where they are met. Outside the surrogate's domain, when its uncertainty is too
high, when it is missing or unreadable, or on request ("Validate with full solver"), the
full solver (``highfi.pipeline.run`` on the stored Green's functions) runs instead and
its velocity histories and spectra are shown. The same hump at every speed of the
surrogate's domain gives the highest speed at which each limit is met at the distance of
interest. A CSV file of many scenarios is answered row by row the same way and summarised
against the limits. The logic lives in
``planner/``; this file is the page. The data directory is ``$HUMPVIB_DATA_DIR`` or ``data/``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time

import streamlit as st

from highfi.errors import InputError, check_range
from highfi.pipeline import data_dir
from highfi.vehicle import PRESETS
from planner import charts, core

MAX_COMPARISON = 10
MAX_BATCH = 1000   # rows of an uploaded list (a quarter to the full solver: about a minute)
FULL_SOLVER_S = 0.15  # a full-solver run here, median (benchmarks/surrogate_gate.py)
REPO_ROOT = __import__("pathlib").Path(__file__).resolve().parent


# ---------------------------------------------------------------------------- inputs

def _init_state(soil_ids: list[str]) -> None:
    ss = st.session_state
    for k, v in core.DEFAULT_INPUTS.items():
        ss.setdefault(k, v)
    if ss["soil"] not in soil_ids:
        ss["soil"] = core.default_soil(soil_ids)
    if ss["vehicle"] not in PRESETS:
        ss["vehicle"] = core.DEFAULT_INPUTS["vehicle"]
    ss.setdefault("building_type", "residential")
    ss.setdefault("frequency_hz", 10.0)
    ss.setdefault("area", "residential")
    ss.setdefault("period", "night")
    ss.setdefault("distance_m", 8.0)
    ss.setdefault("max_uncertainty_pct", 100 * core.DEFAULT_MAX_UNCERTAINTY)
    ss.setdefault("accuracy_gate", True)
    ss.setdefault("comparison", [])
    ss.setdefault("validated", None)


def _shape_changed() -> None:
    h, length = core.shape_defaults(st.session_state["shape"])
    st.session_state["height_mm"] = h
    st.session_state["length_m"] = length


def sidebar(soils: list[core.SoilInfo]) -> dict:
    by_id = {s.id: s for s in soils}
    sb = st.sidebar
    sb.header("Scenario")
    sb.selectbox("Soil", list(by_id), key="soil", format_func=lambda i: by_id[i].label(),
                 help="Every soil with a registered surrogate, stored Green's functions or a "
                      "soil description in the data directory.")
    sb.selectbox("Vehicle", list(PRESETS), key="vehicle",
                 help="The surrogate is trained for one vehicle; another one runs the full "
                      "solver.")
    sb.selectbox("Hump shape", core.SHAPES, key="shape", on_change=_shape_changed,
                 help="Changing the shape loads the seed's hump of that shape (flat-top "
                      "54 mm x 1.7 m, half-sine and Watts 100 mm x 3.6 m).")
    sb.number_input("Height (mm)", key="height_mm", step=5.0, format="%.1f",
                    help="Surrogate domain 25-200 mm; the full solver accepts 1-500 mm.")
    sb.number_input("Length (m)", key="length_m", step=0.1, format="%.2f",
                    help="Base length. Surrogate domain 1-8 m; full solver 0.2-30 m.")
    sb.number_input("Speed (km/h)", key="speed_kmh", step=5.0, format="%.1f",
                    help="Surrogate domain 10-70 km/h; full solver 1.8-144 km/h.")
    sb.number_input("Tyre stiffness factor (-)", key="tyre_factor", step=0.5, format="%.2f",
                    help="Multiplies the Table 1 tyre stiffness. Surrogate domain 0.5-5; "
                         "full solver 0.1-20.")
    sb.header("Assessment")
    sb.selectbox("Building type (DIN 4150-3)", core.BUILDING_TYPES, key="building_type")
    sb.number_input("Dominant frequency (Hz) for DIN 4150-3", key="frequency_hz", step=1.0,
                    format="%.1f",
                    help="The guideline PPV rises with frequency; it is constant below 10 Hz, "
                         "so 10 Hz is the conservative default. A full-solver run shows the "
                         "dominant frequency of its records.")
    sb.selectbox("Area category (DIN 4150-2)", core.AREA_CATEGORIES, key="area")
    sb.radio("Period", core.PERIODS, key="period", horizontal=True,
             help="day 06-22 h, night 22-06 h")
    sb.number_input("Distance of interest (m)", key="distance_m", step=1.0, format="%.1f")
    with sb.expander("Advanced"):
        st.number_input("Fall back to the full solver above this surrogate uncertainty (%)",
                        key="max_uncertainty_pct", step=1.0, format="%.1f",
                        help="Ensemble spread (std of ln over the members) of PPV or KB_F,max "
                             "at any distance.")
        st.checkbox("Full solver where the surrogate may miss its accuracy target",
                    key="accuracy_gate",
                    help="The model's accuracy gate (surrogate gate): the surrogate answers "
                         "only where its calibrated interval is narrow enough that, on its "
                         "held-out scenarios, the answers kept a median of 1.5 % and a 95th "
                         "percentile of 5 % relative error in every cell; the full solver "
                         "answers the rest (about a quarter of the scenarios for "
                         "ducarne2017, about 0.2-0.5 s each). Off: the surrogate answers "
                         "everything in its domain.")
    ss = st.session_state
    return {k: ss[k] for k in (*core.DEFAULT_INPUTS, "building_type", "frequency_hz", "area",
                               "period", "distance_m", "max_uncertainty_pct",
                               "accuracy_gate")}


def check_assessment_inputs(inp: dict) -> None:
    check_range("dominant frequency", inp["frequency_hz"], 1.0, 500.0, "Hz")
    check_range("distance of interest", inp["distance_m"], 2.0, 24.0, "m")
    check_range("uncertainty threshold", inp["max_uncertainty_pct"], 0.0, 1000.0, "%",
                lo_open=True)


# ---------------------------------------------------------------------------- page

def _fmt_mm_s(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g} mm/s"


def show_estimate(est: core.Estimate, inp: dict, label_note: str) -> list[dict]:
    doc = est.doc
    d = inp["distance_m"]
    rows = core.assessment(doc, inp["building_type"], inp["frequency_hz"], inp["area"],
                           inp["period"], band=est.band)
    ppv = core.value_at(doc["distances_m"], doc["ppv_mm_s"]["max"], d)
    kbf = core.value_at(doc["distances_m"], doc["kbf_max_mm_s"]["max"], d)
    cols = st.columns(3)
    cols[0].metric(f"PPV at {d:g} m (max of x, y, z)", _fmt_mm_s(ppv))
    cols[1].metric(f"KB_F,max at {d:g} m (max of x, y, z)", _fmt_mm_s(kbf))
    cols[2].metric("Source", "surrogate" if est.source == "surrogate" else "full solver",
                   help=core.source_label(est.source))
    cols = st.columns(3)
    for col, r in zip(cols, rows, strict=True):
        col.metric(f"{r['limit']} ({r['value_mm_s']:g} mm/s) met beyond",
                   core.where_short(r["check"]), help=f"{r['for']}: {r['where']}; {r['meaning']}")
    if ppv is None:
        lo, hi = doc["distances_m"][0], doc["distances_m"][-1]
        st.caption(f"This result covers {lo:g}-{hi:g} m only; the distance of interest "
                   f"{d:g} m is outside it.")
    c1, c2 = st.columns(2)
    c1.vega_lite_chart(spec=charts.indicator_chart(
        doc, "ppv", est.band, [(f"DIN 4150-3 {inp['building_type']}", rows[0]["value_mm_s"])],
        title=f"PPV versus distance - {label_note}"), width="stretch")
    c2.vega_lite_chart(spec=charts.indicator_chart(
        doc, "kbf_max", est.band, [("A_u", rows[1]["value_mm_s"]),
                                   ("A_o", rows[2]["value_mm_s"])],
        title=f"KB_F,max versus distance - {label_note}"), width="stretch")
    if est.band is not None:
        st.caption(f"Shaded around the 'max' curve: {est.band_note}.")
    import pandas as pd

    # st.table, not st.dataframe: a static table draws much faster in the browser
    st.table(pd.DataFrame(
        [{"limit": r["limit"], "for": r["for"], "indicator": f"{r['indicator']} (max)",
          "value (mm/s)": f"{r['value_mm_s']:g}", "where it is met": r["where"],
          "meaning": r["meaning"]} for r in rows]).set_index("limit"))
    return rows


def show_histories(full: core.Estimate, inp: dict) -> None:
    h = full.histories
    if not h:
        return
    dists = [float(x) for x in h["distances_m"]]
    ss = st.session_state
    if ss.get("hist_distance") not in dists:
        ss["hist_distance"] = min(dists, key=lambda x: abs(x - inp["distance_m"]))
    st.selectbox("Distance for histories and spectra (m)", dists, key="hist_distance",
                 format_func=lambda x: f"{x:g} m")
    i = dists.index(ss["hist_distance"])
    v = h["velocity_mm_s"][:, i, :]
    f_dom = core.history_frequency_hz(h["t_s"], v)
    from highfi.indicators import din4150_3_guideline_ppv_mm_s

    g = float(din4150_3_guideline_ppv_mm_s(inp["building_type"], f_dom))
    c = st.columns(3)
    c[0].metric(f"Dominant frequency at {dists[i]:g} m", f"{f_dom:.1f} Hz")
    c[1].metric(f"DIN 4150-3 guideline at {f_dom:.1f} Hz ({inp['building_type']})",
                f"{g:.3g} mm/s")
    c[2].metric(f"PPV at {dists[i]:g} m (max of x, y, z)",
                _fmt_mm_s(full.doc["ppv_mm_s"]["max"][
                    full.doc["distances_m"].index(dists[i])]
                    if dists[i] in full.doc["distances_m"] else None))
    c1, c2 = st.columns(2)
    c1.vega_lite_chart(spec=charts.history_chart(h["t_s"], v, dists[i]), width="stretch")
    c2.vega_lite_chart(spec=charts.spectrum_chart(h["t_s"], v, dists[i]), width="stretch")


def show_validation_table(sur: core.Estimate, full: core.Estimate) -> None:
    ds, df = sur.doc["distances_m"], full.doc["distances_m"]
    rows = []
    for i, d in enumerate(df):
        if d not in ds:
            continue
        j = ds.index(d)
        row = {"distance (m)": d}
        for key, name in (("ppv_mm_s", "PPV"), ("kbf_max_mm_s", "KB_F,max")):
            a, b = sur.doc[key]["max"][j], full.doc[key]["max"][i]
            row[f"{name} surrogate (mm/s)"] = a
            row[f"{name} full solver (mm/s)"] = b
            row[f"{name} difference (%)"] = round(100 * (a / b - 1), 2)
        rows.append(row)
    if rows:
        import pandas as pd

        st.table(pd.DataFrame(rows).set_index("distance (m)"))


def comparison_section(primary: core.Estimate | None, inp: dict, rows: list[dict] | None
                       ) -> None:
    ss = st.session_state
    entries = list(ss["comparison"])
    st.subheader("Compare scenarios")
    b1, b2, _ = st.columns([1, 1, 3])
    if primary is not None:
        label = _entry_label(primary.doc)
        if b1.button("Add to comparison", key="add_comparison",
                     disabled=any(e["label"] == label for e in entries)):
            if len(entries) >= MAX_COMPARISON:
                st.warning(f"The comparison holds at most {MAX_COMPARISON} scenarios; "
                           "clear it first.")
            else:
                entries.append({"label": label, "doc": primary.doc, "band": primary.band})
                ss["comparison"] = entries
    if b2.button("Clear comparison", key="clear_comparison", disabled=not entries):
        ss["comparison"] = entries = []
    if not entries:
        st.caption("Add the current scenario, change an input (shape, speed, ...), add "
                   "again: the scenarios appear on one chart.")
        return
    shown = list(entries)
    current = primary is not None and not any(e["doc"] == primary.doc for e in entries)
    if current:
        shown.append({"label": "", "doc": primary.doc, "band": primary.band})
    # the legend names only what differs (the table and the CSV keep the full labels)
    short = core.short_labels([e["doc"]["scenario"] for e in shown])
    if len({e["doc"]["source"] for e in shown}) > 1:
        short = [f"{s} [{'surrogate' if e['doc']['source'] == 'surrogate' else 'full solver'}]"
                 for s, e in zip(short, shown, strict=True)]
    if current:
        short[-1] = "(current) " + short[-1]
    shown = [e | {"label": s} for e, s in zip(shown, short, strict=True)]
    lim3 = [(f"DIN 4150-3 {inp['building_type']}", rows[0]["value_mm_s"])] if rows else []
    lim2 = [("A_u", rows[1]["value_mm_s"]), ("A_o", rows[2]["value_mm_s"])] if rows else []
    c1, c2 = st.columns(2)
    c1.markdown("**PPV: comparison** (max over components)")
    c2.markdown("**KB_F,max: comparison** (max over components)")
    c1.vega_lite_chart(spec=charts.comparison_chart(shown, "ppv", lim3), width="stretch")
    c2.vega_lite_chart(spec=charts.comparison_chart(shown, "kbf_max", lim2), width="stretch")
    table = core.comparison_frame(entries)
    d1, d2, _ = st.columns([1, 1, 3])
    d1.download_button("Comparison as CSV", table.to_csv(index=False), "comparison.csv",
                       "text/csv", key="dl_cmp_csv")
    d2.download_button("Comparison as JSON",
                       json.dumps([e["doc"] for e in entries], indent=1),
                       "comparison.json", "application/json", key="dl_cmp_json")


def _entry_label(doc: dict) -> str:
    """A comparison entry's label: the scenario and who answered it."""
    who = "surrogate" if doc["source"] == "surrogate" else "full solver"
    return f"{core.scenario_label(doc['scenario'])} [{who}]"


def _compare_rows_clicked() -> None:
    """The list's chosen rows into the comparison (before the page is drawn again, so the
    comparison above shows them at once), up to MAX_COMPARISON, each scenario once."""
    ss = st.session_state
    entries = list(ss["comparison"])
    for k in ss.get("batch_pick") or []:
        doc = ss["batch"]["docs"][k]
        label = _entry_label(doc)
        if len(entries) < MAX_COMPARISON and all(e["label"] != label for e in entries):
            entries.append({"label": label, "doc": doc, "band": None})
    ss["comparison"] = entries


def batch_section(info: core.SoilInfo, inp: dict) -> None:
    """Many scenarios from an uploaded CSV file, each answered as the page answers one
    (the app's rule, planner.core.app_answers, then surrogate.serve.fill_from_full_solver
    for the others), summarised
    against the sidebar's limits at its distance of interest."""
    import hashlib

    import numpy as np

    from surrogate.serve import fill_from_full_solver, results_table, scenarios_from_csv_text

    ss = st.session_state
    st.subheader("Many scenarios (CSV)")
    up = st.file_uploader(
        "Scenarios, one per row", type=["csv"], key="batch_csv",
        help="Columns shape, height_mm, length_m, speed_kmh, tyre_factor (optional: vehicle, "
             "contact), in the sidebar's units; the soil is the sidebar's. Example: "
             "docs/examples/scenarios.csv in the repository.")
    if up is None:
        st.caption("Upload a list of humps and speeds: every row is answered as the scenario "
                   "above is (the surrogate, or the full solver where the surrogate may miss "
                   "its accuracy target) and summarised against the limits in the sidebar.")
        return
    text = up.getvalue().decode("utf-8-sig", errors="replace")
    try:
        scenarios = scenarios_from_csv_text(text, soil=info.id, name=up.name)
        other = sorted({s.soil for s in scenarios} - {info.id})
        if other:
            raise InputError(f"{up.name}: soil {other[0]!r} in its soil column, but the "
                             f"sidebar's soil is {info.id!r}; one soil per list")
        if len(scenarios) > MAX_BATCH:
            raise InputError(f"{up.name}: {len(scenarios)} scenarios; allowed: at most "
                             f"{MAX_BATCH} per upload (the command line has no limit: "
                             "surrogate predict --scenarios-csv)")
    except InputError as exc:
        st.error(f"**File not accepted.** {exc}")
        return
    max_unc, gate = inp["max_uncertainty_pct"] / 100, bool(inp["accuracy_gate"])
    stamp = [model_stamp(info) if info.has_model else None,
             core.file_stamp(info.green_file) if info.has_green else None]
    key = hashlib.sha256(json.dumps([text, info.id, stamp, max_unc, gate],
                                    default=str).encode()).hexdigest()
    done = ss.get("batch")
    if done is None or done["key"] != key:
        label = (f"Estimate all {len(scenarios)} scenarios" if len(scenarios) != 1
                 else "Estimate the scenario")
        if not st.button(label, key="batch_run"):
            return
        t0 = time.perf_counter()
        # without a usable surrogate: nothing answered, the full solver runs every row
        results, answered = [None] * len(scenarios), np.zeros(len(scenarios), dtype=bool)
        if info.has_model:
            try:
                model = load_surrogate(str(info.model_dir), stamp[0])
                results, pred = model.predict_with_arrays(scenarios)
                answered = core.app_answers(model, pred, max_unc, gate)
            except Exception as exc:  # noqa: BLE001 - the full solver can still answer
                st.warning(f"The surrogate of soil {info.id} cannot be used ({exc}).")
                results = [None] * len(scenarios)
                answered = np.zeros(len(scenarios), dtype=bool)
        if results[0] is None and not info.has_green:
            st.error(core.missing_green_message(info, REPO_ROOT))
            return
        if not info.has_green:
            st.warning("No Green's functions for this soil: the surrogate answers every "
                       "row, also where it may miss its accuracy target.")
            answered[:] = True
        todo = np.flatnonzero(~answered)
        bar = st.progress(0.0, text=f"full solver: 0 of {len(todo)} scenarios")

        def step(k: int, total: int) -> None:
            bar.progress(k / total, text=f"full solver: {k} of {total} scenarios")

        try:   # the prediction above decides: the list is not predicted again
            results = fill_from_full_solver(results, scenarios, todo, info.id, progress=step)
        except InputError as exc:
            st.error(f"**The full solver cannot run.** {exc}")
            return
        bar.empty()
        ss["batch"] = {"key": key, "docs": [r.to_dict() for r in results],
                       "table": results_table(results).to_csv(index=False),
                       "seconds": time.perf_counter() - t0}
        st.rerun()   # drawn again from the session state, without the button
    docs = done["docs"]
    n_sur = sum(d["source"] == "surrogate" for d in docs)
    st.caption(f"{len(docs)} scenarios: {n_sur} answered by the surrogate, "
               f"{len(docs) - n_sur} by the full solver, in {done['seconds']:.1f} s. "
               f"Values at the distance of interest ({inp['distance_m']:g} m); the limits "
               "are the sidebar's.")
    summary = core.batch_frame(docs, inp["building_type"], inp["frequency_hz"], inp["area"],
                               inp["period"], inp["distance_m"])
    st.dataframe(summary, hide_index=True, key="batch_summary")
    lim = core.assessment(docs[0], inp["building_type"], inp["frequency_hz"], inp["area"],
                          inp["period"])   # the limits do not depend on the scenario
    c1, c2 = st.columns(2)
    c1.vega_lite_chart(spec=charts.batch_chart(
        docs, "ppv", inp["distance_m"],
        [(f"DIN 4150-3 {inp['building_type']}", lim[0]["value_mm_s"])]), width="stretch")
    c2.vega_lite_chart(spec=charts.batch_chart(
        docs, "kbf_max", inp["distance_m"],
        [("A_u", lim[1]["value_mm_s"]), ("A_o", lim[2]["value_mm_s"])]), width="stretch")
    p1, p2 = st.columns([3, 1])
    p1.multiselect("Rows to draw versus distance in 'Compare scenarios'", range(len(docs)),
                   key="batch_pick", max_selections=MAX_COMPARISON,
                   format_func=lambda k: f"{k}: {core.scenario_label(docs[k]['scenario'])}")
    p2.button("Add to comparison", key="batch_compare", on_click=_compare_rows_clicked,
              disabled=not ss.get("batch_pick"))
    d1, d2, d3, _ = st.columns([1, 1, 1, 2])
    d1.download_button("Summary as CSV", summary.to_csv(index=False), "humpvib_summary.csv",
                       "text/csv", key="dl_batch_summary")
    d2.download_button("All distances as CSV", done["table"], "humpvib_scenarios.csv",
                       "text/csv", key="dl_batch_csv")
    d3.download_button("Result documents (JSON)", json.dumps(docs, indent=1),
                       "humpvib_scenarios.json", "application/json", key="dl_batch_json")


def speed_section(info: core.SoilInfo, inp: dict, scenario: core.Scenario) -> None:
    """The scenario at every speed of the surrogate's domain: PPV and KB_F,max at the
    distance of interest versus speed, and the highest speed at which each limit is met
    there; the speeds the app would send to the full solver can be sent to it."""
    from dataclasses import replace

    ss = st.session_state
    d = inp["distance_m"]
    st.subheader(f"How fast? The limits at {d:g} m versus speed")
    if not info.has_model:
        st.caption("The speed sweep needs the soil's surrogate.")
        return
    stamp = model_stamp(info)
    max_unc, gate = inp["max_uncertainty_pct"] / 100, bool(inp["accuracy_gate"])
    # the sweep sets every speed itself: one entry per hump, tyre and vehicle
    key = core.scenario_key(replace(scenario, speed_m_s=30 / 3.6))
    try:
        sweep = sweep_result(key, str(info.model_dir), stamp, max_unc, gate)
    except InputError as exc:
        st.warning(f"The speed sweep is not available: {exc}.")
        return
    except Exception as exc:  # noqa: BLE001 - the rest of the page stays usable
        st.warning(f"The speed sweep is not available ({type(exc).__name__}: {exc}).")
        return
    if not sweep.in_domain.any():
        st.caption("The speed sweep needs a scenario inside the surrogate's domain (apart "
                   "from the speed): see the reasons above.")
        return
    asked = [key, max_unc, gate, core.file_stamp(info.green_file) if info.has_green else None]
    if ss.get("sweep_run") == asked:   # the button was pressed: its runs, once
        from surrogate.serve import fill_from_full_solver

        del ss["sweep_run"]
        todo = sweep.unsure
        scenarios = [replace(scenario, speed_m_s=float(v) / 3.6) for v in sweep.speeds_kmh]
        bar = st.progress(0.0, text=f"full solver: 0 of {len(todo)} speeds")

        def step(k: int, total: int) -> None:
            bar.progress(k / total, text=f"full solver: {k} of {total} speeds")

        try:
            results = fill_from_full_solver([None] * len(scenarios), scenarios, todo,
                                            info.id, progress=step)
            ss["sweep_full"] = {"asked": asked,
                                "docs": {int(k): results[k].to_dict() for k in todo}}
        except Exception as exc:  # noqa: BLE001 - keep the surrogate's sweep, and the page
            st.warning(f"The full solver could not answer the sweep's speeds "
                       f"({type(exc).__name__}: {exc}).")
        bar.empty()
    done = ss.get("sweep_full")
    if done is not None and done["asked"] == asked:
        sweep = sweep.with_full_solver(done["docs"])
    rows = core.speed_assessment(sweep, d, inp["building_type"], inp["frequency_hz"],
                                 inp["area"], inp["period"])
    cols = st.columns(3)
    for col, r in zip(cols, rows, strict=True):
        col.metric(f"{r['limit']} ({r['value_mm_s']:g} mm/s) at {d:g} m met up to",
                   r["check"].short(),
                   help=f"{r['check'].text()}; for the band's upper edge: "
                        f"{r['check_band'].text()}")
    c1, c2 = st.columns(2)
    c1.vega_lite_chart(spec=charts.speed_chart(
        sweep, "ppv", d, [(f"DIN 4150-3 {inp['building_type']}", rows[0]["value_mm_s"])]),
        width="stretch")
    c2.vega_lite_chart(spec=charts.speed_chart(
        sweep, "kbf_max", d, [("A_u", rows[1]["value_mm_s"]), ("A_o", rows[2]["value_mm_s"])]),
        width="stretch")
    unsure = sweep.unsure
    n_full = int(sweep.full.sum())
    st.caption(
        f"{len(sweep.speeds_kmh)} speeds, {sweep.speeds_kmh[0]:g}-{sweep.speeds_kmh[-1]:g} "
        f"km/h (the surrogate's domain), everything else as in the sidebar; the highest "
        "speed up to which the 'max' value stays at or below the limit at every speed, "
        "interpolated between the speeds (the tooltip: also for the band's upper edge). "
        + (f"{n_full} speeds answered by the full solver. " if n_full else "")
        + (f"Grey ('surrogate, unsure'): {len(unsure)} speeds where the surrogate may miss "
           "its accuracy target and the app would ask the full solver." if len(unsure)
           else ""))
    if len(unsure) and info.has_green:
        st.button(f"Ask the full solver for these {len(unsure)} speeds (about "
                  f"{max(1, round(FULL_SOLVER_S * len(unsure)))} s)", key="sweep_full_button",
                  on_click=_sweep_full_clicked, args=(asked,))


def _sweep_full_clicked(asked: list) -> None:
    st.session_state["sweep_run"] = asked


def _validate_clicked(key: str) -> None:
    st.session_state["validated"] = key


def page(t_start: float) -> None:
    st.title("Speed hump vibration planner")
    st.caption("Ground vibration of a heavy vehicle crossing a speed hump: PPV and DIN 4150-2 "
               "KB_F,max versus distance from the road axis, with DIN 4150 limits.")
    root = data_dir()
    soils = core.list_soils(root)
    if not soils:
        st.error(f"No soil found in the data directory {root}: no registered surrogate "
                 "(models/<soil>/), no Green's functions (green/<soil>/green.npz) and no "
                 "soil description (soils/*.toml). Train one with "
                 "`surrogate retrain --soil site.toml`.")
        return
    _init_state([s.id for s in soils])
    inp = sidebar(soils)
    ss = st.session_state
    try:
        scenario = core.build_scenario(inp)
        check_assessment_inputs(inp)
    except InputError as exc:
        st.error(f"**Input not accepted.** {exc}. Correct it in the sidebar; the other "
                 "inputs are kept.")
        return
    info = {s.id: s for s in soils}[inp["soil"]]
    key = core.scenario_key(scenario)
    max_unc = inp["max_uncertainty_pct"] / 100

    sur, sur_problem = None, None
    if info.has_model:
        stamp = model_stamp(info)
        try:
            sur = surrogate_result(key, str(info.model_dir), stamp, max_unc,
                                   bool(inp["accuracy_gate"]))
        except InputError as exc:
            sur_problem = f"The surrogate of soil {info.id} cannot be used: {exc}"
        except Exception as exc:  # noqa: BLE001 - a broken model must not hide the solver
            sur_problem = (f"The surrogate of soil {info.id} failed ({type(exc).__name__}: "
                           f"{exc}); the full solver is used instead.")
    else:
        sur_problem = (f"Soil {info.id} has no registered surrogate (expected "
                       f"models/{info.id}/ in the data directory {root}); train and register "
                       f"one with `{core.retrain_command(info, REPO_ROOT)}`.")

    validate = ss.get("validated") == key
    need_full = sur is None or not sur.trusted
    full, full_problem = None, None
    if need_full or validate:
        if not info.has_green:
            full_problem = core.missing_green_message(info, REPO_ROOT)
        else:
            why = "validation requested" if sur is not None and sur.trusted else "fallback"
            with st.status(f"Running the full solver ({why}) ...", expanded=False) as status:
                t0 = time.perf_counter()
                try:
                    full = full_solver_result(key, core.file_stamp(info.green_file))
                    dt = time.perf_counter() - t0
                    status.update(label=("Full solver: result from cache" if dt < 0.05 else
                                         f"Full solver: done in {dt:.2f} s"),
                                  state="complete")
                except InputError as exc:
                    full_problem = f"The full solver cannot run: {exc}"
                    status.update(label="Full solver: not available", state="error")
                except Exception as exc:  # noqa: BLE001 - keep the surrogate estimate shown
                    full_problem = (f"The full solver failed ({type(exc).__name__}: {exc}).")
                    status.update(label="Full solver: failed", state="error")

    # what is shown as the estimate, and why
    if sur is not None and sur.trusted and not (validate and full is not None):
        primary, note = sur, "surrogate"
        st.success(f"**Source: {core.source_label(sur.source)}**, inside its domain of "
                   f"validity (largest ensemble spread "
                   f"{100 * max(max(sur.spread['ppv_rel']), max(sur.spread['kbf_max_rel'])):.2g} %"
                   f")" + (", and within its accuracy gate" if sur.gate_passed else "")
                   + ". Use 'Validate with full solver' for a full-solver run.")
        for text in sur.notes:
            st.warning(text)
    elif full is not None:
        primary, note = full, "full solver"
        if sur_problem:
            st.warning(sur_problem)
        if sur is not None and sur.reasons:
            st.warning("The full solver answers, not the surrogate: "
                       + "; ".join(sur.reasons) + ". Full-solver result shown.")
        st.info(f"**Source: {core.source_label(full.source)}** "
                f"(highfi.pipeline.run, {full.seconds:.2f} s).")
    elif sur is not None:
        primary, note = sur, "surrogate OUTSIDE its domain"
        st.warning("Outside the surrogate's domain of validity: " + "; ".join(sur.reasons)
                   + ". The numbers below are an extrapolation, not reliable; the full "
                   "solver is not available for this soil (see below).")
    else:
        primary, note = None, ""
        if sur_problem:
            st.error(sur_problem)
    if full_problem:
        st.error(full_problem)

    rows = None
    if primary is not None:
        ss["current_doc"] = primary.doc
        rows = show_estimate(primary, inp, note)
        d1, d2, v1, _ = st.columns([1, 1, 1.4, 1.6])
        d1.download_button("Download CSV", core.result_frame(primary.doc, primary.band)
                           .to_csv(index=False), "humpvib_result.csv", "text/csv",
                           key="dl_csv")
        d2.download_button("Download JSON", json.dumps(primary.doc, indent=1),
                           "humpvib_result.json", "application/json", key="dl_json")
        v1.button("Validate with full solver", key="validate", on_click=_validate_clicked,
                  args=(key,), disabled=not info.has_green or (full is not None),
                  help=None if info.has_green else "no Green's functions for this soil")
    else:
        ss["current_doc"] = None

    if full is not None:
        st.subheader("Full-solver result: velocity histories and spectra")
        if sur is not None and primary is full:
            st.caption("Surrogate against full solver at the full solver's receivers:")
            show_validation_table(sur, full)
        show_histories(full, inp)

    speed_section(info, inp, scenario)
    comparison_section(primary, inp, rows)
    batch_section(info, inp)
    ms = 1e3 * (time.perf_counter() - t_start)
    ss["last_run_ms"] = ms
    ss["runs"] = ss.get("runs", 0) + 1
    st.caption(f"server time for this page: {ms:.0f} ms (run {ss['runs']})")


def main() -> None:
    t_start = time.perf_counter()
    st.set_page_config(page_title="Speed hump vibration planner", layout="wide")
    try:
        page(t_start)
    except InputError as exc:
        st.error(f"**Input not accepted.** {exc}")
    except Exception as exc:  # noqa: BLE001 - never a traceback on the page
        st.error(f"Something went wrong ({type(exc).__name__}: {exc}). Your inputs are kept; "
                 "change them or reload the page.")


@contextlib.asynccontextmanager
async def warm_up_lifespan(_app):
    """Serve at once; compute the default page's estimate in the background meanwhile."""
    def work() -> None:
        from planner.cache import warm_up_logged  # its caches need the running server

        warm_up_logged()

    threading.Thread(target=work, name="humpvib-warm-up", daemon=True).start()
    yield


if __name__ == "__main__":  # a session's run of the page: streamlit runs it as __main__
    from planner.cache import (
        full_solver_result,
        load_surrogate,
        model_stamp,
        surrogate_result,
        sweep_result,
    )

    main()
else:  # `streamlit run app.py` imports this file to serve it, with the warm-up
    app = st.App(__file__, lifespan=warm_up_lifespan)
