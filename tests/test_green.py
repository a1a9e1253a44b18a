"""Green's functions: superposition against direct FE runs on the same mesh, storage."""

import json
import zipfile

import numpy as np
import pytest

from highfi.errors import InputError
from highfi.green import (
    TEST_GREEN,
    load_green,
    path_nodal_forces,
    save_green,
    superpose,
    taper_weights,
    tapered_axle_forces,
)
from highfi.ground import (
    direct_moving_load,
    keys_cubic,
    model_from_mesh,
    spreading_weights,
    wheel_track_loads,
)
from highfi.mesh import build_mesh
from highfi.soil import DUCARNE2017


@pytest.fixture(scope="module")
def half_model():
    return model_from_mesh(build_mesh(DUCARNE2017, TEST_GREEN.mesh), mass=TEST_GREEN.mass)


def test_fixed_load_superposition_is_exact(test_green, half_model):
    """A load history on the Green's function's own node needs no translation:
    superposition must equal the direct FE run to round-off in every component (checks
    the time alignment, the half-model factor 1/2 and the quarter-model reduction)."""
    dt = test_green.dt_s
    nt = 120
    t = np.arange(nt) * dt
    force = np.where(t > 0.02, 4e4 * np.sin(2 * np.pi * 3 * t) ** 2, 0.0)[None]
    x = np.zeros((1, nt))
    v = direct_moving_load(half_model, t, x, force, 1.0, test_green.distances_m).velocity_m_s
    sup = superpose(test_green, x, force)
    np.testing.assert_allclose(sup[1:], v[1:], rtol=0, atol=1e-9 * np.abs(v).max())
    assert np.abs(v[0]).max() < 1e-12 * np.abs(v).max()  # x = 0 is a symmetry plane
    assert np.abs(sup[0]).max() == 0.0


def test_kernel_spectrum_is_the_transform_of_every_path_node(test_green, monkeypatch):
    """kernel_spectrum transforms only the stored nodes and indexes the spectra: it must
    equal, bit for bit, the rFFT of G(-x_j) built node by node (the x component flips sign
    for x_j > 0), and its cache must give the same numbers, read-only, stay within its byte
    budget, and make room by dropping the spectrum used least often."""
    import dataclasses
    import pickle

    import scipy.fft as sfft

    import highfi.green as green

    vel, n_xi = test_green.velocity, test_green.xi_m.size
    kern = np.empty(vel.shape[:2] + (2 * n_xi - 1, vel.shape[-1]))
    for j in range(2 * n_xi - 1):
        k = abs(j - (n_xi - 1))
        kern[:, :, j] = vel[:, :, k]
        if j >= n_xi:
            kern[0, :, j] = -vel[0, :, k]

    def direct(n_fft, n_freq):
        return sfft.rfft(kern, n=n_fft, axis=-1)[..., :n_freq]

    gf = dataclasses.replace(test_green)  # a cache of its own
    assert gf._spectra == {} and gf._spectra is not test_green._spectra
    monkeypatch.setattr(green, "KERNEL_CACHE_BYTES", 2.5 * direct(512, 40).nbytes)
    keys = [(512, 40), (600, 60), (512, 40), (700, 45), (512, 40), (700, 45), (800, 50)]
    for n_fft, n_freq in keys:
        spec = gf.kernel_spectrum(n_fft, n_freq)
        assert spec.flags.c_contiguous and not spec.flags.writeable
        assert np.array_equal(spec, direct(n_fft, n_freq))
        assert sum(a.nbytes for a, _ in gf._spectra.values()) <= green.KERNEL_CACHE_BYTES
    # (700, 45) evicted (600, 60), used once; (800, 50) then evicted (700, 45), used twice,
    # and kept (512, 40), used three times, though it was the least recently used
    assert list(gf._spectra) == [(512, 40), (800, 50)]
    assert gf.kernel_spectrum(512, 40) is gf.kernel_spectrum(512, 40)
    # a spectrum larger than the budget (every frequency) is returned, not kept
    spec = gf.kernel_spectrum(600, None)
    assert np.array_equal(spec, direct(600, None))
    assert list(gf._spectra) == [(800, 50), (512, 40)]
    # a pickled Green's function (sent to a worker) leaves its cache behind
    back = pickle.loads(pickle.dumps(gf))
    assert back._spectra == {} and len(gf._spectra) == 2
    assert np.array_equal(back.velocity, gf.velocity) and back.meta == gf.meta


def test_mirrored_node_is_exact(test_green, half_model):
    """A load at -x_j and its mirror +x_j give mirror responses at x = 0: u_x flips sign,
    u_y and u_z do not; the superposition uses that symmetry, so it must hold in the FE."""
    dt = test_green.dt_s
    nt = 80
    t = np.arange(nt) * dt
    force = np.where(t > 0.02, 3e4 * np.sin(2 * np.pi * 4 * t) ** 2, 0.0)[None]
    vm = direct_moving_load(half_model, t, np.full((1, nt), -2.0), force, 1.0,
                            test_green.distances_m).velocity_m_s
    vp = direct_moving_load(half_model, t, np.full((1, nt), 2.0), force, 1.0,
                            test_green.distances_m).velocity_m_s
    scale = np.abs(vm).max()
    np.testing.assert_allclose(vp[0], -vm[0], atol=1e-9 * scale)
    np.testing.assert_allclose(vp[1:], vm[1:], atol=1e-9 * scale)
    sm = superpose(test_green, np.full((1, nt), -2.0), force)
    sp_ = superpose(test_green, np.full((1, nt), 2.0), force)
    np.testing.assert_allclose(sp_[0], -sm[0], atol=1e-12 * scale)
    np.testing.assert_allclose(sp_[1:], sm[1:], atol=1e-12 * scale)


@pytest.mark.parametrize("spreading", ["cubic", "linear"])
def test_nodal_forces_match_the_direct_runs_spreading(test_green, half_model, spreading):
    xn = test_green.path_x_m
    x = np.array([[-2.3, 0.0, 0.7, 2.99]])
    f = np.array([[1000.0, 2000.0, 3000.0, 500.0]])
    ours = path_nodal_forces(xn, x, f, spreading)
    theirs = wheel_track_loads(half_model, x, f, 1.0, spreading=spreading,
                               line_range_m=(xn[0], xn[-1]))
    nodes, x_line = half_model.mesh.wheel_track_line(1.0)
    zdofs = half_model.dofs(nodes, 2)
    for n in range(x.shape[1]):
        idx, val = theirs(n)
        full = np.zeros(half_model.n_dofs)
        np.add.at(full, idx, val)
        on_path = [int(np.argmin(np.abs(x_line - xj))) for xj in xn]
        np.testing.assert_allclose(full[zdofs[on_path]], ours[:, n], atol=1e-9)
    assert ours.sum() == pytest.approx(-0.5 * f.sum())  # F/2 per axle on the half model


@pytest.mark.parametrize("half, taper", [(12.0, 3.0), (3.0, 1.0)])
def test_taper_is_the_raised_cosine_with_zero_slope_at_its_ends(half, taper):
    """The taper (README "Load path": the loads enter and leave through a 3 m cosine
    taper; green.py: 1 for |x| <= P - taper, 0 beyond P, a cosine ramp between) against
    its closed form w = 1/2 - 1/2 cos(pi s), s = (P - |x|) / taper, at interior points,
    and its slope against w' = -(pi / (2 taper)) sin(pi s) sign(x): zero at both ends of
    the ramp, so the force history has no kink there. A linear ramp w = s has the same
    end values and midpoint but a slope of 1 / taper at the ends."""
    from highfi.green import PRODUCTION_GREEN

    assert (PRODUCTION_GREEN.path_half_length_m, PRODUCTION_GREEN.taper_m) == (12.0, 3.0)
    # interior of the ramp, both sides of the path, away from the nodes of a closed form
    s = np.array([0.05, 0.1, 0.25, 1 / 3, 0.6, 0.75, 0.9, 0.97])
    for sign in (-1.0, 1.0):
        x = sign * (half - s * taper)
        expected = 0.5 - 0.5 * np.cos(np.pi * s)  # 0.0062, 0.024, 0.146, 0.25, ...
        np.testing.assert_allclose(taper_weights(x, half, taper), expected, rtol=0,
                                   atol=1e-14)
        # slope by central differences (error (pi/T)^3 eps^2 / 12, below 1e-9 here)
        eps = 1e-5 * taper
        slope = (taper_weights(x + eps, half, taper) - taper_weights(x - eps, half, taper)) / (
            2 * eps)
        np.testing.assert_allclose(slope, -sign * np.pi / (2 * taper) * np.sin(np.pi * s),
                                   rtol=0, atol=1e-6 / taper)
    # flat outside the ramp, and zero slope at its two ends from inside: one-sided
    # difference over eps = 1e-3 taper is (pi^2 / 4) eps / taper^2 = 2.5e-3 / taper for
    # the cosine, 1 / taper for a linear ramp
    eps = 1e-3 * taper
    for sign in (-1.0, 1.0):
        inner, outer = sign * (half - taper), sign * half
        assert taper_weights(np.array([0.0, inner, 0.5 * inner]), half, taper).tolist() == [
            1.0, 1.0, 1.0]
        assert taper_weights(np.array([outer, outer + sign * eps, 2 * outer]), half,
                             taper).tolist() == [0.0, 0.0, 0.0]
        end_slopes = [(taper_weights(np.array([inner + sign * eps]), half, taper)[0] - 1.0),
                      taper_weights(np.array([outer - sign * eps]), half, taper)[0]]
        for d in end_slopes:
            assert abs(d) / eps < 3e-3 / taper, (half, taper, d / eps)
    forces = tapered_axle_forces(np.array([[-half - 0.5, 0.0, half - taper / 3]]),
                                 np.array([[1e4, 1e4, 1e4]]), half, taper)
    assert forces[0].tolist() == pytest.approx([0.0, 1e4, 1e4 * 0.25], abs=1e-9)  # s = 1/3


def test_save_load_roundtrip_and_atomicity(tmp_path, test_green):
    p = save_green(test_green, tmp_path / "g" / "green.npz")
    gf = load_green(p)
    np.testing.assert_array_equal(gf.velocity, test_green.velocity)
    assert gf.soil_id == "ducarne2017" and gf.dt_s == test_green.dt_s
    manifest = json.loads((p.parent / "manifest.json").read_text())
    assert manifest["format_version"] == 1 and len(manifest["sha256"]) == 64
    assert not list(p.parent.glob(".*tmp"))


def test_bad_green_files_are_refused(tmp_path, test_green):
    missing = tmp_path / "none.npz"
    with pytest.raises(InputError, match="does not exist"):
        load_green(missing)
    truncated = tmp_path / "trunc.npz"
    good = save_green(test_green, tmp_path / "good.npz")
    truncated.write_bytes(good.read_bytes()[:500])
    with pytest.raises(InputError, match="not a valid"):
        load_green(truncated)
    other = tmp_path / "other.npz"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(other, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item.startswith("meta_json"):
                import io

                arr = np.load(io.BytesIO(data))
                meta = json.loads(str(arr))
                meta["format_version"] = 99
                buf = io.BytesIO()
                np.save(buf, np.array(json.dumps(meta)))
                data = buf.getvalue()
            zout.writestr(item, data)
    with pytest.raises(InputError, match="format_version"):
        load_green(other)
    pickled = tmp_path / "pickle.npz"
    np.savez(pickled, velocity=np.array([object()], dtype=object))
    with pytest.raises(InputError, match="not a valid"):
        load_green(pickled)


def test_production_spec_follows_the_soil():
    """The production element size is the coarsest divisor of 1 m with >= 7 elements per
    shortest shear wavelength at 30 Hz: 1/2 m for the seed's soil (106 m/s), 1/3 m for a
    95 m/s top layer (1/2 m would give 6.3)."""
    from dataclasses import replace

    from highfi.green import PRODUCTION_GREEN, production_green
    from highfi.soil import DUCARNE2017

    assert production_green(DUCARNE2017) == PRODUCTION_GREEN
    top = DUCARNE2017.layers[0]
    e95 = 2 * (1 + top.poisson_ratio) * top.density_kg_m3 * 95.0**2
    soft = replace(DUCARNE2017, layers=(replace(top, youngs_modulus_pa=e95),
                                        *DUCARNE2017.layers[1:]))
    assert abs(soft.min_shear_speed_m_s - 95.0) < 1e-9
    h = production_green(soft).mesh.h_m
    assert h == pytest.approx(1 / 3)
    assert 95.0 / (h * 30.0) >= 7.0 > 95.0 / (0.5 * 30.0)


def test_single_precision_green_function_equals_double():
    """The single-precision factorisation (GreenSpec.precision) changes the kernels, both
    runs (z impulse and x by reciprocity), by float32 round-off only: each solve carries a
    relative error at float32 level and Newmark does not amplify it: measured 4.3e-5 of
    the largest kernel value after 200 steps of 5 ms on this mesh; asserted 2e-4, far below
    the 1 % the superposition must keep."""
    pytest.importorskip("pypardiso")
    from dataclasses import replace

    from highfi.green import compute_green_function

    spec = replace(TEST_GREEN, x_by_reciprocity=True, solver="pardiso")
    double = compute_green_function(DUCARNE2017, spec)
    single = compute_green_function(DUCARNE2017, replace(spec, precision="single"))
    assert single.meta["solver_precision"] == "single"
    assert double.meta["solver_precision"] == "double"
    scale = np.abs(double.velocity).max(axis=(1, 2, 3))
    diff = np.abs(single.velocity - double.velocity).max(axis=(1, 2, 3)) / scale
    assert np.all(diff < 2e-4) and np.all(diff > 0), diff


def test_keys_kernel_and_weights_closed_form():
    """Keys' kernel: 1 at 0, 0 at the other integers, zero beyond 2; on a line the cubic
    weights sum to 1 and reproduce 1, x and x^2 exactly, where the linear ones miss x^2 by
    h^2 w (1 - w) (w the position within the segment); off the line there is no weight."""
    assert keys_cubic(np.array([0.0, 1.0, -1.0, 2.0, -2.0, 2.5])).tolist() == [1, 0, 0, 0, 0, 0]
    h, n = 0.5, 12
    xn = -3.0 + h * np.arange(n)
    u = np.random.default_rng(0).uniform(1.0, n - 2.0, 200)  # interior segments
    x = xn[0] + h * u
    for spreading in ("cubic", "linear"):
        idx, w = spreading_weights(u, n, spreading)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-14)
        np.testing.assert_allclose((w * xn[idx]).sum(axis=1), x, rtol=0, atol=1e-13)
        second = (w * xn[idx] ** 2).sum(axis=1) - x**2
        frac = u - np.floor(u)
        expected = 0.0 if spreading == "cubic" else h * h * frac * (1 - frac)
        np.testing.assert_allclose(second, expected, rtol=0, atol=1e-12)
    idx, w = spreading_weights(np.array([-0.1, n - 0.9]), n, "cubic")
    assert not w.any()


def test_cubic_spreading_converges_faster_than_linear():
    """The field of a load moving past the nodes, sum_n w_n(x) g(x_n), against g(x) for a
    smooth g (a Gaussian of width 1 m, like a Green's function seen from a receiver): the
    linear weights converge as h^2 and their slope, what a receiver feels as velocity, only
    as h (it jumps at every node); the cubic kernel converges as h^3 in value and h^2 in
    slope, and is more accurate at the path's 0.5 m already."""
    def g(x):
        return np.exp(-(x / 1.0) ** 2)

    def errors(h, spreading):
        xn = np.arange(-8.0, 8.0 + h / 2, h)
        x = np.linspace(-4.0, 4.0, 4001)
        idx, w = spreading_weights((x - xn[0]) / h, xn.size, spreading)
        field = (w * g(xn)[idx]).sum(axis=1)
        err = field - g(x)
        slope_err = np.gradient(field, x) - np.gradient(g(x), x)
        return np.abs(err).max(), np.abs(slope_err).max()

    rates = {}
    for spreading in ("linear", "cubic"):
        (e1, s1), (e2, s2) = errors(0.25, spreading), errors(0.125, spreading)
        rates[spreading] = (np.log2(e1 / e2), np.log2(s1 / s2), *errors(0.5, spreading))
    assert rates["linear"][0] == pytest.approx(2.0, abs=0.2)
    assert rates["linear"][1] == pytest.approx(1.0, abs=0.2)
    assert rates["cubic"][0] == pytest.approx(3.0, abs=0.3)
    assert rates["cubic"][1] == pytest.approx(2.0, abs=0.3)
    assert rates["cubic"][2] < 0.3 * rates["linear"][2]  # value error at h = 0.5 m (0.24)
    assert rates["cubic"][3] < 0.4 * rates["linear"][3]  # slope error at h = 0.5 m (0.33)
