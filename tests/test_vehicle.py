"""Vehicle model against hand-built matrices, conservation laws and kinematics."""

import math
import os
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import eigh

from highfi.errors import InputError
from highfi.road import Hump
from highfi.vehicle import (
    CITY_BUS,
    VOLVO_FL6,
    G,
    damped_modes,
    get_vehicle,
    linearised_frequencies_hz,
    mechanical_energy_j,
    simulate,
    simulate_linear,
)

FLAT_TOP = Hump.default("flat-top")
KMH = 1 / 3.6


def hand_built_m_k():
    """Independent check: M and K of the FL6 (Table 1, a = 3 m, b = 2 m) written out by hand
    for q = [z_b, theta, z_f, z_r]."""
    a, b = 3.0, 2.0
    ksf, ksr, ktf, ktr = 0.32e6, 0.61e6, 1.50e6, 3.00e6
    m = np.diag([9000.0, 35_000.0, 400.0, 600.0])
    k = np.array([
        [ksf + ksr, a * ksf - b * ksr, -ksf, -ksr],
        [a * ksf - b * ksr, a * a * ksf + b * b * ksr, -a * ksf, b * ksr],
        [-ksf, -a * ksf, ksf + ktf, 0.0],
        [-ksr, b * ksr, 0.0, ksr + ktr],
    ])
    return m, k


def dynamic_amplitude(loads, axle=0):
    f = loads.force_n[axle]
    return float(np.max(np.abs(f - f[0])))


def test_static_axle_loads_sum_to_weight_and_follow_cg():
    front, rear = VOLVO_FL6.static_axle_loads_n
    assert front + rear == pytest.approx(10_000 * G)
    # CG 3.0 m behind the front axle of a 5.0 m wheelbase: 2/5 of the body on the front
    assert front == pytest.approx(9000 * G * 2 / 5 + 400 * G)
    assert front / (front + rear) == pytest.approx(0.40)
    loads = simulate(VOLVO_FL6, FLAT_TOP, 30 * KMH, front_at_hump_s=50.0, duration_s=1.0)
    np.testing.assert_allclose(loads.force_n.sum(axis=0), 10_000 * G, rtol=1e-12)


def test_natural_frequencies_match_hand_built_eigenproblem():
    """Independent check: M and K written out by hand for q = [z_b, theta, z_f, z_r]."""
    v = VOLVO_FL6
    M, K = hand_built_m_k()
    expected = np.sqrt(eigh(K, M, eigvals_only=True)) / (2 * math.pi)
    np.testing.assert_allclose(linearised_frequencies_hz(v), expected, rtol=1e-6)
    # body modes near 1.4-1.8 Hz, axle hop near 11-12 Hz: typical of a truck
    assert 1.0 < expected[0] < 2.0 and 10.0 < expected[2] < 13.0


def test_damped_modes_are_the_roots_of_the_hand_built_characteristic_equation():
    """lambda = -decay + i omega of each mode makes lambda^2 M + lambda C + K singular, with
    M, K and C (the dampers where the springs are, no tyre damping) written out by hand;
    without damping the modes are those of the undamped eigenproblem and do not decay."""
    a, b = 3.0, 2.0
    csf, csr = 10_050.0, 16_000.0
    m, k = hand_built_m_k()
    c = np.array([
        [csf + csr, a * csf - b * csr, -csf, -csr],
        [a * csf - b * csr, a * a * csf + b * b * csr, -a * csf, b * csr],
        [-csf, -a * csf, csf, 0.0],
        [-csr, b * csr, 0.0, csr],
    ])
    omega, decay = damped_modes(VOLVO_FL6)
    assert omega.shape == decay.shape == (4,) and np.all(np.diff(omega) > 0)
    assert np.all(decay > 0)
    for w, s in zip(omega, decay, strict=True):
        lam = -s + 1j * w
        sv = np.linalg.svd(lam**2 * m + lam * c + k, compute_uv=False)
        assert sv[-1] / sv[0] < 1e-12
    # a damping ratio of 0.1-0.2 for body and wheel hop: a damped truck, not an overdamped one
    zeta = decay / np.hypot(omega, decay)
    assert np.all((0.05 < zeta) & (zeta < 0.3))
    w0, s0 = damped_modes(VOLVO_FL6.without_damping())
    np.testing.assert_allclose(w0, np.sqrt(eigh(k, m, eigvals_only=True)), rtol=1e-10)
    np.testing.assert_allclose(s0, 0.0, atol=1e-9 * w0.max())
    # a stiffer tyre raises the wheel hop (about as the square root), hardly the body modes
    w5, _ = damped_modes(VOLVO_FL6.with_tyre_factor(5.0))
    assert w5[2] > 1.9 * omega[2] and w5[0] < 1.1 * omega[0]


def test_free_vibration_frequency_in_time_domain():
    """The simulated undamped free vibration contains the eigenfrequencies: a disturbance
    along one mode vector oscillates at that mode's frequency only."""
    v = VOLVO_FL6.without_damping()
    M, K = hand_built_m_k()
    w2, modes = eigh(K, M)
    mode = modes[:, 0] / np.max(np.abs(modes[:, 0])) * 0.005
    loads = simulate(v, FLAT_TOP, 10 * KMH, front_at_hump_s=100.0, duration_s=4.0,
                     q0=np.concatenate([mode, np.zeros(4)]), rtol=1e-10, integrator="dop853")
    t = loads.t_s
    expected = mode[:, None] * np.cos(np.sqrt(w2[0]) * t)[None, :]
    np.testing.assert_allclose(loads.q, expected, atol=1e-7)


def test_energy_conserved_without_damping():
    v = VOLVO_FL6.without_damping()
    q0 = np.array([0.01, 0.002, -0.004, 0.003, 0.0, 0.0, 0.05, 0.0])
    loads = simulate(v, FLAT_TOP, 30 * KMH, front_at_hump_s=100.0, duration_s=5.0, q0=q0,
                     dt_s=0.001, rtol=1e-10, integrator="dop853")
    assert loads.force_n.min() > 0  # no lift-off: energy formula applies
    dq = np.gradient(loads.q, loads.t_s, axis=1, edge_order=2)
    e = mechanical_energy_j(v, loads.q, dq)[5:-5]
    assert e[0] > 10.0
    assert np.ptp(e) / e[0] < 1e-3  # limited by the finite-difference velocity
    # and with damping the energy decays
    damped = simulate(VOLVO_FL6, FLAT_TOP, 30 * KMH, front_at_hump_s=100.0, duration_s=5.0,
                      q0=q0, dt_s=0.001)
    dq_d = np.gradient(damped.q, damped.t_s, axis=1, edge_order=2)
    e_d = mechanical_energy_j(VOLVO_FL6, damped.q, dq_d)
    assert e_d[-10] < 0.2 * e_d[10]


@pytest.mark.parametrize("speed_kmh", [20.0, 30.0, 50.0])
def test_rear_event_lags_by_wheelbase_over_speed(speed_kmh):
    """Event onset: the first time an axle's force departs from its static value by 30 %
    (the pitch coupling moves the other axle's force by less than that)."""
    loads = simulate(VOLVO_FL6, FLAT_TOP, speed_kmh * KMH, dt_s=0.001)
    dev = np.abs(loads.force_n / loads.force_n[:, :1] - 1.0)
    t_front, t_rear = (loads.t_s[np.argmax(dev[i] > 0.3)] for i in (0, 1))
    assert t_front > 0.5
    lag = 5.0 / (speed_kmh * KMH)
    assert t_rear - t_front == pytest.approx(lag, abs=0.03)
    if speed_kmh == 30.0:
        assert lag == pytest.approx(0.6)
    # kinematics: positions differ by the wheelbase at every instant
    np.testing.assert_allclose(loads.x_m[0] - loads.x_m[1], 5.0)
    np.testing.assert_allclose(np.diff(loads.x_m[0]), speed_kmh * KMH * 0.001, rtol=1e-9)


def test_dynamic_load_grows_with_height_and_speed_and_falls_with_length():
    for shape in ("flat-top", "half-sine", "watts"):
        h0, l0 = Hump.default(shape).height_m, Hump.default(shape).length_m
        by_h = [dynamic_amplitude(simulate(VOLVO_FL6, Hump(shape, h, l0), 30 * KMH))
                for h in (0.5 * h0, h0, 2 * h0)]
        by_v = [dynamic_amplitude(simulate(VOLVO_FL6, Hump(shape, h0, l0), s * KMH))
                for s in (15.0, 30.0, 60.0)]
        by_l = [dynamic_amplitude(simulate(VOLVO_FL6, Hump(shape, h0, ln), 30 * KMH))
                for ln in (l0, 2 * l0, 4 * l0)]
        assert np.all(np.diff(by_h) > 0), (shape, by_h)
        assert np.all(np.diff(by_v) > 0), (shape, by_v)
        assert np.all(np.diff(by_l) < 0), (shape, by_l)


def test_forces_never_pull_and_wheel_can_lift():
    loads = simulate(VOLVO_FL6, Hump("flat-top", 0.1, 1.7), 60 * KMH)
    assert loads.force_n.min() == 0.0  # lift-off happens on a 100 mm plateau at 60 km/h
    assert np.all(loads.force_n >= 0)


@pytest.mark.parametrize("shape, h, length, kmh, tf", [
    ("flat-top", 0.05, 2.0, 20, 1.0), ("half-sine", 0.08, 4.0, 40, 2.0),
    ("watts", 0.06, 3.6, 25, 3.0)])
def test_linear_model_in_the_frequency_domain_equals_the_time_integration(shape, h, length,
                                                                          kmh, tf):
    """Two independent solutions of the same equations while both wheels keep contact:
    DOP853 time stepping (simulate) and the complex frequency response of M, C, K
    (simulate_linear)."""
    hump = Hump(shape, h, length)
    kw = dict(tyre_factor=tf, duration_s=5.0, dt_s=0.002, front_at_hump_s=1.5)
    ode = simulate(VOLVO_FL6, hump, kmh * KMH, **kw)
    lin = simulate_linear(VOLVO_FL6, hump, kmh * KMH, **kw)
    static = np.asarray(VOLVO_FL6.static_axle_loads_n)[:, None]
    assert ode.force_n.min() > 0.2 * static.min()  # no lift-off: the models are the same
    dyn = np.abs(ode.force_n - static).max()
    assert np.abs(lin.force_n - ode.force_n).max() < 5e-4 * dyn   # seen: 3e-5 to 1e-4
    assert np.abs(lin.q - ode.q).max() < 2e-4 * np.abs(ode.q).max()  # seen: 2e-6 to 1.5e-5
    np.testing.assert_array_equal(lin.road_m, ode.road_m)


def test_linear_model_pulls_where_the_wheel_lifts_off():
    hump = Hump("flat-top", 0.1, 1.7)
    ode = simulate(VOLVO_FL6, hump, 60 * KMH)
    lin = simulate_linear(VOLVO_FL6, hump, 60 * KMH)
    assert ode.force_n.min() == 0.0 and lin.force_n.min() < 0.0
    # before the front wheel reaches the hump both are at rest in static equilibrium
    before = lin.x_m[0] < -2.0
    np.testing.assert_allclose(lin.force_n[:, before], ode.force_n[:, before], rtol=1e-6)


def test_slow_crawl_is_quasi_static():
    """At walking pace over a long smooth hump the dynamic part vanishes."""
    loads = simulate(VOLVO_FL6, Hump("half-sine", 0.05, 8.0), 2 * KMH, duration_s=40.0,
                     front_at_hump_s=10.0)
    assert loads.force_n[0, 0] == pytest.approx(VOLVO_FL6.static_axle_loads_n[0])
    assert dynamic_amplitude(loads) / loads.force_n[0, 0] < 0.01


def test_radial_and_point_contact_agree_on_a_long_smooth_hump():
    hump = Hump("half-sine", 0.05, 6.0)
    rad = simulate(VOLVO_FL6, hump, 30 * KMH, contact="radial")
    pnt = simulate(VOLVO_FL6, hump, 30 * KMH, contact="point")
    assert dynamic_amplitude(rad) == pytest.approx(dynamic_amplitude(pnt), rel=0.03)
    # on the short flat-top the envelope matters: point contact overestimates the impact
    rad = simulate(VOLVO_FL6, FLAT_TOP, 30 * KMH, contact="radial")
    pnt = simulate(VOLVO_FL6, FLAT_TOP, 30 * KMH, contact="point")
    assert dynamic_amplitude(pnt) > 1.05 * dynamic_amplitude(rad)


def test_tyre_factor_scales_tyre_stiffness_only():
    v5 = VOLVO_FL6.with_tyre_factor(5)
    assert v5.front.tyre_stiffness_n_m == 7.5e6 and v5.rear.tyre_stiffness_n_m == 15e6
    assert v5.front.suspension_stiffness_n_m == VOLVO_FL6.front.suspension_stiffness_n_m
    a1 = dynamic_amplitude(simulate(VOLVO_FL6, FLAT_TOP, 30 * KMH))
    a5 = dynamic_amplitude(simulate(VOLVO_FL6, FLAT_TOP, 30 * KMH, tyre_factor=5))
    assert a5 > a1


def test_presets_are_data():
    assert get_vehicle("city-bus") is CITY_BUS
    assert sum(CITY_BUS.static_axle_loads_n) == pytest.approx(CITY_BUS.total_mass_kg * G)
    heavier = replace(VOLVO_FL6, body_mass_kg=12_000.0)
    assert sum(heavier.static_axle_loads_n) == pytest.approx(13_000 * G)


@pytest.mark.parametrize(
    "call, words",
    [
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, 0.0), ["speed", "0", "m/s", "allowed range"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, -5.0), ["speed", "-5"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, math.nan), ["speed", "nan"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, 1e4), ["speed", "10000", "40"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, 8.0, tyre_factor=0), ["tyre factor", "0"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, 8.0, tyre_factor=-1), ["tyre factor", "-1"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, 8.0, tyre_factor=math.inf), ["tyre factor"]),
        (lambda: simulate(VOLVO_FL6, FLAT_TOP, 8.0, dt_s=0), ["dt", "0", "s"]),
        (lambda: simulate(VOLVO_FL6, Hump("watts", 0.02, 0.25), 8.0),
         ["hump length", "0.25", "contact length"]),
        (lambda: get_vehicle("tractor"), ["vehicle", "tractor", "volvo-fl6"]),
    ],
)
def test_bad_input_messages(call, words):
    with pytest.raises(InputError) as err:
        call()
    for w in words:
        assert w in str(err.value)


def test_coarse_output_grid_with_short_obstacle_segment():
    """An obstacle crossed between two output samples (regression: the segment had no
    output sample to fill). Coarse output equals the fine one at the common instants."""
    hump = Hump("half-sine", 0.05, 0.6)
    coarse = simulate(VOLVO_FL6, hump, 35.0, dt_s=0.05, duration_s=2.0, front_at_hump_s=0.52)
    fine = simulate(VOLVO_FL6, hump, 35.0, dt_s=0.001, duration_s=2.0, front_at_hump_s=0.52)
    np.testing.assert_allclose(coarse.force_n, fine.force_n[:, ::50], rtol=1e-3, atol=50.0)


# ------------------------------------------------------------- the "foh" integrator

@pytest.mark.parametrize("shape, h, length, kmh, tf", [
    ("flat-top", 0.05, 2.0, 20, 1.0), ("half-sine", 0.08, 4.0, 40, 2.0),
    ("watts", 0.06, 3.6, 25, 3.0)])
def test_foh_integrator_equals_the_frequency_domain_solution_in_contact(shape, h, length,
                                                                        kmh, tf):
    """While both wheels keep contact the piecewise-linear model is linear: the mode-by-mode
    exact integration and the complex frequency response solve it independently."""
    hump = Hump(shape, h, length)
    kw = dict(tyre_factor=tf, duration_s=5.0, dt_s=0.002, front_at_hump_s=1.5)
    foh = simulate(VOLVO_FL6, hump, kmh * KMH, integrator="foh", **kw)
    lin = simulate_linear(VOLVO_FL6, hump, kmh * KMH, **kw)
    static = np.asarray(VOLVO_FL6.static_axle_loads_n)[:, None]
    assert foh.force_n.min() > 0.2 * static.min()
    dyn = np.abs(foh.force_n - static).max()
    assert np.abs(lin.force_n - foh.force_n).max() < 2e-4 * dyn   # seen: 1.2e-5 to 6.5e-5
    assert np.abs(lin.q - foh.q).max() < 5e-5 * np.abs(foh.q).max()  # seen: 1e-6 to 1e-5
    np.testing.assert_array_equal(lin.road_m, foh.road_m)


def test_foh_free_vibration_is_the_mode_shape_times_a_cosine():
    """On the flat road the input is constant, so the foh steps are exact: an undamped
    disturbance along a mode vector is that vector times cos(omega t) to rounding."""
    v = VOLVO_FL6.without_damping()
    m, k = hand_built_m_k()
    w2, modes = eigh(k, m)
    for j in (0, 3):  # the slowest body mode and the fastest axle hop
        mode = modes[:, j] / np.max(np.abs(modes[:, j])) * 0.005
        loads = simulate(v, FLAT_TOP, 10 * KMH, front_at_hump_s=100.0, duration_s=4.0,
                         q0=np.concatenate([mode, np.zeros(4)]), integrator="foh")
        expected = mode[:, None] * np.cos(np.sqrt(w2[j]) * loads.t_s)[None, :]
        np.testing.assert_allclose(loads.q, expected, atol=1e-11)


@pytest.mark.parametrize("hump, kmh, tf", [
    (Hump("half-sine", 0.126, 2.83), 20.5, 3.78),  # the rear wheel just flies (grazing)
    (Hump("watts", 0.192, 3.65), 22.9, 3.84)])     # one wheel flies twice
def test_foh_converges_at_second_order_where_a_wheel_lifts_off(monkeypatch, hump, kmh, tf):
    """Against DOP853 at rtol 1e-11: the foh error comes from sampling the profile input
    every sub-step, so it falls as the square of the sub-step; at the default sub-step it
    is below the production DOP853 run's (rtol 1e-5)."""
    import highfi.vehicle as hv

    kw = dict(tyre_factor=tf, duration_s=4.0, dt_s=0.002, front_at_hump_s=1.0)
    ref = simulate(VOLVO_FL6, hump, kmh * KMH, rtol=1e-11, integrator="dop853", **kw)
    assert ref.force_n.min() == 0.0  # a wheel lifts off
    static = max(VOLVO_FL6.static_axle_loads_n)
    err = {}
    for n in (2, 4, 8):
        monkeypatch.setattr(hv, "FOH_SUBSTEPS_PER_CELL", n)
        foh = simulate(VOLVO_FL6, hump, kmh * KMH, integrator="foh", **kw)
        err[n] = np.abs(foh.force_n - ref.force_n).max() / static
        assert foh.force_n.min() == 0.0 and np.all(foh.force_n >= 0)
    rates = [math.log2(err[2] / err[4]), math.log2(err[4] / err[8])]
    assert min(rates) > 1.5, rates  # seen: 1.6-2.0
    dop = simulate(VOLVO_FL6, hump, kmh * KMH, integrator="dop853", **kw)
    assert err[8] < 0.5 * np.abs(dop.force_n - ref.force_n).max() / static  # seen: 0.06-0.2


def test_unknown_integrator_is_refused():
    with pytest.raises(InputError, match="integrator.*rk4.*dop853"):
        simulate(VOLVO_FL6, FLAT_TOP, 8.0, integrator="rk4")
    # a tolerance asks for the adaptive integrator: the exact default does not take one
    with pytest.raises(InputError, match="rtol = 1e-08 is a tolerance of the dop853 "
                                         "integrator; integrator = 'foh'"):
        simulate(VOLVO_FL6, FLAT_TOP, 8.0, rtol=1e-8)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: no second BLAS thread")
def test_the_crossing_does_not_depend_on_the_callers_blas_threads():
    """The vehicle stage runs on one BLAS thread (highfi.blas): the same loads, bit for bit,
    whether the caller allows one BLAS thread or two (scipy's matrix exponential rounds
    otherwise with two), also when asked for from other Python threads side by side (as
    the app's pages do); and the caller's setting is back afterwards."""
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return {lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"}

    def crossing(_=None):
        return simulate(VOLVO_FL6, Hump("half-sine", 0.15, 3.0), 60 * KMH,
                        tyre_factor=4.0).force_n  # a wheel lifts off: more modes

    with threadpool_limits(1):
        one = crossing()
    with threadpool_limits(2):
        two = crossing()
        assert blas_threads() == {2}
    assert np.array_equal(one, two)
    before = blas_threads()
    with ThreadPoolExecutor(3) as ex:
        side_by_side = list(ex.map(crossing, range(6)))
    assert blas_threads() == before
    assert all(np.array_equal(one, b) for b in side_by_side)
