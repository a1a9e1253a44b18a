"""The verification commands: Lamb's problem (quick) and superposition (small mesh)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from highfi.lamb import lamb_vertical_velocity


def test_verify_lamb_quick_writes_recomputable_file(tmp_path):
    res = subprocess.run([sys.executable, "-m", "highfi.cli", "verify", "lamb", "--quick",
                          "--out", str(tmp_path), "--json"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    z = np.load(tmp_path / "lamb.npz", allow_pickle=False)
    for key in ("t_s", "distances_m", "vz_fe_m_s", "load_N", "youngs_modulus_pa",
                "poisson_ratio", "density_kg_m3"):
        assert key in z.files
    assert z["load_N"][0] == 0.0 or abs(z["load_N"][0]) < 1e-6 * np.abs(z["load_N"]).max()
    assert z["vz_fe_m_s"].shape == (z["distances_m"].size, z["t_s"].size)
    # anyone can recompute the reference from the file alone (positive = load direction)
    ref = lamb_vertical_velocity(z["t_s"], float(z["distances_m"][1]), z["load_N"],
                                 float(z["youngs_modulus_pa"]), float(z["poisson_ratio"]),
                                 float(z["density_kg_m3"]))
    fe = z["vz_fe_m_s"][1]
    assert np.corrcoef(fe, ref)[0, 1] > 0.95
    assert summary["min_correlation"] > 0.98
    assert (tmp_path / "lamb.png").stat().st_size > 1000
    assert json.loads((tmp_path / "lamb.json").read_text()) == summary

    # The record (0.35 s) ends before the echo window (t > t_r + 1.5 / f_p, 0.42 s at
    # 4 m) opens: no reflection is measured, and none is reported.
    fp, dt = summary["config"]["peak_frequency_hz"], summary["dt_s"]
    for row in summary["distances"]:
        assert row["t_r_s"] + 1.5 / fp > z["t_s"][-1]
        assert row["boundary_reflection"] is None
    assert summary["max_boundary_reflection"] is None

    # Peaks, against the reference recomputed here from the file. The quick mesh has the
    # resolution of the full check (h f_p / c_S = 0.5 * 8 / 100 = 0.04 as 1/3 * 12 / 100;
    # 10 elements per shear wavelength at 2.5 f_p; dt f_p = 0.02 against 0.024), whose
    # peaks are +1.0..+3.5 % high (docs/ground.md section 8: Hex1 with mixed mass on this
    # mesh overestimates the peaks at every distance and in every variant, the error
    # falls with h^2). So the FE peak of the lobe that carries the exact peak must be
    # high, by less than the 5 % the full check is asked to meet.
    # Peak time: at f_p = 8 Hz the mesh has 25 elements per shear wavelength, where the
    # mixed mass is < 0.2 % slow (docs/ground.md section 2; 0.1 ms over 8 m of travel)
    # and the Newmark period error (w dt)^2 / 12 is 0.13 %: that lobe's FE maximum
    # falls on the sample of the exact one or a neighbour (one dt).
    t = z["t_s"]
    for i, row in enumerate(summary["distances"]):
        ex = lamb_vertical_velocity(t, float(z["distances_m"][i]), z["load_N"],
                                    float(z["youngs_modulus_pa"]), float(z["poisson_ratio"]),
                                    float(z["density_kg_m3"]))
        fe = z["vz_fe_m_s"][i]
        j = int(np.argmax(np.abs(ex)))
        assert row["t_peak_exact_s"] == t[j]
        assert row["peak_exact_m_s"] == pytest.approx(abs(ex[j]), rel=1e-6)
        # the same lobe in the FE record: same sign, within a quarter period of f_p (the
        # lobes of the pulse are ~0.04 s apart, those of the same sign twice that)
        near = np.flatnonzero(np.abs(t - t[j]) <= 0.25 / fp)
        k = near[np.argmax(np.sign(ex[j]) * fe[near])]
        assert abs(t[k] - t[j]) <= dt * (1 + 1e-9), (row["distance_m"], t[k], t[j])
        assert 0.0 < np.sign(ex[j]) * fe[k] / abs(ex[j]) - 1.0 < 0.05, row["distance_m"]
        # The reported PPV (largest |v| anywhere) is the same 5 %: on this mesh the echoes
        # of the close faces (bottom 8 m, 3 m margins, no absorbing layer) arrive within
        # the pulse and raise its trailing lobe by 4-7 % (to +7 % at 4 m, +10 % at 8 m); with
        # the bottom at 16 m and 8 m margins the main lobes are all +3..+4 %.
        assert 0.0 < row["peak_error"] < 0.05
        # At 4 m the exact pulse has two lobes of opposite sign within 4 % of each other
        # (0.215 s and 0.2575 s), and the echo makes the FE's second one the larger:
        # "t_peak_fe_s" is then that lobe's time, not a 0.04 s delay. Whatever it is, it
        # must be the time of an exact lobe of the same sign within 10 % of the peak.
        m = int(np.argmin(np.abs(t - row["t_peak_fe_s"])))
        lobe = np.flatnonzero(np.abs(t - t[m]) <= dt * (1 + 1e-9))
        assert np.max(np.sign(fe[m]) * ex[lobe]) >= 0.9 * abs(ex[j]), row


def test_verify_lamb_text_says_reflection_not_measured(monkeypatch, capsys):
    """The table printed without --json: a reflection that was not measured (None, the
    record ends before the echo window) reads "not measured (record too short)", a
    measured one its percentage."""
    import argparse

    import highfi.verify
    from highfi.cli_ground import run_verify_lamb

    def row(r, refl):
        return {"distance_m": r, "peak_fe_m_s": 1.02e-4, "peak_exact_m_s": 1e-4,
                "peak_error": 0.02, "t_peak_fe_s": 0.2, "t_peak_exact_s": 0.2,
                "correlation": 0.999, "boundary_reflection": refl}

    fake = {"n_dofs": 10, "h_m": 0.5, "dt_s": 0.0025, "f_max_hz": 20.0,
            "elements_per_shear_wavelength_at_f_max": 10.0,
            "distances": [row(4.0, None), row(8.0, 0.0123)],
            "max_abs_peak_error": 0.02, "min_correlation": 0.999,
            "max_boundary_reflection": 0.0123}
    monkeypatch.setattr(highfi.verify, "lamb_check", lambda *a, **k: fake)
    args = argparse.Namespace(quick=True, h_m=None, out=None, json=False)
    assert run_verify_lamb(args) == 0
    lines = capsys.readouterr().out.splitlines()
    r4 = next(x for x in lines if x.split()[:1] == ["4"])
    r8 = next(x for x in lines if x.split()[:1] == ["8"])
    assert "not measured (record too short)" in r4 and "%" not in r4.split()[-1]
    assert "1.2%" in r8 and "not measured" not in r8


def test_verify_superposition_json():
    res = subprocess.run([sys.executable, "-m", "highfi.cli", "verify", "superposition",
                          "--json"], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    per = doc["max_rel_ppv_diff_per_component"]
    assert per["z"] < 0.01 and per["max"] < 0.01 and per["y"] < 0.03
    assert doc["max_rel_ppv_diff"] == max(per.values())


def test_full_lamb_check_uses_the_production_rule():
    """The full Lamb check takes its element size from the production rule (1/3 m for
    c_S = 100 m/s: 10 elements per shear wavelength at 30 Hz), its margins are absorbing,
    and its record is long enough for the echo of the y face to reach the nearest
    receiver (Rayleigh speed 92 m/s)."""
    from highfi.verify import LAMB_FULL, lamb_h_m

    assert abs(lamb_h_m() - 1 / 3) < 1e-12
    assert LAMB_FULL.h_m is None and LAMB_FULL.absorbing_beta_s > 0
    echo_path = 2 * (LAMB_FULL.extent_m + LAMB_FULL.margin_m) - min(LAMB_FULL.distances_m)
    assert LAMB_FULL.duration_s > 1.5 / LAMB_FULL.peak_frequency_hz + echo_path / (0.9194 * 100)


def test_verify_lamb_refuses_a_mesh_that_would_not_fit():
    """--h-m 0.25 on the full configuration is about 1.5 M DOF and 35 GiB: refused up
    front, with the estimate in the message, before any meshing."""
    res = subprocess.run([sys.executable, "-m", "highfi.cli", "verify", "lamb", "--h-m", "0.25"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "h_m = 0.25 m" in res.stderr and "GiB" in res.stderr
