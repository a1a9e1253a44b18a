"""The verification commands: Lamb's problem (quick) and superposition (small mesh)."""

import json
import subprocess
import sys

import numpy as np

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
    # coarse quick mesh (h = 0.5 m, 8 Hz Ricker, faces 1-5 m beyond the receivers)
    assert summary["max_abs_peak_error"] < 0.10
    assert summary["min_correlation"] > 0.98
    assert (tmp_path / "lamb.png").stat().st_size > 1000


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
