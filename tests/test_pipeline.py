"""The full solver end to end on the small test mesh: document, determinism, methods."""

import json
import subprocess
import sys

import numpy as np
import pytest

from highfi.errors import InputError
from highfi.pipeline import run
from highfi.road import Hump
from highfi.scenario import Scenario

DEFAULT = Scenario(Hump.default("flat-top"), 30 / 3.6)


@pytest.fixture()
def data_env(green_data_dir, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(green_data_dir))
    return green_data_dir


def test_result_document(data_env):
    res = run(DEFAULT)
    doc = res.to_dict()
    assert doc["source"] == "highfi-green"
    assert doc["scenario"] == {"shape": "flat-top", "height_mm": 54.0, "length_m": 1.7,
                               "speed_kmh": 30.0, "tyre_factor": 1.0, "vehicle": "volvo-fl6",
                               "soil": "ducarne2017"}
    assert doc["distances_m"] == [2.0, 3.0, 4.0]
    for key in ("ppv_mm_s", "kbf_max_mm_s"):
        assert set(doc[key]) == {"x", "y", "z", "max"}
        for comp in ("x", "y", "z"):
            assert all(m >= c for m, c in zip(doc[key]["max"], doc[key][comp], strict=True))
        assert all(v > 0 for v in doc[key]["max"])
    # KB_F,max is an RMS-type value of a weighted signal: below the peak of that signal
    assert all(k < p for k, p in zip(doc["kbf_max_mm_s"]["z"], doc["ppv_mm_s"]["z"],
                                     strict=True))
    assert "in_domain" not in doc and "uncertainty" not in doc
    assert Scenario.from_dict(doc["scenario"]) == DEFAULT
    json.dumps(doc)


def test_deterministic_bit_for_bit(data_env):
    a, b = run(DEFAULT), run(DEFAULT)
    for key in ("x", "y", "z", "max"):
        assert np.array_equal(a.ppv_m_s[key], b.ppv_m_s[key])
        assert np.array_equal(a.kbf_max_m_s[key], b.kbf_max_m_s[key])


def test_histories(data_env):
    res = run(DEFAULT, histories_at_m=[3])
    h = res.histories
    assert h.velocity_m_s.shape == (3, 1, h.t_s.size)
    # full-rate samples (20 per period of f_max) read the band-limited peak within 1 %
    sampled_peak = np.max(np.abs(h.velocity_m_s[2, 0]))
    assert sampled_peak == pytest.approx(res.ppv_m_s["z"][1], rel=0.01)
    assert sampled_peak <= res.ppv_m_s["z"][1] * (1 + 1e-9)
    with pytest.raises(InputError, match="distance"):
        run(DEFAULT, histories_at_m=[30])


def test_green_equals_direct_for_vertical_and_max(test_green):
    """Same loads, same mesh: superposition against the direct moving-load FE run.

    Measured on this 6 m path test mesh: z and "max" within 0.4 %, y within 2.5 %. The
    x component (10 x smaller than z here) is not translation invariant on so small a box:
    with near-incompressible deep layers the long P waves make the x motion depend on where
    the source sits relative to the absorbing faces (docs/ground.md); it is not asserted."""
    green = run(DEFAULT, "green", green=test_green)
    direct = run(DEFAULT, "direct", green=test_green)
    for comp, tol in (("z", 0.01), ("max", 0.01), ("y", 0.03)):
        rel = np.abs(green.ppv_m_s[comp] / direct.ppv_m_s[comp] - 1)
        assert rel.max() < tol, (comp, rel)
        relk = np.abs(green.kbf_max_m_s[comp] / direct.kbf_max_m_s[comp] - 1)
        assert relk.max() < tol, (comp, relk)
    assert direct.source == "highfi-direct"


def test_green_equals_direct_when_the_record_ends_with_loads_on_the_path(test_green):
    """A slow crossing whose record stops with the rear axle on the path (as every crossing
    below about 21 km/h does on the production path, |x| <= 12 m): the band-limited
    superposition of the pipeline against the direct FE run of the same cut-off loads.

    Truncating the spectrum of a force history that stops abruptly rang back into the end
    of the record: y and z PPV came out 27 and 8 times the direct run's here. The exact
    convolution is causal and does not. Measured now: z 1.1 %, y 4.1 %, the same as the
    whole 10 km/h record, which ends with the loads gone (the translation error of this
    6 m path box grows at low speed: 0.4 % / 2.5 % at 30 km/h); x is not asserted, as in
    the test above."""
    from dataclasses import replace

    from highfi import pipeline
    from highfi.green import superpose, tapered_axle_forces

    gf = test_green
    loads = pipeline.scenario_loads(Scenario(Hump.default("half-sine"), 10 / 3.6), gf)
    k = int(np.searchsorted(loads.x_m[1], 0.0))  # stop with the rear axle at x = 0
    cut = replace(loads, t_s=loads.t_s[:k], x_m=loads.x_m[:, :k],
                  force_n=loads.force_n[:, :k], q=loads.q[:, :k], road_m=loads.road_m[:, :k])
    forces = tapered_axle_forces(cut.x_m, cut.force_n, gf.meta["spec"]["mesh"]["x_range_m"][1],
                                 gf.taper_m)
    assert forces[1, -1] > 0.5 * forces[1].max()  # the rear axle is on the path at the end

    def indicators(v):
        v = pipeline.postprocess(v, gf.dt_s, gf.f_max_hz)
        return pipeline.indicators_from_velocity(*pipeline.decimated(v, gf.dt_s, gf.f_max_hz))

    green = indicators(superpose(gf, cut.x_m, forces, pipeline.F_CUT_FACTOR * gf.f_max_hz))
    direct = indicators(pipeline._direct_velocity(gf, cut, forces, None))
    for comp, tol in (("z", 0.02), ("y", 0.05)):
        for g, d in zip(green, direct, strict=True):  # PPV, then KB_F,max
            rel = np.abs(g[comp] / d[comp] - 1)
            assert rel.max() < tol, (comp, rel)


def test_x_by_reciprocity_equals_direct():
    """With the x kernel from the reciprocal runs (one unit x force per receiver, z velocity
    along the wheel track) the superposition reproduces the direct run's x component too,
    where translation misses it by tens of per cent on this small box (measured: 1e-4
    against 0.77). What is left is the record length and band limit of the superposition."""
    from dataclasses import replace

    from highfi.green import TEST_GREEN, compute_green_function
    from highfi.soil import DUCARNE2017

    gf = compute_green_function(DUCARNE2017, replace(TEST_GREEN, x_by_reciprocity=True))
    assert gf.meta["x_component"] == "reciprocity" and gf.meta["timings_s"]["x_rhs"] == 3
    green = run(DEFAULT, "green", green=gf)
    direct = run(DEFAULT, "direct", green=gf)
    for key in ("ppv_m_s", "kbf_max_m_s"):
        rel = np.abs(getattr(green, key)["x"] / getattr(direct, key)["x"] - 1)
        assert rel.max() < 2e-3, (key, rel)


def test_dynamic_load_raises_vibration(data_env):
    """The hump's dynamic loads dominate the quasi-static passage of the axle weights."""
    flat = Scenario(Hump("half-sine", 0.001, 8.0), 30 / 3.6)  # a 1 mm, 8 m bump: nearly flat
    low = run(flat).ppv_m_s["max"]
    hump = run(DEFAULT).ppv_m_s["max"]
    assert np.all(hump > 2 * low)


def test_linear_vehicle_matches_until_a_wheel_lifts_off(data_env):
    """A 50 mm half-sine at 30 km/h keeps both wheels on the road (lowest contact force 45 %
    of the static one): the linear vehicle gives the same indicators, to the accuracy of
    its frequency-domain solution (seen: 2e-4). A 150 mm plateau at 50 km/h lifts a
    wheel, and the tyre that may pull gives other ones."""
    gentle = Scenario(Hump("half-sine", 0.05, 3.6), 30 / 3.6)
    same, lin = run(gentle), run(gentle, linear_vehicle=True)
    assert lin.source == "highfi-green-linear-vehicle"
    for key in ("x", "y", "z", "max"):
        np.testing.assert_allclose(lin.ppv_m_s[key], same.ppv_m_s[key], rtol=1e-3)
        np.testing.assert_allclose(lin.kbf_max_m_s[key], same.kbf_max_m_s[key], rtol=1e-3)
    jump = Scenario(Hump("flat-top", 0.15, 1.7), 50 / 3.6)
    a, b = run(jump).ppv_m_s["max"], run(jump, linear_vehicle=True).ppv_m_s["max"]
    assert np.abs(b / a - 1).max() > 0.1  # seen: 26 % at 2 m on the test mesh


def test_unknown_soil_is_explained(data_env):
    with pytest.raises(InputError, match="no Green's functions.*highfi green"):
        run(Scenario(Hump.default("watts"), 8.0, soil="clay-site"))


def test_cli_run_json_and_bad_input(data_env, tmp_path):
    env = {"HUMPVIB_DATA_DIR": str(data_env), "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-m", "highfi.cli", "run", "--json", "--plot",
                          str(tmp_path / "p.png"), "--history", "3", "--history-plot",
                          str(tmp_path / "h.png")], capture_output=True, text=True, env=env,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["source"] == "highfi-green" and len(doc["distances_m"]) == 3
    assert (tmp_path / "p.png").stat().st_size > 1000
    assert (tmp_path / "h.png").stat().st_size > 1000
    bad = subprocess.run([sys.executable, "-m", "highfi.cli", "run", "--speed-kmh", "-5"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 2 and "--speed-kmh" in bad.stderr and "Traceback" not in bad.stderr
    nosoil = subprocess.run([sys.executable, "-m", "highfi.cli", "run", "--soil", "peat"],
                            capture_output=True, text=True, env=env, timeout=120)
    assert nosoil.returncode == 2 and "highfi green --soil peat" in nosoil.stderr
    flags = ["--shape", "watts", "--height-mm", "100", "--length-m", "3.6", "--speed-kmh", "30"]
    docs = {}
    for spreading in ("linear", "cubic"):
        r = subprocess.run([sys.executable, "-m", "highfi.cli", "run", *flags, "--json",
                            "--spreading", spreading], capture_output=True, text=True,
                           env=env, timeout=300)
        assert r.returncode == 0, r.stderr
        docs[spreading] = np.array(json.loads(r.stdout)["ppv_mm_s"]["max"])
        ref = run(Scenario(Hump("watts", 0.1, 3.6), 30 / 3.6),
                  green=str(data_env / "green" / "ducarne2017" / "green.npz"),
                  spreading=spreading)
        np.testing.assert_allclose(docs[spreading], 1e3 * ref.ppv_m_s["max"], rtol=1e-4)
    assert np.abs(docs["cubic"] / docs["linear"] - 1).max() > 1e-3  # the flag does something
    # the default integrator is foh from 0.4.0; --integrator dop853 is 0.3.0's default
    scenario = Scenario(Hump("watts", 0.1, 3.6), 30 / 3.6)
    green = str(data_env / "green" / "ducarne2017" / "green.npz")
    foh = run(scenario, green=green, integrator="foh").ppv_m_s["max"]
    np.testing.assert_array_equal(run(scenario, green=green).ppv_m_s["max"], foh)
    r = subprocess.run([sys.executable, "-m", "highfi.cli", "run", *flags, "--json",
                        "--integrator", "dop853"], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    dop = np.array(json.loads(r.stdout)["ppv_mm_s"]["max"])
    ref = run(scenario, green=green, integrator="dop853")
    np.testing.assert_allclose(dop, 1e3 * ref.ppv_m_s["max"], rtol=1e-4)
    # the two integrators solve the same model: within the DOP853 run's tolerance
    assert 0 < np.abs(dop / docs["cubic"] - 1).max() < 2e-3
