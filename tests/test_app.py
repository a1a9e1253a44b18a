"""The planning app (app.py) through streamlit's AppTest: default estimate, every input,
comparison, fallback to the full solver (and that it equals highfi.pipeline.run), the
validate button, bad input, a missing or corrupt surrogate, a soil without Green's
functions.

Data: planner.demo's small data directory (the small test Green's function, receivers
2-4 m, and a toy surrogate trained in ~10 s), shared by the app test modules."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from streamlit.testing.v1 import AppTest

import highfi.pipeline
from highfi.scenario import Scenario
from planner.demo import ensure_demo_data

APP = str(Path(__file__).resolve().parents[1] / "app.py")
REAL_RUN = highfi.pipeline.run   # before the ``calls`` fixture counts its calls
TIMEOUT = 90


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory):
    return ensure_demo_data(tmp_path_factory.getbasetemp() / "planner-demo")


@pytest.fixture
def data(demo_dir, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(demo_dir))
    return demo_dir


def run_app(**inputs) -> AppTest:
    at = AppTest.from_file(APP, default_timeout=TIMEOUT)
    for k, v in inputs.items():
        at.session_state[k] = v
    at.run()
    assert not at.exception, at.exception
    return at


def charts(at: AppTest) -> list[dict]:
    return [json.loads(c.proto.spec) for c in at.get("vega_lite_chart")]


def doc(at: AppTest) -> dict:
    return at.session_state["current_doc"]


def texts(elements) -> str:
    return "\n".join(e.value for e in elements)


def metrics(at: AppTest) -> dict[str, str]:
    return {m.label: m.value for m in at.metric}


def series_values(spec: dict, series_field: str = "component") -> dict:
    out: dict = {}
    for layer in spec["layer"]:
        for row in layer["data"]["values"]:
            if series_field in row:
                out.setdefault(row[series_field], []).append(row["value"])
    return out


def test_default_estimate_from_surrogate(data):
    at = run_app()
    assert not at.error
    assert "surrogate" in texts(at.success)
    d = doc(at)
    assert d["source"] == "surrogate" and d["in_domain"] is True
    assert d["scenario"] == {"shape": "flat-top", "height_mm": 54.0, "length_m": 1.7,
                             "speed_kmh": 30.0, "tyre_factor": 1.0, "vehicle": "volvo-fl6",
                             "soil": "ducarne2017"}
    assert d["distances_m"] == [float(x) for x in range(2, 25)]
    # the same numbers as the surrogate itself
    from surrogate import load_model

    ref = load_model(data / "models" / "ducarne2017").predict(
        [Scenario.from_dict(d["scenario"])])[0].to_dict()
    assert d["ppv_mm_s"] == ref["ppv_mm_s"] and d["kbf_max_mm_s"] == ref["kbf_max_mm_s"]
    m = metrics(at)
    assert m["PPV at 8 m (max of x, y, z)"].endswith("mm/s")
    assert any(k.startswith("DIN 4150-3 guideline PPV (5 mm/s)") for k in m)  # residential
    assert any(k.startswith("DIN 4150-2 A_u (0.1 mm/s)") for k in m)  # residential, night
    assert any(k.startswith("DIN 4150-2 A_o (0.2 mm/s)") for k in m)
    ppv_chart, kbf_chart = charts(at)[:2]
    assert ppv_chart["layer"][1]["encoding"]["y"]["scale"]["type"] == "log"
    assert set(series_values(ppv_chart)) == {"x", "y", "z", "max"}
    band = ppv_chart["layer"][0]["data"]["values"]
    assert all(r["lo"] < v < r["hi"] for r, v in zip(band, d["ppv_mm_s"]["max"], strict=True))
    assert {r["limit"] for r in kbf_chart["layer"][2]["data"]["values"]} == {"A_u", "A_o"}
    assert [b.label for b in at.get("download_button")][:2] == ["Download CSV", "Download JSON"]
    assert "server time for this page" in texts(at.caption)


def test_band_is_the_calibrated_interval_else_two_spreads(data):
    from planner import core
    from surrogate import domain, load_model
    from surrogate.predict import SurrogateModel

    model = load_model(data / "models" / "ducarne2017")
    scenario = core.build_scenario(dict(core.DEFAULT_INPUTS))
    est = core.surrogate_estimate(model, scenario)
    pred = model.predict_arrays(*domain.scenario_inputs([scenario]))
    n_c, n_d = len(domain.OUT_COMPONENTS), len(domain.DISTANCES)
    ppv_max = slice((n_c - 1) * n_d, n_c * n_d)
    assert est.band["ppv_rel"] == pytest.approx(pred.half_width_ln[0, ppv_max].tolist())
    assert est.spread["ppv_rel"] == pytest.approx(pred.spread[0, ppv_max].tolist())
    assert est.band_note.startswith("calibrated 95 % interval")
    bare = SurrogateModel(model.ensemble, {k: v for k, v in model.meta.items()
                                           if k != "interval"})
    est2 = core.surrogate_estimate(bare, scenario)
    assert est2.band["ppv_rel"] == pytest.approx([2 * x for x in est.spread["ppv_rel"]])
    assert "not calibrated" in est2.band_note
    assert "calibrated 95 % interval" in texts(run_app().caption)


def test_a_model_of_an_older_full_solver_says_so(data):
    """A surrogate whose training set another code version made still answers, with a
    warning naming both versions; one of this version gets none."""
    import highfi
    from planner import core
    from surrogate import load_model
    from surrogate.predict import SurrogateModel

    model = load_model(data / "models" / "ducarne2017")
    scenario = core.build_scenario(dict(core.DEFAULT_INPUTS))
    from surrogate.dataset import results_unchanged_since

    assert results_unchanged_since(model.meta["dataset"]["code_version"])
    assert core.surrogate_estimate(model, scenario).notes == []
    old = SurrogateModel(model.ensemble, model.meta | {
        "dataset": model.meta["dataset"] | {"code_version": "0.0.9"}})
    est = core.surrogate_estimate(old, scenario)
    assert est.trusted and len(est.notes) == 1
    assert "code version 0.0.9" in est.notes[0] and highfi.__version__ in est.notes[0]


@pytest.mark.parametrize("key, value, source", [
    ("shape", "half-sine", "surrogate"),
    ("height_mm", 80.0, "surrogate"),
    ("length_m", 3.0, "surrogate"),
    ("speed_kmh", 50.0, "surrogate"),
    ("tyre_factor", 3.0, "surrogate"),
    ("vehicle", "city-bus", "highfi-green"),  # not trained for it: full solver
])
def test_every_scenario_input_changes_the_estimate(data, key, value, source):
    at = run_app()
    before = doc(at)
    widget = at.selectbox(key=key) if key in ("shape", "vehicle") else at.number_input(key=key)
    widget.set_value(value).run()
    assert not at.exception and not at.error
    after = doc(at)
    assert after["source"] == source
    assert after["scenario"][key] == value
    if key == "shape":  # the shape's own default hump is loaded
        assert (after["scenario"]["height_mm"], after["scenario"]["length_m"]) == (100.0, 3.6)
    common = [i for i, x in enumerate(after["distances_m"]) if x in before["distances_m"]]
    assert [after["ppv_mm_s"]["max"][i] for i in common] != before["ppv_mm_s"]["max"][:len(common)]


def test_assessment_inputs_change_the_limits(data):
    at = run_app()
    at.selectbox(key="building_type").set_value("commercial").run()
    assert any(k.startswith("DIN 4150-3 guideline PPV (20 mm/s)") for k in metrics(at))
    at.number_input(key="frequency_hz").set_value(50.0).run()
    assert any(k.startswith("DIN 4150-3 guideline PPV (40 mm/s)") for k in metrics(at))
    at.selectbox(key="area").set_value("industrial").run()
    at.radio(key="period").set_value("day").run()
    m = metrics(at)
    assert any(k.startswith("DIN 4150-2 A_u (0.4 mm/s)") for k in m)
    assert any(k.startswith("DIN 4150-2 A_o (6 mm/s)") for k in m)
    at.number_input(key="distance_m").set_value(12.0).run()
    assert "PPV at 12 m (max of x, y, z)" in metrics(at)
    assert not at.error and not at.exception


def test_comparison_of_two_speeds_and_download(data):
    at = run_app()
    at.button(key="add_comparison").click().run()
    at.number_input(key="speed_kmh").set_value(60.0).run()
    at.button(key="add_comparison").click().run()
    entries = at.session_state["comparison"]
    assert [e["doc"]["scenario"]["speed_kmh"] for e in entries] == [30.0, 60.0]
    cmp_ppv = [c for c in charts(at) if c["description"] == "PPV: comparison"][0]
    assert len(series_values(cmp_ppv, "scenario")) == 2
    # a third, current scenario is drawn along with the list
    at.selectbox(key="shape").set_value("watts").run()
    cmp_ppv = [c for c in charts(at) if c["description"] == "PPV: comparison"][0]
    assert len(series_values(cmp_ppv, "scenario")) == 3
    assert "Comparison as CSV" in [b.label for b in at.get("download_button")]
    at.button(key="clear_comparison").click().run()
    assert at.session_state["comparison"] == []
    assert not at.exception


@pytest.fixture
def calls(monkeypatch) -> list:
    """The scenarios highfi.pipeline.run is called with from now on (it still runs)."""
    made: list = []
    real_run = highfi.pipeline.run

    def counting_run(*a, **k):
        made.append(a)
        return real_run(*a, **k)

    monkeypatch.setattr(highfi.pipeline, "run", counting_run)
    return made


def test_out_of_domain_falls_back_to_full_solver_equal_to_highfi_run(data, calls):
    at = run_app(height_mm=250.0, speed_kmh=37.0)  # surrogate domain: 25-200 mm
    warn = texts(at.warning)
    assert "height_mm = 250 mm outside the training domain [25, 200] mm" in warn
    assert at.get("status"), "no progress indicator"
    d = doc(at)
    assert d["source"] == "highfi-green"
    assert "full solver" in texts(at.info)
    s = Scenario.from_dict(d["scenario"])
    assert d == REAL_RUN(s).to_dict()  # same as `highfi run` for the same scenario
    assert d["distances_m"] == [2.0, 3.0, 4.0]  # the Green's function's own receivers
    titles = [c.get("title", "") for c in charts(at)]
    assert any(t.startswith("velocity at") for t in titles)
    assert any(t.startswith("amplitude spectrum at") for t in titles)
    assert any(k.startswith("Dominant frequency") for k in metrics(at))
    n = len(calls)
    at.run()  # a repeated request is answered from the cache
    at.selectbox(key="hist_distance").set_value(2.0).run()
    assert len(calls) == n == 1
    assert not at.exception


def test_validate_with_full_solver(data):
    at = run_app()
    sur = doc(at)
    assert sur["source"] == "surrogate"
    at.button(key="validate").click().run()
    d = doc(at)
    assert d["source"] == "highfi-green"
    assert d == highfi.pipeline.run(Scenario.from_dict(d["scenario"])).to_dict()
    assert "full solver" in texts(at.info).lower()
    table = at.table[-1].value
    assert list(table.index) == [2, 3, 4]
    # each row: the two documents' "max" values at that distance and their difference
    for name, key in (("PPV", "ppv_mm_s"), ("KB_F,max", "kbf_max_mm_s")):
        for dist, row in table.iterrows():
            a = sur[key]["max"][sur["distances_m"].index(dist)]
            b = d[key]["max"][d["distances_m"].index(dist)]
            assert row[f"{name} surrogate (mm/s)"] == pytest.approx(a, rel=1e-12)
            assert row[f"{name} full solver (mm/s)"] == pytest.approx(b, rel=1e-12)
            assert row[f"{name} difference (%)"] == pytest.approx(100 * (a - b) / b, abs=0.005)
    at.number_input(key="speed_kmh").set_value(40.0).run()  # a new scenario: surrogate again
    assert doc(at)["source"] == "surrogate"


@pytest.mark.parametrize("inputs, expected", [
    ({"height_mm": 600.0}, "height_mm = 600 mm is out of range; allowed range [1, 500] mm"),
    ({"speed_kmh": -5.0}, "speed_kmh = -5 km/h is out of range; allowed range [1.8, 144] km/h"),
    ({"tyre_factor": 0.0}, "tyre_factor = 0 (-) is out of range"),
    ({"shape": "watts", "height_mm": 200.0, "length_m": 0.3},
     "height_mm = 200 mm is too large for a circular (Watts) hump of length 0.3 m; "
     "allowed range (0, 150) mm"),
    ({"length_m": 0.0}, "length_m = 0 m is out of range; allowed range [0.2, 30] m"),
    ({"frequency_hz": 0.0}, "dominant frequency = 0 Hz is out of range; allowed range [1, 500] Hz"),
    ({"distance_m": 30.0}, "distance of interest = 30 m is out of range; allowed range [2, 24] m"),
])
def test_bad_input_is_explained_and_the_app_keeps_working(data, inputs, expected):
    at = run_app()
    for k, v in inputs.items():
        at.session_state[k] = v
    at.run()
    assert not at.exception
    err = texts(at.error)
    assert expected in err, err
    assert "allowed" in err or "empty" in err
    for k, v in {"shape": "flat-top", "height_mm": 54.0, "length_m": 1.7, "speed_kmh": 30.0,
                 "tyre_factor": 1.0, "frequency_hz": 10.0, "distance_m": 8.0}.items():
        at.session_state[k] = v
    at.run()
    assert not at.error and doc(at)["source"] == "surrogate"


def _copy_data(demo_dir: Path, dst: Path, *, model: bool) -> Path:
    shutil.copytree(demo_dir / "green", dst / "green")
    shutil.copytree(demo_dir / "soils", dst / "soils")
    if model:
        shutil.copytree(demo_dir / "models", dst / "models")
    return dst


def test_missing_model_explained_full_solver_still_available(demo_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(_copy_data(demo_dir, tmp_path, model=False)))
    at = run_app()
    msg = texts(at.warning)
    assert "has no registered surrogate" in msg and "surrogate retrain --soil" in msg
    assert doc(at)["source"] == "highfi-green"
    assert not at.error


@pytest.mark.parametrize("damage", ["truncate", "meta"])
def test_corrupt_model_explained_full_solver_still_available(demo_dir, tmp_path, monkeypatch,
                                                             damage):
    root = _copy_data(demo_dir, tmp_path, model=True)
    mdir = root / "models" / "ducarne2017"
    if damage == "truncate":
        w = next(p for p in mdir.iterdir() if p.name != "meta.json")
        w.write_bytes(w.read_bytes()[:100])
    else:
        (mdir / "meta.json").write_text("{not json", encoding="utf-8")
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(root))
    at = run_app()
    msg = texts(at.warning)
    assert "cannot be used" in msg and "not a usable surrogate checkpoint" in msg, msg
    assert doc(at)["source"] == "highfi-green"
    assert not at.error and not at.exception


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_the_accuracy_gate_decides_who_answers(demo_dir, tmp_path, monkeypatch, factor):
    """A model's accuracy gate (surrogate gate) below the default scenario's score sends it
    to the full solver, with the reason; the app's setting switches the gate off; a gate
    above the score lets the surrogate answer and says so."""
    from planner import core
    from surrogate import domain, load_model
    from surrogate.gate import Gate, score_name

    root = _copy_data(demo_dir, tmp_path, model=True)
    mdir = root / "models" / "ducarne2017"
    pred = load_model(mdir).predict_arrays(*domain.scenario_inputs(
        [core.build_scenario(dict(core.DEFAULT_INPUTS))]))
    name = score_name(pred)
    score = float(Gate(name, 0.0).score_of(pred)[0])
    meta = json.loads((mdir / "meta.json").read_text(encoding="utf-8"))
    meta["gate"] = {"score": name, "threshold": factor * score}
    (mdir / "meta.json").write_text(json.dumps(meta), encoding="utf-8")
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(root))
    at = run_app()
    if factor < 1:
        assert doc(at)["source"] == "highfi-green"
        assert "may miss its accuracy target" in texts(at.warning)
        at = run_app(accuracy_gate=False)   # Advanced: the gate off
    assert doc(at)["source"] == "surrogate"
    assert ("within its accuracy gate" in texts(at.success)) == (factor > 1)
    assert not at.error and not at.exception


def test_soil_without_green_functions_gets_the_retrain_command(data):
    at = run_app()
    assert "example-site" in at.selectbox(key="soil").options[1]
    at.selectbox(key="soil").set_value("example-site").run()
    err = texts(at.error)
    assert "has no Green's functions" in err
    assert "surrogate retrain --soil" in err and "example_site.toml" in err
    assert not at.exception
    at.selectbox(key="soil").set_value("ducarne2017").run()
    assert doc(at)["source"] == "surrogate"


def test_fallback_equals_the_highfi_run_command(data):
    """The app's out-of-domain answer is the document `highfi run --json` prints."""
    import subprocess
    import sys

    at = run_app(shape="watts", height_mm=100.0, length_m=3.6, speed_kmh=80.0)  # > 70 km/h
    d = doc(at)
    assert d["source"] == "highfi-green"
    out = subprocess.run(
        [sys.executable, "-m", "highfi.cli", "run", "--shape", "watts", "--height-mm", "100",
         "--length-m", "3.6", "--speed-kmh", "80", "--json"],
        capture_output=True, text=True, check=True, timeout=120)
    cli = json.loads(out.stdout[out.stdout.index("{"):])
    assert cli == d


def _count_loads_and_predictions(monkeypatch) -> dict:
    """Counts, from now on, of surrogate.load_model, the Green's function file read behind
    highfi.pipeline.get_green (which the app and run() both call) and the surrogate's
    forward passes (each still runs)."""
    import surrogate
    from surrogate.predict import SurrogateModel

    counts = {"load_model": 0, "load_green": 0, "predict": 0}

    def counted(name, fn):
        def wrapper(*a, **k):
            counts[name] += 1
            return fn(*a, **k)
        return wrapper

    monkeypatch.setattr(surrogate, "load_model", counted("load_model", surrogate.load_model))
    monkeypatch.setattr(highfi.pipeline, "load_green",
                        counted("load_green", highfi.pipeline.load_green))
    monkeypatch.setattr(SurrogateModel, "predict_with_arrays",
                        counted("predict", SurrogateModel.predict_with_arrays))
    return counts


def test_models_green_functions_and_results_are_cached(demo_dir, tmp_path, monkeypatch):

    root = _copy_data(demo_dir, tmp_path, model=True)  # new files: new cache keys
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(root))
    counts = _count_loads_and_predictions(monkeypatch)
    at = run_app()
    for v in (40.0, 30.0, 40.0, 30.0):  # two scenarios, each asked for twice
        at.number_input(key="speed_kmh").set_value(v).run()
    at.number_input(key="height_mm").set_value(250.0).run()  # full solver
    at.number_input(key="height_mm").set_value(54.0).run()
    at.number_input(key="height_mm").set_value(250.0).run()
    assert not at.exception
    # the page: 30, 40 km/h and 250 mm; the speed sweep: once per hump (54 and 250 mm)
    assert counts == {"load_model": 1, "load_green": 1, "predict": 5}


def test_the_warm_up_computes_what_the_first_session_asks_for(demo_dir, tmp_path,
                                                               monkeypatch):
    """planner.cache.warm_up (what `streamlit run app.py` starts with the server) fills the
    caches with the default page's model, estimate and speed sweep: the first session
    after it loads and predicts nothing, and shows what a session without it shows."""
    from planner import cache

    root = _copy_data(demo_dir, tmp_path, model=True)  # new files: new cache keys
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(root))
    counts = _count_loads_and_predictions(monkeypatch)
    res = cache.warm_up()
    assert res["error"] is None
    # the page's scenario and its sweep
    assert counts == {"load_model": 1, "load_green": 0, "predict": 2}
    at = run_app()
    assert counts == {"load_model": 1, "load_green": 0, "predict": 2}, \
        "the first session computed again"
    assert doc(at)["source"] == "surrogate" and at.get("vega_lite_chart")
    assert doc(at)["scenario"]["soil"] == res["soil"]
    # what it shows is the page's own answer: the same scenario, computed afresh
    st_cache_clear()
    fresh = run_app()
    assert counts["predict"] == 4
    assert doc(fresh) == doc(at)


def st_cache_clear() -> None:
    import streamlit as st

    st.cache_data.clear()
    st.cache_resource.clear()


def test_the_warm_up_never_raises(demo_dir, tmp_path, monkeypatch):
    from planner import cache

    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(_copy_data(demo_dir, tmp_path, model=False)))
    assert cache.warm_up() | {"seconds": None} == {"soil": None, "seconds": None,
                                                 "error": None}  # no model: nothing to do
    root = _copy_data(demo_dir, tmp_path / "corrupt", model=True)
    for f in (root / "models").rglob("*.safetensors"):
        f.write_bytes(b"not a checkpoint")
    res = cache.warm_up(root)
    assert res["soil"] is not None and "Error" in res["error"], res


def test_model_without_green_functions_out_of_domain_is_flagged(demo_dir, tmp_path,
                                                                monkeypatch):
    shutil.copytree(demo_dir / "models", tmp_path / "models")
    shutil.copytree(demo_dir / "soils", tmp_path / "soils")
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path))
    at = run_app()
    assert doc(at)["source"] == "surrogate" and not at.error
    at.number_input(key="speed_kmh").set_value(90.0).run()  # outside 10-70 km/h
    assert "extrapolation, not reliable" in texts(at.warning)
    err = texts(at.error)
    assert "has no Green's functions" in err and "surrogate retrain --soil" in err
    assert doc(at)["in_domain"] is False
    assert not at.exception


BATCH_CSV = (b"shape,height_mm,length_m,speed_kmh,tyre_factor\n"
             b"flat-top,54,1.7,30,1\n"          # the default scenario: the surrogate's
             b"watts,100,3.6,40,2\n"
             b"half-sine,250,3.6,37,1\n")       # 250 mm: outside the domain, full solver


def test_many_scenarios_from_a_csv_file(data, calls):
    """An uploaded list: each row answered as the page answers it (the same source and
    the same numbers), summarised against the sidebar's limits; changing a limit redraws
    the summary without running anything again."""
    at = run_app()
    assert "Upload a list" in texts(at.caption)
    at.file_uploader(key="batch_csv").set_value(("humps.csv", BATCH_CSV, "text/csv")).run()
    assert not at.get("dataframe") and not at.exception
    at.button(key="batch_run").click().run()
    assert not at.exception and not at.error
    docs = at.session_state["batch"]["docs"]
    assert len(docs) == 3
    # each row is what the page gives for that scenario alone
    for d in docs:
        alone = doc(run_app(**{k: d["scenario"][k] for k in
                               ("shape", "height_mm", "length_m", "speed_kmh", "tyre_factor")}))
        assert d["source"] == alone["source"]
        if d["source"] == "surrogate":   # one forward pass for the list: equal to 1e-5
            for key in ("ppv_mm_s", "kbf_max_mm_s"):
                np.testing.assert_allclose(d[key]["max"], alone[key]["max"], rtol=1e-5)
        else:
            assert d == alone
    assert [d["source"] for d in docs][0] == "surrogate" and docs[2]["source"] == "highfi-green"
    assert docs[2] == REAL_RUN(Scenario.from_dict(docs[2]["scenario"])).to_dict()
    table = at.dataframe[0].value
    assert list(table["source"]) == ["surrogate" if d["source"] == "surrogate"
                                     else "full solver" for d in docs]
    au = [c for c in table.columns if c.startswith("DIN 4150-2 A_u")]
    assert len(au) == 1 and "8 m (mm/s)" in " ".join(table.columns)
    labels = [b.label for b in at.get("download_button")]
    assert {"Summary as CSV", "All distances as CSV", "Result documents (JSON)"} <= set(labels)
    # the charts: one point per scenario that reaches the distance of interest (the
    # demo's full solver has receivers at 2-4 m only), the table's values (4 digits there)
    bars = [c for c in charts(at) if c["description"] == "PPV at 8 m: the list"][0]
    reach = table[table["PPV at 8 m (mm/s)"].notna()]
    assert 0 < len(reach) < len(table)
    values = [r["value"] for r in bars["layer"][0]["data"]["values"]]
    np.testing.assert_allclose(values, reach["PPV at 8 m (mm/s)"], rtol=5e-4)
    assert [r["source"] for r in bars["layer"][0]["data"]["values"]] == list(reach["source"])
    assert [r["row"] for r in bars["layer"][0]["data"]["values"]] == list(reach["scenario"])
    assert any(c["description"] == "KB_F,max at 8 m: the list" for c in charts(at))
    # rows of the list into the comparison: their curves versus distance, at once
    at.multiselect(key="batch_pick").set_value([0, 1]).run()
    at.button(key="batch_compare").click().run()
    assert [e["doc"] for e in at.session_state["comparison"]] == docs[:2]
    cmp_ppv = [c for c in charts(at) if c["description"] == "PPV: comparison"][0]
    assert len(series_values(cmp_ppv, "scenario")) >= 2
    at.button(key="batch_compare").click().run()   # the same rows again: kept once
    assert len(at.session_state["comparison"]) == 2
    # another area category: another A_u, the same answers, nothing run again
    n, seconds = len(calls), at.session_state["batch"]["seconds"]
    at.selectbox(key="area").set_value("industrial").run()
    new_au = [c for c in at.dataframe[0].value.columns if c.startswith("DIN 4150-2 A_u")]
    assert new_au != au
    assert len(calls) == n and at.session_state["batch"]["seconds"] == seconds
    assert not at.exception


@pytest.mark.parametrize("content, expected", [
    (b"shape,height_mm,length_m,speed,tyre_factor\nflat-top,54,1.7,30,1\n",
     "unknown column(s) 'speed'"),
    (b"shape,height_mm,length_m,speed_kmh,tyre_factor\nflat-top,54,1.7,300,1\n",
     "humps.csv, line 2: speed_kmh = 300 km/h"),
    (b"shape,soil\nflat-top,other-site\n", "one soil per list"),
])
def test_a_bad_csv_file_is_explained(data, content, expected):
    at = run_app()
    at.file_uploader(key="batch_csv").set_value(("humps.csv", content, "text/csv")).run()
    assert expected in texts(at.error) and "File not accepted" in texts(at.error)
    assert not at.get("button") or "batch_run" not in [b.key for b in at.button]
    assert doc(at)["source"] == "surrogate"   # the page above still works
    assert not at.exception


def test_speed_sweep_is_the_page_answer_at_every_speed(demo_dir):
    """core.speed_sweep (one batch over the speeds) gives at each speed the document, the
    band and the decision of the page's own answer for that scenario alone
    (core.surrogate_estimate), with the app's threshold or a tiny one."""
    from dataclasses import replace

    from planner import core
    from surrogate import load_model

    model = load_model(demo_dir / "models" / "ducarne2017")
    base = core.build_scenario(dict(core.DEFAULT_INPUTS))
    speeds = core.sweep_speeds_kmh(model.bounds, step_kmh=7.5)
    for max_unc in (core.DEFAULT_MAX_UNCERTAINTY, 1e-6):
        sweep = core.speed_sweep(model, base, speeds, max_unc)
        assert sweep.speeds_kmh.tolist() == speeds.tolist() and not sweep.full.any()
        for k, v in enumerate(speeds):
            est = core.surrogate_estimate(model, replace(base, speed_m_s=v / 3.6), max_unc)
            got, want = sweep.docs[k], est.doc
            assert got["scenario"] == want["scenario"]
            for key in ("ppv_mm_s", "kbf_max_mm_s"):   # 6 significant digits each
                for c in want[key]:
                    assert got[key][c] == pytest.approx(want[key][c], rel=1e-5)
            for key in est.band:
                # float32 members: the spread of a batch and of one scenario differ by up
                # to 2e-5 (test_batched_equals_one_by_one), the interval a factor of it
                assert sweep.bands[k][key] == pytest.approx(est.band[key], abs=5e-5)
            assert bool(sweep.answered[k]) == est.trusted
    assert not sweep.answered.any()   # the tiny threshold: the full solver for every speed


def test_speed_sweep_section_and_the_full_solver_for_its_unsure_speeds(demo_dir, tmp_path,
                                                                       monkeypatch, calls):
    """The section's charts are the sweep's values at the distance of interest and its
    metrics where each limit stops being met (core.speed_limit of those values). A speed
    change does not predict the sweep again. With a gate that answers half the speeds, the
    button runs the full solver for the other half only, and the sweep then holds the
    documents highfi.pipeline.run gives."""
    from dataclasses import replace

    from planner import core
    from surrogate import domain, load_model
    from surrogate.gate import Gate, score_name
    from surrogate.predict import SurrogateModel

    root = _copy_data(demo_dir, tmp_path, model=True)   # its own cache keys
    mdir = root / "models" / "ducarne2017"
    model = load_model(mdir)
    base = core.build_scenario(dict(core.DEFAULT_INPUTS))
    speeds = core.sweep_speeds_kmh(model.bounds)
    pred = model.predict_arrays(*domain.scenario_inputs(
        [replace(base, speed_m_s=v / 3.6) for v in speeds]))
    name = score_name(pred)
    scores = Gate(name, 0.0).score_of(pred)
    meta = json.loads((mdir / "meta.json").read_text(encoding="utf-8"))
    meta["gate"] = {"score": name, "threshold": float(np.median(scores))}
    (mdir / "meta.json").write_text(json.dumps(meta), encoding="utf-8")
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(root))
    sweep = core.speed_sweep(load_model(mdir), base, speeds)   # with the gate
    unsure = sweep.unsure
    n_pred = [0]
    real = SurrogateModel.predict_with_arrays

    def counted(self, scenarios):
        n_pred[0] += 1
        return real(self, scenarios)

    monkeypatch.setattr(SurrogateModel, "predict_with_arrays", counted)
    at = run_app(distance_m=3.0, speed_kmh=31.0)
    assert 0 < unsure.size < speeds.size and n_pred[0] == 2   # the page, the sweep
    specs = [c for c in charts(at) if "versus speed" in c.get("description", "")]
    assert len(specs) == 2
    kbf = next(c for c in specs if c["description"].startswith("KB_F,max"))
    v, lo, hi = core.sweep_values(sweep, "kbf_max", 3.0)
    pts = next(la for la in kbf["layer"] if la["mark"]["type"] == "point")["data"]["values"]
    assert [p["value"] for p in pts] == pytest.approx(v.tolist())
    grey = [p["speed_kmh"] for p in pts if p["source"].startswith("surrogate, unsure")]
    assert grey == pytest.approx(speeds[unsure].tolist())
    m = metrics(at)
    a_u = core.din4150_2_limits("residential", "night")["A_u"]
    want = core.speed_limit(speeds, v, a_u).short()
    assert m["DIN 4150-2 A_u (0.1 mm/s) at 3 m met up to"] == want
    at.number_input(key="speed_kmh").set_value(35.0).run()   # the same hump: no new sweep
    assert n_pred[0] == 3 and not at.exception
    button = at.button(key="sweep_full_button")
    assert f"these {unsure.size} speeds" in button.label
    calls.clear()
    button.click().run()
    assert not at.exception and not at.error
    assert sorted(round(a[0].speed_m_s * 3.6, 6) for a in calls) == pytest.approx(
        sorted(speeds[unsure].tolist()))
    pts = next(la for la in next(
        c for c in charts(at) if c.get("description", "").startswith("KB_F,max")
        and "versus speed" in c["description"])["layer"]
        if la["mark"]["type"] == "point")["data"]["values"]
    for k in unsure:
        ref = REAL_RUN(replace(base, speed_m_s=float(speeds[k]) / 3.6)).to_dict()
        val = core.value_at(ref["distances_m"], ref["kbf_max_mm_s"]["max"], 3.0)
        p = next(p for p in pts if p["speed_kmh"] == pytest.approx(speeds[k]))
        assert p["source"] == "full solver" and p["value"] == pytest.approx(val, rel=1e-12)
    assert f"{unsure.size} speeds answered by the full solver" in texts(at.caption)
    assert not [b for b in at.button if b.key == "sweep_full_button"]
    n_runs = len(calls)
    at.number_input(key="speed_kmh").set_value(40.0).run()   # kept, not run again
    k40 = int(np.flatnonzero(speeds == 40.0)[0])   # only the page's own answer there
    assert len(calls) == n_runs + (0 if sweep.answered[k40] else 1)
    assert f"{unsure.size} speeds answered by the full solver" in texts(at.caption)
