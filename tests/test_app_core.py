"""planner.core and planner.charts: the app's logic without streamlit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from highfi.errors import InputError
from planner import charts, core


def test_limit_distance_cases():
    d = [2.0, 4.0, 8.0, 16.0]
    v = [8.0, 4.0, 2.0, 1.0]  # v = 16 / d: log-log linear
    chk = core.limit_distance(d, v, 3.0)
    assert chk.status == "beyond" and chk.distance_m == pytest.approx(16 / 3)
    assert chk.text() == "met beyond 5.3 m"
    assert core.limit_distance(d, v, 10.0).status == "everywhere"
    assert core.limit_distance(d, v, 10.0).text() == "met at every distance (2-16 m)"
    assert core.limit_distance(d, v, 0.5).status == "nowhere"
    assert core.limit_distance(d, v, 0.5).text() == "not met within 16 m"
    # a bump beyond a dip: the last exceedance decides
    chk = core.limit_distance(d, [8.0, 1.0, 5.0, 1.0], 3.0)
    assert chk.status == "beyond" and 8.0 < chk.distance_m < 16.0
    assert core.limit_distance(d, v, 2.0).distance_m == pytest.approx(8.0)  # equal: met


def test_assessment_with_a_band_gives_the_range_of_the_limit_distance():
    """KB_F,max = 1 mm/s x (2 m / r): A_u = 0.1 mm/s (residential, night) is met beyond
    20 m; over a band x exp(+-ln 1.1) the limit distance runs from 18 to 22 m."""
    d = [2.0, 4.0, 8.0, 16.0, 24.0]
    doc = {"distances_m": d,
           "ppv_mm_s": {"max": [0.5 * 2 / r for r in d]},
           "kbf_max_mm_s": {"max": [2 / r for r in d]}}
    band = {"ppv_rel": [math.log(1.1)] * 5, "kbf_max_rel": [math.log(1.1)] * 5}
    rows = {r["limit"]: r for r in core.assessment(doc, "residential", 10.0, "residential",
                                                    "night", band=band)}
    a_u = rows["DIN 4150-2 A_u"]
    assert a_u["check"].distance_m == pytest.approx(20.0)
    lo, hi = a_u["range"]
    assert (lo.distance_m, hi.distance_m) == pytest.approx((20 / 1.1, 22.0))
    assert a_u["where"] == "met beyond 20.0 m (over the band: 18.2 m to 22.0 m)"
    # PPV below the DIN 4150-3 value everywhere, band or not: no range in the text
    assert rows["DIN 4150-3 guideline PPV"]["where"] == "met at every distance (2-24 m)"
    assert "range" not in core.assessment(doc, "residential", 10.0, "residential", "night")[0]


def test_value_at_interpolates_log_log_and_refuses_outside():
    d, v = [2.0, 4.0], [8.0, 4.0]
    assert core.value_at(d, v, math.sqrt(8)) == pytest.approx(16 / math.sqrt(8))
    assert core.value_at(d, v, 5.0) is None


def test_assessment_uses_din_tables():
    doc = {"distances_m": [2.0, 3.0, 4.0],
           "ppv_mm_s": {"max": [6.0, 4.0, 2.0]}, "kbf_max_mm_s": {"max": [0.3, 0.15, 0.05]}}
    rows = core.assessment(doc, "residential", 10.0, "residential", "night")
    assert [r["value_mm_s"] for r in rows] == [5.0, 0.1, 0.2]
    assert [r["check"].status for r in rows] == ["beyond", "beyond", "beyond"]
    assert 2.0 < rows[0]["check"].distance_m < 3.0


def test_list_soils_and_commands(tmp_path):
    (tmp_path / "models" / "a").mkdir(parents=True)
    (tmp_path / "green" / "b").mkdir(parents=True)
    (tmp_path / "green" / "b" / "green.npz").write_bytes(b"")
    (tmp_path / "soils").mkdir()
    (tmp_path / "soils" / "c.toml").write_text('id = "c-site"\nname = "C"\n')
    (tmp_path / "soils" / "broken.toml").write_text("id = [")
    soils = core.list_soils(tmp_path)
    assert [s.id for s in soils] == ["a", "b", "c-site"]
    a, b, c = soils
    assert a.has_model and not a.has_green and a.label() == "a (no Green's functions)"
    assert b.has_green and not b.has_model
    assert core.retrain_command(c) == f"surrogate retrain --soil {tmp_path / 'soils' / 'c.toml'}"
    assert core.retrain_command(a) == "surrogate retrain --soil site.toml"
    assert "surrogate retrain --soil" in core.missing_green_message(c)
    assert core.list_soils(tmp_path / "nothing") == []


def test_build_scenario_messages():
    s = core.build_scenario(core.DEFAULT_INPUTS)
    assert s.to_dict()["height_mm"] == 54.0
    with pytest.raises(InputError, match=r"height_mm = 600 mm is out of range"):
        core.build_scenario({**core.DEFAULT_INPUTS, "height_mm": 600})
    with pytest.raises(InputError, match="speed_kmh is empty"):
        core.build_scenario({**core.DEFAULT_INPUTS, "speed_kmh": None})
    assert core.shape_defaults("watts") == (100.0, 3.6)


def test_result_frame_and_charts_are_plain_data():
    doc = {"scenario": dict(core.DEFAULT_INPUTS), "distances_m": [2.0, 3.0],
           "ppv_mm_s": {c: [1.0, 0.5] for c in ("x", "y", "z", "max")},
           "kbf_max_mm_s": {c: [0.3, 0.1] for c in ("x", "y", "z", "max")},
           "source": "surrogate"}
    band = {"ppv_rel": [0.01, 0.02], "kbf_max_rel": [0.02, 0.03]}
    df = core.result_frame(doc, band, "A")
    assert list(df["distance_m"]) == [2.0, 3.0]
    assert {"label", "shape", "ppv_max_mm_s", "kbf_max_z_mm_s", "ppv_max_band_ln",
            "source"} <= set(df.columns)
    spec = charts.indicator_chart(doc, "ppv", band, [("limit", 5.0)])
    json.dumps(spec)  # serialisable as is
    lo_hi = spec["layer"][0]["data"]["values"][1]
    assert lo_hi["lo"] == pytest.approx(0.5 * np.exp(-0.02))
    cmp = charts.comparison_chart([{"label": "A", "doc": doc}, {"label": "B", "doc": doc}],
                                  "kbf_max")
    assert {r["scenario"] for r in cmp["layer"][0]["data"]["values"]} == {"A", "B"}
    t = np.arange(200) * 0.005
    v = np.stack([np.sin(2 * np.pi * 12 * t)] * 3)
    f, a = core.spectrum(t, v, 60.0)
    # 12 whole periods in T = 1 s, 1 Hz bins: |V(12 Hz)| = A T / 2 = 0.5 m/s * s exactly,
    # every other bin 0 (the continuous Fourier transform's value at the sine's frequency)
    assert f[np.argmax(a[0])] == pytest.approx(12.0, abs=1e-9)
    assert a[:, 12] == pytest.approx([0.5] * 3, rel=1e-9)
    assert np.delete(a, 12, axis=1).max() < 1e-12
    assert f.max() <= 60.0 and f[1] - f[0] == pytest.approx(1.0)
    assert core.history_frequency_hz(t, v) == pytest.approx(12.0, rel=0.05)
    json.dumps(charts.history_chart(t, v, 8.0))
    json.dumps(charts.spectrum_chart(t, v, 8.0))


def test_sweep_speeds_cover_the_domain_with_both_ends():
    v = core.sweep_speeds_kmh({"speed_m_s": (10 / 3.6, 70 / 3.6)})
    assert v.tolist() == pytest.approx(list(range(10, 71)))
    v = core.sweep_speeds_kmh({"speed_m_s": (10.5 / 3.6, 69.5 / 3.6)}, step_kmh=2.0)
    assert v[0] == pytest.approx(10.5) and v[-1] == pytest.approx(69.5)
    assert v[1:-1].tolist() == pytest.approx(list(range(12, 69, 2)))
    assert np.all(np.diff(v) > 0)


def test_speed_limit_is_exact_for_an_exponential_growth():
    """v = 0.05 mm/s x exp(s / 20 km/h): v = 0.1 mm/s at s = 20 ln 2 = 13.86 km/h, which the
    log-linear interpolation between the sweep's speeds gives exactly."""
    s = np.arange(10.0, 71.0)
    v = 0.05 * np.exp(s / 20.0)
    chk = core.speed_limit(s, v, 0.1)
    assert chk.status == "up_to" and chk.speed_kmh == pytest.approx(20 * math.log(2))
    assert not chk.above and chk.short() == "13.9 km/h"
    assert chk.text() == "met up to 13.9 km/h"
    assert core.speed_limit(s, v, 100.0).short() == ">= 70 km/h"
    assert core.speed_limit(s, v, 0.01).text() == "exceeded already at 10 km/h"
    # a dip above the first exceedance: met again at faster speeds, said so
    w = v.copy()
    w[40:45] = 0.01
    chk = core.speed_limit(s, w, 0.1)
    assert chk.speed_kmh == pytest.approx(20 * math.log(2)) and chk.above
    assert "again at some faster speeds" in chk.text()
    # speeds whose result does not reach the distance (NaN) are left out
    w = v.copy()
    w[:3] = np.nan
    chk = core.speed_limit(s, w, 0.1)
    assert chk.range_kmh == (13.0, 70.0) and chk.speed_kmh == pytest.approx(20 * math.log(2))
    w[3] = 0.2
    assert core.speed_limit(s, w, 0.1).text() == "exceeded already at 13 km/h"
    w[40:45] = 0.01
    chk = core.speed_limit(s, w, 0.1)
    assert chk.status == "none"
    assert chk.text() == "exceeded already at 13 km/h (met at some faster speeds)"
    with pytest.raises(InputError, match="no value"):
        core.speed_limit(s, np.full(s.size, np.nan), 0.1)


def test_sweep_values_interpolate_the_band_and_a_full_solver_answer_has_none():
    """Two speeds; KB_F,max = 1 mm/s x (2 m / r) at the first, twice that at the second;
    band ln 1.1 at 2 m and ln 1.3 at 8 m, so ln sqrt(1.1 x 1.3) at 4 m (linear in ln r)."""
    d = [2.0, 8.0]
    docs = [{"distances_m": d, "ppv_mm_s": {"max": [1.0, 0.25]},
             "kbf_max_mm_s": {"max": [f * 2 / r for r in d]}} for f in (1.0, 2.0)]
    band = {"ppv_rel": [0.0, 0.0], "kbf_max_rel": [math.log(1.1), math.log(1.3)]}
    sweep = core.SpeedSweep(np.array([20.0, 30.0]), docs, [band, band],
                            np.array([True, True]), np.array([False, False]),
                            np.array([True, True]))
    v, lo, hi = core.sweep_values(sweep, "kbf_max", 4.0)
    assert v == pytest.approx([0.5, 1.0])
    f = math.sqrt(1.1 * 1.3)
    assert hi / v == pytest.approx([f, f]) and v / lo == pytest.approx([f, f])
    sweep = sweep.with_full_solver({1: docs[1]})
    v, lo, hi = core.sweep_values(sweep, "kbf_max", 4.0)
    assert (lo[1], hi[1]) == (v[1], v[1]) and sweep.unsure.size == 0
    assert np.isnan(core.sweep_values(sweep, "kbf_max", 10.0)[0]).all()   # beyond 8 m
    rows = core.speed_assessment(sweep, 4.0, "residential", 10.0, "residential", "night")
    a_u = next(r for r in rows if r["limit"] == "DIN 4150-2 A_u")   # 0.1 mm/s
    assert a_u["check"].status == "none" and a_u["check_band"].status == "none"


def test_sweep_values_equal_value_at_for_each_result():
    """The grouped, vectorised interpolation gives what value_at gives result by result:
    two sets of receivers (the surrogate's and a full solver's), distances on a receiver,
    between two and at the ends, and a result that does not reach the distance."""
    rng = np.random.default_rng(3)
    d1 = [2.0, 3.0, 5.0, 8.0, 13.0, 24.0]
    d2 = [2.0, 4.0, 6.0]
    docs, bands = [], []
    for k in range(9):
        d = d2 if k % 3 == 2 else d1
        docs.append({"distances_m": d,
                     "ppv_mm_s": {"max": list(np.exp(rng.normal(size=len(d))))},
                     "kbf_max_mm_s": {"max": list(np.exp(rng.normal(size=len(d))))}})
        bands.append({"ppv_rel": list(rng.uniform(0, 0.2, 6)),
                      "kbf_max_rel": list(rng.uniform(0, 0.2, 6))})
    full = np.array([k % 3 == 2 for k in range(9)])
    sweep = core.SpeedSweep(np.arange(10.0, 19.0), docs, bands, np.ones(9, bool), full,
                            np.ones(9, bool))
    for x in (2.0, 3.0, 4.4, 6.0, 10.0, 24.0):
        for ind in ("ppv", "kbf_max"):
            v, lo, hi = core.sweep_values(sweep, ind, x)
            key = core.INDICATORS[ind][0]
            for k, doc in enumerate(docs):
                want = core.value_at(doc["distances_m"], doc[key]["max"], x)
                if want is None:
                    assert np.isnan(v[k]) and np.isnan(hi[k])
                    continue
                assert v[k] == pytest.approx(want, rel=1e-12)
                h = 0.0 if full[k] else float(np.interp(math.log(x), np.log(d1),
                                                        bands[k][f"{ind}_rel"]))
                assert (lo[k], hi[k]) == pytest.approx((want * math.exp(-h),
                                                        want * math.exp(h)), rel=1e-12)
