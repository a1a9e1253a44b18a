"""``highfi reproduce`` runs every seed scenario and writes figures, table and report.

On the small test mesh the numbers are not the production ones (docs/reproduction.md has
those); the run on it checks the machinery (every figure, a finding per seed statement, the
report) and the trends that are physics on any mesh. The verdicts themselves are checked on
indicator values made up here, where each one is known."""

import json
import re
from types import SimpleNamespace

import numpy as np
import pytest

from highfi.reproduce import reproduce, write_report
from highfi.vehicle import PRESETS

SHAPES = ("flat-top", "half-sine", "watts")


def test_reproduce_writes_everything(green_data_dir, monkeypatch, tmp_path):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(green_data_dir))
    out = tmp_path / "repro"
    data = reproduce(out)
    for name in ("fig08_09_histories_spectra_8m.png", "fig10_shapes.png", "fig11_length.png",
                 "fig12_height.png", "fig13_speed.png", "fig14_tyre_speed.png"):
        assert (out / name).stat().st_size > 5000, name
    assert len(data["findings"]) == 12
    assert json.loads((out / "findings.json").read_text())["soil"] == "ducarne2017"
    assert len(data["scenarios"]) == 14
    t_f, t_r = data["event_times_s"]
    assert 0 < t_f < t_r
    # The axle lag: wheelbase / speed is the seed's 0.6 s, and the production mesh finds
    # 0.60 s. It is NOT asserted on this mesh, where the envelope correlation of
    # highfi.reproduce._events finds 0.42 s: the largest event of the front axle's group
    # is its hump exit, of the rear axle's its hump entry, and that pair wins.
    assert abs(PRESETS["volvo-fl6"].wheelbase_m / (30 / 3.6) - 0.6) < 0.06
    assert f"{t_r - t_f:.2f} s between" in data["findings"][10]["measured"]

    sc = data["scenarios"]  # "8 m" values: the nearest receiver here, 4 m
    for key in ("ppv_8m_mm_s", "kbf_max_8m_mm_s"):
        # Doubling h at the same length doubles the profile and its slopes: a linear
        # vehicle would double the dynamic load for every shape; lift-off clips the
        # contact force at zero and takes some back (flat-top 1.9 on the production
        # mesh), landing impacts add (half-sine, Watts 2.3-2.9), it stays above 1.
        for shape in SHAPES:
            assert sc[f"{shape} 2h"][key] > sc[f"{shape} v30"][key], (key, shape)
        # The 1.7 m flat-top with its short ramps and slope kinks is crossed in 0.2 s
        # and drives the truck up to the axle hop; the 3.6 m sin^2 half-sine has zero
        # edge slope and curvature jump and is crossed in 0.43 s (content below ~5 Hz):
        # flat-top above half-sine (x 4.4 on the production mesh, x 1.2 here, where the
        # band ends at 10 Hz, below the 11-12 Hz axle hop).
        assert sc["flat-top v30"][key] > sc["half-sine v30"][key], key

    # the table's verdicts are the findings' (judged on made-up values below)
    doc = tmp_path / "reproduction.md"
    write_report(data, out, doc, notes="NOTES HERE\n")
    text = doc.read_text()
    assert "repro/fig10_shapes.png" in text and "NOTES HERE" in text
    n_yes = sum(f["agrees"] for f in data["findings"])
    assert text.count("| yes |") == n_yes and text.count("| **no** |") == 12 - n_yes
    for f in data["findings"]:
        assert f"| {f['seed']} | {f['measured']} | {'yes' if f['agrees'] else '**no**'} |" in text


def test_axle_events_found_when_peak_order_differs():
    """Two groups of peaks 0.6 s apart whose largest peaks sit at different places in the
    group (entry for one axle, exit for the other): the lag is still 0.6 s.

    At the edge of what _events resolves: with an exit burst of 1.32 instead of 1.30 for
    the front axle the (front exit, rear entry) pair wins and the lag found is 0.4 s."""
    from highfi.reproduce import _events

    t = np.arange(0.0, 4.0, 0.002)

    def burst(t0, a_entry, a_exit):
        return sum(a * np.exp(-(((t - t0 - d) / 0.03) ** 2)) * np.sin(2 * np.pi * 12 * (t - t0))
                   for a, d in ((a_entry, 0.0), (a_exit, 0.2)))

    v = burst(1.4, 1.0, 1.3) + burst(2.0, 1.4, 0.9)
    t_f, t_r = _events(t, v, 0.6)
    assert abs((t_r - t_f) - 0.6) < 0.01
    assert 1.3 < t_f < 1.7


# --------------------------------------------------------------------------------------
# The verdicts of the 12 seed findings, on indicator values made up here
# --------------------------------------------------------------------------------------
DIST = np.array([4.0, 7.0, 8.0, 9.0, 12.0])
I8 = 2  # index of 8 m in DIST

# A case: per indicator, the 8 m "max" value of each shape at 30 km/h and the ratios of
# each study to it; every finding of the seed holds for BASE. PPV and KB_F,max get
# different numbers so that a finding that reads the wrong indicator changes verdict.
BASE = {
    "ppv_m_s": {"v30": (3.0, 2.0, 1.6),       # ft/hs 1.50, hs/wt 1.25
                "2L": (0.5, 0.4, 0.6),        # all in [0.3, 0.7]
                "2h": (1.8, 1.2, 1.5),        # all > 1, least for half-sine
                "v60": (1.5, 1.2, 2.0),       # all > 1, most for Watts
                "kt5": 2.0,                   # flat-top kt x5 / x1 at 30 km/h
                "kt5 v60": 1.8},              # speed effect with kt x5 (x1: v60 flat-top)
    "kbf_max_m_s": {"v30": (2.2, 1.1, 1.0),   # ft/hs 2.00, hs/wt 1.10
                    "2L": (0.35, 0.65, 0.45),
                    "2h": (2.5, 1.1, 3.0),
                    "v60": (1.3, 1.05, 1.7),
                    "kt5": 3.0,
                    "kt5 v60": 1.4},
}
LAG_OK, PEAK_OK = 0.6, 1e-4


def _case(**changes):
    """BASE with changes ``key__study=value`` (value replaces the tuple or number)."""
    case = {k: dict(v) for k, v in BASE.items()}
    for name, value in changes.items():
        key, study = name.split("__")
        case[key][study.replace("_", " ")] = value
    return case


def _res(case):
    """Result-like objects by scenario name, as highfi.reproduce._scenarios names them.

    The 8 m "max" value is the one to use; the other distances and the x, y, z
    components hold 1.0 everywhere (ratios 1: every finding would fail on them)."""
    vals = {}  # scenario -> indicator -> value at 8 m
    for key, c in case.items():
        for i, s in enumerate(SHAPES):
            v30 = 1e-4 * c["v30"][i]
            vals.setdefault(f"{s} v30", {})[key] = v30
            for study in ("2L", "2h", "v60"):
                vals.setdefault(f"{s} {study}", {})[key] = v30 * c[study][i]
        ft30 = vals["flat-top v30"][key]
        vals.setdefault("flat-top v30 kt5", {})[key] = ft30 * c["kt5"]
        vals.setdefault("flat-top v60 kt5", {})[key] = ft30 * c["kt5"] * c["kt5 v60"]

    def ind(v):
        d = {comp: np.ones(DIST.size) for comp in ("x", "y", "z")}
        d["max"] = np.where(np.arange(DIST.size) == I8, v, 1.0)
        return d

    return {name: SimpleNamespace(distances_m=DIST, ppv_m_s=ind(v["ppv_m_s"]),
                                  kbf_max_m_s=ind(v["kbf_max_m_s"]))
            for name, v in vals.items()}


def _numbers(text):
    return [float(x) for x in re.findall(r"-?\d+\.\d+(?:e[-+]\d+)?", text)]


# index of each finding in _findings' list and the words that identify it
ORDER = [("PPV", "flat-top gives more"), ("KB_F,max", "flat-top gives more"),
         ("PPV", "doubling L"), ("KB_F,max", "doubling L"),
         ("PPV", "doubling h"), ("KB_F,max", "doubling h"),
         ("PPV", "30 -> 60 km/h"), ("KB_F,max", "30 -> 60 km/h"),
         ("PPV", "tyre stiffness"), ("KB_F,max", "tyre stiffness"),
         ("", "0.6 s apart"), ("", "1e-4 m/s")]
KEYS = {"PPV": "ppv_m_s", "KB_F,max": "kbf_max_m_s"}


def test_findings_all_hold_and_report_the_ratios():
    from highfi.reproduce import _findings

    found = _findings(_res(BASE), LAG_OK, PEAK_OK)
    assert len(found) == len(ORDER)
    for f, (label, words) in zip(found, ORDER, strict=True):
        assert f.seed.startswith(label) and words in f.seed, f.seed
        assert f.agrees, f
    for j, (label, _) in enumerate(ORDER[:10]):
        c, got = BASE[KEYS[label]], _numbers(found[j].measured)
        ft, hs, wt = c["v30"]
        want = {0: [ft / hs, hs / wt], 2: list(c["2L"]), 4: list(c["2h"]), 6: list(c["v60"]),
                8: [c["kt5"], c["v60"][0], c["kt5 v60"]]}[j - j % 2]
        assert got == pytest.approx(want, abs=0.0051), (found[j].measured, want)
    assert _numbers(found[10].measured) == [0.60]
    assert "1.00e-04" in found[11].measured


# (the finding that must turn to "no", the change to BASE that breaks only it)
BREAKS = [
    (0, {"ppv_m_s__v30": (2.0, 2.2, 1.6)}),     # half-sine above flat-top
    (0, {"ppv_m_s__v30": (3.0, 2.0, 2.1)}),     # Watts above half-sine
    (0, {"ppv_m_s__v30": (3.0, 2.0, 1.3)}),     # half-sine/Watts 1.54: not "slightly"
    (1, {"kbf_max_m_s__v30": (1.0, 1.1, 0.9)}),
    (1, {"kbf_max_m_s__v30": (2.2, 1.6, 1.0)}),  # 1.60
    (2, {"ppv_m_s__2L": (0.5, 0.29, 0.6)}),
    (2, {"ppv_m_s__2L": (0.71, 0.4, 0.6)}),
    (3, {"kbf_max_m_s__2L": (0.35, 0.65, 0.75)}),
    (3, {"kbf_max_m_s__2L": (0.25, 0.65, 0.45)}),
    (4, {"ppv_m_s__2h": (1.8, 1.6, 1.5)}),      # all > 1, but Watts raised least
    (4, {"ppv_m_s__2h": (1.8, 0.9, 1.5)}),      # half-sine least, but lowered
    (5, {"kbf_max_m_s__2h": (1.05, 1.1, 3.0)}),
    (5, {"kbf_max_m_s__2h": (2.5, 0.95, 3.0)}),
    (6, {"ppv_m_s__v60": (1.5, 2.5, 2.0)}),     # half-sine most, not Watts
    (6, {"ppv_m_s__v60": (1.5, 0.99, 2.0)}),    # Watts most, half-sine lowered (docs)
    (7, {"kbf_max_m_s__v60": (1.3, 1.8, 1.7)}),
    (7, {"kbf_max_m_s__v60": (1.3, 0.9, 1.7)}),
    (8, {"ppv_m_s__kt5": 0.9}),                 # stiff tyres lower it
    (8, {"ppv_m_s__kt5_v60": 1.4}),             # speed effect x5 1.40 < x1 1.50
    (9, {"kbf_max_m_s__kt5": 0.8}),
    (9, {"kbf_max_m_s__kt5_v60": 1.2}),         # 1.20 < 1.30
]


@pytest.mark.parametrize(("index", "change"), BREAKS)
def test_findings_each_verdict_turns(index, change):
    from highfi.reproduce import _findings

    found = _findings(_res(_case(**change)), LAG_OK, PEAK_OK)
    assert [f.agrees for f in found] == [j != index for j in range(len(ORDER))]


@pytest.mark.parametrize(("lag_s", "agrees"), [(0.6, True), (0.545, True), (0.655, True),
                                               (0.535, False), (0.665, False), (0.3, False)])
def test_findings_axle_lag_verdict(lag_s, agrees):
    from highfi.reproduce import _findings

    found = _findings(_res(BASE), lag_s, PEAK_OK)
    assert [f.agrees for f in found] == [True] * 10 + [agrees, True]
    assert _numbers(found[10].measured) == [pytest.approx(lag_s, abs=0.0051)]


@pytest.mark.parametrize(("peak", "agrees"), [(2.1e-5, True), (4.9e-4, True), (1.9e-5, False),
                                              (5.1e-4, False), (7.12e-4, False)])
def test_findings_level_verdict(peak, agrees):
    from highfi.reproduce import _findings

    found = _findings(_res(BASE), LAG_OK, peak)
    assert [f.agrees for f in found] == [True] * 11 + [agrees]
    assert f"{peak:.2e}" in found[11].measured
