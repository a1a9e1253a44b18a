"""Ensemble training and checkpoints: accuracy on the toy runner's test split (and that
it beats k-nearest neighbours), seeded reproducibility, a test split that never reaches
the training, checkpoint round trips, and refusal of files that are not checkpoints
(without executing them)."""

from __future__ import annotations

import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest
import torch

from highfi.errors import InputError
from highfi.road import Hump
from highfi.scenario import Scenario
from highfi.vehicle import VOLVO_FL6, damped_modes
from surrogate import domain, load_model
from surrogate.dataset import arrays, generate, load_dataset
from surrogate.evaluate import _scaled, fit_baselines
from surrogate.metrics import relative_error
from surrogate.model import (
    EXPERTS_FORMAT_VERSION,
    FORMAT_VERSION,
    META_FILE,
    READ_FORMAT_VERSIONS,
    SAFETENSORS_FILE,
    TORCH_FILE,
    ModelConfig,
    load_checkpoint,
    save_checkpoint,
)
from surrogate.toy import ToyRunner
from surrogate.train import TrainConfig, fit, split_frame, split_of, train, train_dir

torch.set_num_threads(1)

SMALL = TrainConfig(hidden=(64, 64), n_members=3, max_epochs=250, patience=50, batch_size=64)
TINY = TrainConfig(hidden=(16, 16), n_members=2, max_epochs=5, patience=5, batch_size=32)


@pytest.fixture(scope="module")
def toy_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy") / "dataset"
    generate(out, n=1000, seed=0, runner=ToyRunner(), progress=False, jobs=1)
    return out


@pytest.fixture(scope="module")
def trained(toy_set):
    df = load_dataset(toy_set)
    model, meta = train(df, SMALL)
    return df, model, meta


# ------------------------------------------------------------------------------ split

def test_split_is_by_scenario_seeded_and_stable():
    idx = np.arange(10_000)
    lab = split_of(idx, seed=0, val_fraction=0.15, test_fraction=0.15)
    frac = np.bincount(lab) / idx.size
    assert np.allclose(frac, [0.70, 0.15, 0.15], atol=0.015)
    assert np.array_equal(lab[:500], split_of(idx[:500], 0, 0.15, 0.15))  # a set may grow
    assert np.array_equal(lab[::-1], split_of(idx[::-1], 0, 0.15, 0.15))  # row order is moot
    assert not np.array_equal(lab, split_of(idx, 1, 0.15, 0.15))


# --------------------------------------------------------------------------- features

def test_features_layout_and_physics_features():
    rng = np.random.default_rng(3)
    n = 600
    lo = np.log([domain.BOUNDS[k][0] for k in domain.CONTINUOUS])
    hi = np.log([domain.BOUNDS[k][1] for k in domain.CONTINUOUS])
    cont = np.exp(lo + (hi - lo) * rng.random((n, 4)))
    cont[:8] = [[domain.BOUNDS[k][(i >> j) & 1] for j, k in enumerate(domain.CONTINUOUS)]
                for i in (0, 1, 2, 4, 8, 15, 7, 11)]           # box corners too
    shape = np.arange(n) % len(domain.SHAPES)
    x = domain.features(shape, cont)
    assert x.shape == (n, domain.N_FEATURES) and np.isfinite(x).all()
    assert np.array_equal(x[np.arange(n), shape], np.ones(n))
    assert np.allclose(x[:, len(domain.SHAPES):domain.N_BASE_FEATURES], np.log(cont))
    phys = x[:, domain.N_BASE_FEATURES:]
    assert phys.shape[1] == len(domain.PHYSICS_FEATURE_NAMES) == domain.N_PHYSICS
    assert np.all(np.abs(phys) < 1.5)                      # about [-1, 1] over the box
    # float32 features are the float64 ones rounded once (what prediction uses)
    np.testing.assert_array_equal(domain.features(shape, cont, dtype=np.float32),
                                  x.astype(np.float32))
    one = np.vstack([domain.features(shape[i:i + 1], cont[i:i + 1]) for i in range(20)])
    assert np.allclose(one, x[:20], rtol=1e-6, atol=1e-6)  # a row does not depend on others
    # the linear peak tyre force grows with height, and the rear axle's with speed
    base = np.array([[0.05, 3.0, 10.0, 1.0]])
    up = domain.features([0], base * [2, 1, 1, 1])[0, domain.N_BASE_FEATURES]
    assert up > domain.features([0], base)[0, domain.N_BASE_FEATURES]
    assert domain.features(np.zeros(0, int), np.zeros((0, 4))).shape == (0, domain.N_FEATURES)


def test_physics_features_against_a_complex_reference():
    """The float32 physics features against the same linear picture in complex128, written
    out directly: tyre force F = -k_t A / (k_t - A) of each axle, ground force
    G = F_front + F_rear exp(-i w wheelbase / v), peak = 2 sum |F| |Z| df / static load,
    band = sqrt(sum |G|^2 |Z|^2 df) over each band."""
    rng = np.random.default_rng(8)
    n = 60
    lo = np.array([domain.BOUNDS[k][0] for k in domain.CONTINUOUS])
    hi = np.array([domain.BOUNDS[k][1] for k in domain.CONTINUOUS])
    cont = lo + (hi - lo) * rng.random((n, 4))
    shape = rng.integers(0, len(domain.SHAPES), n)
    got = domain._physics_raw(shape, cont)
    f, df, w = domain._FREQ_HZ, domain._DF_HZ, domain._OMEGA
    for i in range(n):
        h, length, v, tf = cont[i]
        z = np.abs(domain._profile_ft(shape[i:i + 1], np.array([[h]]), np.array([[length]]),
                                      f[None] / v)[0]) / v
        forces = [-a[4] * tf * domain._axle_dynamics(a) / (a[4] * tf - domain._axle_dynamics(a))
                  for a in domain._AXLES]
        peaks = [2 * np.sum(np.abs(fa) * z * df) / s for fa, s in
                 zip(forces, domain._STATIC_N, strict=True)]
        g = forces[0] + forces[1] * np.exp(-1j * w * domain._WHEELBASE_M / v)
        e = np.abs(g) ** 2 * z**2 * df
        bands = [np.sqrt(e[(f >= a) & (f < b)].sum() + 1e-6)
                 for a, b in zip(domain._BANDS_HZ[:-1], domain._BANDS_HZ[1:], strict=True)]
        # float32 against complex128: 2e-5 in ln at most on these 60 (the opposite phase
        # sign of the rear axle is off by 0.96)
        np.testing.assert_allclose(got[i], np.log([*peaks, *bands]), rtol=0, atol=2e-4)


def test_modal_features_against_the_modes_of_each_tyre_factor():
    """exp(-s tau) cos(w tau) and sin, written out with the modes of each row's own tyre
    factor (not the interpolated table) and the lags between the kinks by hand."""
    rng = np.random.default_rng(5)
    n = 40
    lo = np.array([domain.BOUNDS[k][0] for k in domain.CONTINUOUS])
    hi = np.array([domain.BOUNDS[k][1] for k in domain.CONTINUOUS])
    cont = lo + (hi - lo) * rng.random((n, 4))
    got = domain.modal_features(cont)
    assert got.shape == (n, domain.N_MODAL) == (n, 2 * 4 * len(domain.LAG_NAMES))
    for i, (_, length, v, tf) in enumerate(cont):
        w, s = damped_modes(VOLVO_FL6.with_tyre_factor(tf))
        a, b = (1 - 1.3 / 1.7) / 2 * length, VOLVO_FL6.wheelbase_m
        tau = np.array([a, length - 2 * a, length - a, length, b, abs(b - a), b + a,
                        abs(b - length + a), b + length - a, abs(b - length), b + length]) / v
        amp = np.exp(-np.outer(s, tau))
        ref = np.concatenate([(amp * np.cos(np.outer(w, tau))).ravel(),
                              (amp * np.sin(np.outer(w, tau))).ravel()])
        # the modes are interpolated in ln(tyre factor) over 129 points: 2e-4 at most here
        np.testing.assert_allclose(got[i], ref, rtol=0, atol=5e-4)
    # the feature set: the physics set first, then these; float32 = float64 rounded once
    shape = np.arange(n) % len(domain.SHAPES)
    x = domain.features(shape, cont, feature_set="modal")
    assert x.shape == (n, domain.n_features("modal")) == (n, domain.N_FEATURES + domain.N_MODAL)
    np.testing.assert_array_equal(x[:, :domain.N_FEATURES], domain.features(shape, cont))
    np.testing.assert_array_equal(x[:, domain.N_FEATURES:], got)
    assert np.all(np.abs(x[:, domain.N_FEATURES:]) <= 1)
    np.testing.assert_array_equal(domain.features(shape, cont, np.float32, "modal"),
                                  x.astype(np.float32))
    with pytest.raises(InputError,
                       match="features = 'fourier' is not known.*physics, modal, modal-kinks"):
        domain.features(shape, cont, feature_set="fourier")
    with pytest.raises(InputError, match="n_features = 22 does not match features = 'modal'"):
        ModelConfig(n_features=22, features="modal")
    with pytest.raises(InputError, match="features = 'fourier' is not known"):
        TrainConfig(features="fourier")
    # the records of models without the modal features stay as they were
    assert "features" not in TrainConfig().to_json()
    assert TrainConfig(features="modal").to_json()["features"] == "modal"


def test_kink_modal_features_keep_the_lags_between_the_kinks_each_shape_has():
    """The lags kept for a shape are, written out by hand, the distances between its kinks
    as met by the two wheels (front at 0, rear at the wheelbase b): a half-sine and a
    circular (Watts) hump have kinks at 0 and L only; every lag of the flat-top (kinks at 0,
    a, L - a, L) is kept. Kept columns equal the "modal" ones, the others are 0."""
    rng = np.random.default_rng(6)
    n = 30
    lo = np.array([domain.BOUNDS[k][0] for k in domain.CONTINUOUS])
    hi = np.array([domain.BOUNDS[k][1] for k in domain.CONTINUOUS])
    cont = lo + (hi - lo) * rng.random((n, 4))
    shape = np.arange(n) % len(domain.SHAPES)
    modal = domain.features(shape, cont, feature_set="modal")
    kinks = domain.features(shape, cont, feature_set="modal-kinks")
    assert kinks.shape == modal.shape
    np.testing.assert_array_equal(kinks[:, :domain.N_FEATURES], modal[:, :domain.N_FEATURES])
    b = VOLVO_FL6.wheelbase_m
    for i, length in enumerate(cont[:, 1]):
        shape_name = domain.SHAPES[shape[i]]
        a = (1 - 1.3 / 1.7) / 2 * length
        ends = [0.0, a, length - a, length] if shape_name == "flat-top" else [0.0, length]
        # the lags between two kinks of one wheel, and between a kink met by the front
        # wheel and one met by the rear wheel
        lags = {round(abs(p - q), 9) for p in ends for q in ends if p != q}
        lags |= {round(abs(b + p - q), 9) for p in ends for q in ends}
        lag_m = domain._lags_m(np.array([length]))[0]
        feats = kinks[i, domain.N_FEATURES:].reshape(2, domain.N_MODES, len(lag_m))
        full = modal[i, domain.N_FEATURES:].reshape(2, domain.N_MODES, len(lag_m))
        kept = [j for j in range(len(lag_m)) if round(lag_m[j], 9) in lags]
        assert len(kept) == (11 if shape_name == "flat-top" else 4), (shape_name, kept)
        gone = [j for j in range(len(lag_m)) if j not in kept]
        np.testing.assert_array_equal(feats[:, :, kept], full[:, :, kept])
        assert not feats[:, :, gone].any()
    np.testing.assert_array_equal(domain.features(shape, cont, np.float32, "modal-kinks"),
                                  kinks.astype(np.float32))
    assert TrainConfig(features="modal-kinks").model_config.n_features == modal.shape[1]


def test_folded_ensemble_equals_the_module():
    """The prediction path's ensemble (input scaling and output standardisation folded into
    the first and last layers, no module dispatch), in torch and in numpy (the pass for a
    few rows), against the module's own forward pass, for each activation, with scalers far
    from the identity. It gives the x, y and z columns only: an "all" network's "max"
    columns (never read: the prediction's "max" is the largest component) are dropped."""
    from surrogate.model import ACTIVATIONS, Ensemble, ModelConfig

    rng = np.random.default_rng(5)
    x = torch.as_tensor(rng.uniform(-4, 3, (300, domain.N_FEATURES)), dtype=torch.float32)
    cases = ([(a, (48, 32), "all", {}) for a in ACTIVATIONS] + [("silu", (), "all", {})]
             + [("silu", (40,), "components", {})]
             + [(a, (48, 32), "components", {"heads": "component", "trunk_layers": 1})
                for a in ACTIVATIONS]
             + [("silu", (24,), "components", {"heads": "component"})])
    for act, hidden, outputs, heads in cases:
        torch.manual_seed(1)
        ens = Ensemble(ModelConfig(hidden=hidden, n_members=3, activation=act,
                                   outputs=outputs, **heads)).eval()
        n_out = ens.config.n_outputs
        lo = rng.uniform(-4, -1, domain.N_FEATURES)
        ens.set_scalers(lo, lo + rng.uniform(0.5, 6, domain.N_FEATURES),
                        rng.uniform(-18, -8, n_out), rng.uniform(0.2, 3, n_out))
        with torch.inference_mode():
            ref = ens.log_outputs(x).numpy()
            got = ens.folded()(x).numpy()
        if outputs == "all":
            ref = ref[..., domain.COMPONENT_J]
        in_numpy = ens.folded().forward_numpy(x.numpy())
        assert got.shape == ref.shape == in_numpy.shape == (3, 300, domain.N_COMPONENT_OUTPUTS)
        assert in_numpy.dtype == np.float32
        # float32 rounding of ln values of about 10-20 (one ulp ~ 1e-6)
        np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5)
        np.testing.assert_allclose(in_numpy, ref, rtol=0, atol=2e-5)
        # and for one row (the case it is there for); the input is left as it was
        row = x.numpy()[:1].copy()
        np.testing.assert_allclose(ens.folded().forward_numpy(row), ref[:, :1], rtol=0,
                                   atol=2e-5)
        np.testing.assert_array_equal(row, x.numpy()[:1])


def test_profile_transform_matches_quadrature():
    """The closed-form Fourier transforms of the physics features against a numerical
    integral of the road profile itself (highfi.road.Hump.z; the Watts arc against its
    parabola, which the features use, and against the arc within a few per cent), in float64,
    batched with mixed shapes and one shape at a time, including the half-sine's removable
    singularity at nu L = 1."""
    cases = [(0, 0.054, 1.7), (0, 0.2, 8.0), (1, 0.1, 2.0), (1, 0.03, 6.5),
             (2, 0.075, 3.7), (2, 0.2, 1.0)]
    nu = np.array([0.02, 0.13, 0.37, 1.0 / 2.0, 1.0, 2.7])  # 1/m; 1/2.0: nu L = 1, case 2

    def quad(z, half_length):
        x = np.linspace(-half_length, half_length, 400_001)
        # the profiles are even: the transform is the cosine integral
        return np.trapezoid(z(x)[None, :] * np.cos(2 * np.pi * nu[:, None] * x), x, axis=1)

    shape_idx = np.array([c[0] for c in cases])
    h = np.array([[c[1]] for c in cases])
    length = np.array([[c[2]] for c in cases])
    got = domain._profile_ft(shape_idx, h, length, np.tile(nu, (len(cases), 1)))
    for row, (k, hk, lk) in enumerate(cases):
        hump = Hump(domain.SHAPES[k], hk, lk)
        one = domain._profile_ft(np.array([k]), h[row:row + 1], length[row:row + 1], nu[None])[0]
        np.testing.assert_array_equal(one, got[row])  # one shape alone = in a mixed batch
        if k == 2:
            def parabola(x, hk=hk, lk=lk):
                return np.where(np.abs(x) <= lk / 2, hk * (1 - (2 * x / lk) ** 2), 0)

            ref = quad(parabola, lk / 2)
            arc = quad(hump.z, lk / 2)
            # the parabola for the arc: the areas differ by 3.0 % at the box's steepest
            # hump (h / L = 0.2), by 0.03 % at h / L = 0.02
            assert abs(got[row, 0] / arc[0] - 1) < (0.035 if hk / lk > 0.1 else 0.001)
        else:
            ref = quad(hump.z, lk / 2)
        np.testing.assert_allclose(got[row], ref, rtol=0, atol=1e-6 * hk * lk)


def test_tyre_force_transfer_is_the_quarter_car_solution():
    """Dynamic tyre force per unit road displacement of the physics features against the
    2-DoF quarter car solved directly: k_t (1 - z_u) from the complex linear system of the
    sprung and unsprung masses."""
    tf = 1.7
    for axle, (m_s, m_u, k_s, c_s, k_t1) in enumerate(domain._AXLES):
        re, im, mod = domain._tyre_force_tf(axle, np.array([[tf]], dtype=np.float32))
        k_t = k_t1 * tf
        ref = []
        for om in domain._OMEGA:
            s = k_s + 1j * om * c_s
            k = np.array([[s - m_s * om**2, -s], [-s, s + k_t - m_u * om**2]])
            _, z_u = np.linalg.solve(k, [0, k_t])
            ref.append(k_t * (1 - z_u))
        ref = np.array(ref)
        np.testing.assert_allclose(re[0] + 1j * im[0], ref, rtol=2e-5)  # float32 features
        np.testing.assert_allclose(mod[0], np.abs(ref), rtol=2e-5)  # float32 features


# --------------------------------------------------------------------------- accuracy

def test_trained_ensemble_accuracy_and_beats_knn(trained):
    df, model, meta = trained
    parts = split_frame(df, SMALL)
    assert set(parts["test"]).isdisjoint(parts["train"]) and len(parts["test"]) > 50
    s, c, y = arrays(df)
    te, tr = parts["test"], parts["train"]
    err_mlp = relative_error(y[te], model.predict_arrays(s[te], c[te]).value_m_s)
    knn = fit_baselines(_scaled(domain.features(s, c), domain.BOUNDS)[tr], np.log(y[tr]),
                        names=("knn",))["knn"]
    err_knn = relative_error(y[te], np.exp(knn(_scaled(domain.features(s[te], c[te]),
                                                       domain.BOUNDS))))
    med_mlp, med_knn = np.median(err_mlp), np.median(err_knn)
    worst_mlp = np.median(err_mlp, axis=0).max()
    worst_knn = np.median(err_knn, axis=0).max()
    # Stated accuracy on the smooth toy runner's test split (about 700 training scenarios,
    # a small 64x64 ensemble of 3 trained for <= 250 epochs, seeded; measured: median
    # 4.26 %, worst median 4.6 %, p95 20.0 % (6.6 / 27 % with loss="mse"), kNN median 25 %,
    # p95 130 %). The bounds are 1.25 times those: a change that made the fit a quarter
    # worse (or the loss back to mse) fails.
    assert med_mlp < 0.055, med_mlp
    assert worst_mlp < 0.06, worst_mlp
    assert np.quantile(err_mlp, 0.95) < 0.25
    assert med_mlp < 0.5 * med_knn and worst_mlp < 0.5 * worst_knn, (med_mlp, med_knn)
    assert np.quantile(err_mlp, 0.95) < 0.5 * np.quantile(err_knn, 0.95)
    # the metrics stored at training time are these numbers
    assert meta["metrics"]["test"]["n_scenarios"] == len(te)
    assert meta["metrics"]["test"]["overall_median"] == pytest.approx(med_mlp, rel=1e-6)
    assert meta["split"]["n_test"] == len(te)
    assert meta["history"]["epochs"] <= SMALL.max_epochs
    assert 0 < meta["spread_threshold"] < 1


def test_training_is_reproducible(toy_set):
    df = load_dataset(toy_set).iloc[:120]
    a, _ = train(df, TINY)
    b, _ = train(df, TINY)
    c, _ = train(df, TrainConfig(**{**TINY.__dict__, "seed": 1}))
    sa, sb, sc = (m.ensemble.state_dict() for m in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    # init_seed: other initial weights on the same split; init_seed = seed is the default
    d, meta_d = train(df, TrainConfig(**{**TINY.__dict__, "init_seed": 7}))
    e, meta_e = train(df, TrainConfig(**{**TINY.__dict__, "init_seed": TINY.seed}))
    sd, se = d.ensemble.state_dict(), e.ensemble.state_dict()
    assert not any(torch.equal(sa[k], sd[k]) for k in sa if k.startswith("weights"))
    assert all(torch.equal(sa[k], se[k]) for k in sa)
    assert meta_d["split"] == a.meta["split"] and meta_d["train_config"]["init_seed"] == 7
    assert "init_seed" not in a.meta["train_config"]


class _Stop(KeyboardInterrupt):
    """What Ctrl-C or SIGTERM (highfi.cli turns it into KeyboardInterrupt) raises."""


def _stop_at(epoch, copy_at=None, copy_to=None):
    """A progress callback that interrupts the training after ``epoch`` and copies the
    state file as it stands after ``copy_at`` (what a ``kill -9`` then would leave)."""
    def progress(e, _val_loss):
        if e == copy_at:
            shutil.copyfile(copy_to[0], copy_to[1])
        if e == epoch:
            raise _Stop
    return progress


def test_interrupted_training_resumes_to_the_same_weights(toy_set, tmp_path):
    from surrogate.train import state_epoch

    df = load_dataset(toy_set).iloc[:120]
    cfg = TrainConfig(**{**TINY.__dict__, "max_epochs": 12, "patience": 12})
    ref, ref_meta = train(df, cfg)
    state = tmp_path / "state.pt"
    kept = tmp_path / "after-epoch-3.pt"
    with pytest.raises(_Stop):  # the state written each epoch; a copy after epoch 3
        train(df, cfg, state_file=state, state_every_s=0,
              progress=_stop_at(7, 3, (state, kept)))
    assert state_epoch(state) == 7 and state_epoch(kept) == 3
    a, meta_a = train(df, cfg, state_file=state)           # Ctrl-C after epoch 7
    b, meta_b = train(df, cfg, state_file=kept)            # kill -9 after epoch 3
    sr = ref.ensemble.state_dict()
    for m in (a, b):
        s = m.ensemble.state_dict()
        assert all(torch.equal(sr[k], s[k]) for k in sr)
    for meta in (meta_a, meta_b):
        assert meta["metrics"]["test"] == ref_meta["metrics"]["test"]
        for k in ("epochs", "stopped_by", "best_epoch", "best_val_loss"):
            assert meta["history"][k] == ref_meta["history"][k]
    assert [r["from_epoch"] for r in meta_a["history"]["runs"]] == [1, 8]
    assert [r["from_epoch"] for r in meta_b["history"]["runs"]] == [1, 4]
    assert "runs" not in ref_meta["history"]
    # a finished training's state gives the same model again without another epoch
    c, meta_c = train(df, cfg, state_file=state, progress=_stop_at(1))
    assert torch.equal(c.ensemble.state_dict()["weights.0"], sr["weights.0"])
    assert state_epoch(state) == 12


def test_a_snapshot_of_the_loop_does_not_change_as_training_goes_on():
    # the state written at an interrupt is the one taken at the end of the last epoch
    from surrogate.train import _keep_best, _Loop, _snapshot

    torch.manual_seed(0)
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters())
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=10)
    gen = torch.Generator().manual_seed(0)
    loop = _Loop(best=np.full(2, np.inf), best_epoch=np.zeros(2, dtype=int),
                 best_params=[p.detach().clone() for p in model.parameters()], epoch=1)
    snap = _snapshot({}, loop, model, opt, sched, gen, 0.0)
    before = {k: snap[k].clone() for k in ("best", "best_epoch")}
    with torch.no_grad():
        model.weight.add_(1.0)
    loop.epoch = 2
    _keep_best(loop, model, np.array([0.5, 0.7]))   # both members improve at epoch 2
    loop.history["val_loss"].append(0.6)
    assert loop.best_epoch.tolist() == [2, 2]
    assert torch.equal(snap["best"], before["best"])
    assert torch.equal(snap["best_epoch"], before["best_epoch"])
    assert not torch.equal(snap["model"]["weight"], model.weight.detach())
    assert snap["history"]["val_loss"] == [] and snap["epoch"] == 1


def test_training_state_of_another_training_or_not_a_state_is_refused(toy_set, tmp_path):
    df = load_dataset(toy_set).iloc[:120]
    cfg = TrainConfig(**{**TINY.__dict__, "max_epochs": 3, "patience": 3})
    state = tmp_path / "state.pt"
    train(df, cfg, state_file=state)
    before = state.read_bytes()
    with pytest.raises(InputError, match=r"belongs to another training \(lr 0.003 there, "
                                         r"0.001 now\).*--restart"):
        train(df, TrainConfig(**{**cfg.__dict__, "lr": 1e-3}), state_file=state)
    with pytest.raises(InputError, match="other training or validation rows"):
        train(df.iloc[:110], cfg, state_file=state)
    assert state.read_bytes() == before  # a refusal leaves the state alone
    # threads may differ between the runs of one training (the result is then valid, but
    # not bit for bit the one-thread result)
    train(df, TrainConfig(**{**cfg.__dict__, "threads": 2}), state_file=state)
    marker = tmp_path / "executed"
    with open(state, "wb") as f:
        pickle.dump(_Payload(marker), f, protocol=2)
    with pytest.raises(InputError, match="cannot be read.*--restart"):
        train(df, cfg, state_file=state)
    assert not marker.exists()
    torch.save({"format": "something else"}, state)
    with pytest.raises(InputError, match="is not a training state"):
        train(df, cfg, state_file=state)
    # a run stopped by its wall-time cap goes on when the cap is raised
    state.unlink()
    _, meta = train(df, TrainConfig(**{**cfg.__dict__, "max_seconds": 1e-9}),
                    state_file=state)
    assert meta["history"]["stopped_by"] == "max_seconds" and meta["history"]["epochs"] == 1
    _, meta = train(df, cfg, state_file=state)
    assert meta["history"]["stopped_by"] == "max_epochs" and meta["history"]["epochs"] == 3


def test_train_dir_resumes_and_removes_its_state(toy_set, tmp_path):
    from surrogate.train import training_state_path

    cfg = TrainConfig(**{**TINY.__dict__, "max_epochs": 6, "patience": 6})
    out = tmp_path / "models" / "site"
    state = training_state_path(out)
    assert state == tmp_path / "models" / ".site.training-state.pt"
    with pytest.raises(_Stop):
        train_dir(toy_set, out, cfg, progress=_stop_at(2))
    assert state.is_file() and not out.exists()
    plain = tmp_path / "plain"
    plain.write_text("")   # the state is as readable as any file written here
    assert state.stat().st_mode == plain.stat().st_mode
    assert not list(state.parent.glob("*.tmp"))
    train_dir(toy_set, out, cfg)
    assert not state.exists()
    resumed = load_checkpoint(out)
    ref = train_dir(toy_set, tmp_path / "ref", cfg)
    assert json.loads((out / META_FILE).read_text())["history"]["runs"][1]["from_epoch"] == 3
    sa, sb = resumed[0].state_dict(), load_checkpoint(ref)[0].state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    with pytest.raises(_Stop):  # --restart: the state is dropped, training starts again
        train_dir(toy_set, out, cfg, progress=_stop_at(1))
    train_dir(toy_set, out, cfg, restart=True, progress=_stop_at(99))
    assert "runs" not in json.loads((out / META_FILE).read_text())["history"]


def test_test_split_never_reaches_training(toy_set):
    df = load_dataset(toy_set).iloc[:120].copy()
    test_rows = split_frame(df, TINY)["test"]
    assert len(test_rows) > 5
    poisoned = df.copy()
    cols = list(domain.OUTPUT_COLUMNS)
    poisoned.loc[poisoned.index[test_rows], cols] /= 1e3  # nonsense on the test split only
    a, meta_a = train(df, TINY)
    b, meta_b = train(poisoned, TINY)
    sa, sb = a.ensemble.state_dict(), b.ensemble.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)  # weights, scalers, early stopping
    assert meta_a["spread_threshold"] == meta_b["spread_threshold"]
    assert meta_b["metrics"]["test"]["overall_median"] > 100  # ... but the test sees it


def test_l1_loss_is_the_mean_absolute_ln_error_and_fits_the_median(toy_set):
    from surrogate.train import _loss_function, fit

    # the value, computed independently: standardised differences times the standard
    # deviation of each output are ln(pred / true)
    rng = np.random.default_rng(0)
    pred, target = rng.normal(size=(2, 2, 7, 3))
    std = np.array([0.5, 2.0, 3.0])
    want = np.abs((pred - target) * std).mean(axis=(1, 2))
    got = _loss_function("l1", torch.tensor(std, dtype=torch.float32))(
        torch.tensor(pred, dtype=torch.float32), torch.tensor(target, dtype=torch.float32))
    assert np.allclose(got.numpy(), want, rtol=1e-6)
    with pytest.raises(InputError, match="loss = 'huber'.*allowed values: l1, mse"):
        TrainConfig(loss="huber")

    # the point of it: the L1 fit is the conditional median. A quarter of the training and
    # validation rows are 2.7 times too large (ln + 1). On the clean test rows the
    # squared-error model is pulled up by the mean, a quarter of the outlier (0.25); the
    # L1 model only by the median's shift, to the 2/3 quantile of the clean rows' own
    # scatter (about 0.4 times the fit's spread of about 0.05 here; measured 0.05 / 0.26).
    df = load_dataset(toy_set)
    s, c, y = arrays(df)
    x, logy = domain.features(s, c), np.log(y)
    parts = split_frame(df, TINY)
    tr, va, te = parts["train"], parts["val"], parts["test"]
    noisy = logy.copy()
    bad = rng.random(len(logy)) < 0.25
    noisy[bad] += 1.0
    bias = {}
    for loss in ("l1", "mse"):
        cfg = TrainConfig(hidden=(32, 32), n_members=2, max_epochs=150, patience=150,
                          batch_size=64, loss=loss)
        ens, _ = fit(x[tr], noisy[tr], x[va], noisy[va], cfg)
        with torch.no_grad():
            pred = ens.log_outputs(torch.as_tensor(x[te], dtype=torch.float32)).mean(0).numpy()
        bias[loss] = float(np.median(pred - logy[te]))
    assert 0.18 < bias["mse"] < 0.32, bias
    assert abs(bias["l1"]) < 0.25 * bias["mse"], bias


def test_l1_tail_loss_adds_each_outputs_largest_errors_and_pulls_the_fit_toward_them():
    from dataclasses import replace

    from surrogate.train import _loss_function, fit

    # the value, computed independently: per member and output, the mean of the largest
    # ceil(q n) of the n rows' |ln error| (sorted in numpy), averaged over the outputs
    rng = np.random.default_rng(2)
    pred, target = rng.normal(size=(2, 2, 7, 3))
    std, w = np.array([0.5, 2.0, 3.0]), np.array([0.2, 1.0, 1.8])
    err = np.abs((pred - target) * std) * w
    for q, k in ((0.3, 3), (0.01, 1), (1.0, 7)):
        tail = np.sort(err, axis=1)[:, -k:, :].mean(axis=(1, 2))
        got = _loss_function("l1-tail", torch.tensor(std, dtype=torch.float32),
                             torch.tensor(w, dtype=torch.float32), tail_fraction=q,
                             tail_weight=0.7)(
            torch.tensor(pred, dtype=torch.float32), torch.tensor(target, dtype=torch.float32))
        assert np.allclose(got.numpy(), err.mean(axis=(1, 2)) + 0.7 * tail, rtol=1e-6), q
    # 7 of 100 rows for 0.07 (whose product with 100 is 7.000000000000001 in floating point)
    big = torch.tensor(rng.normal(size=(1, 100, 1)), dtype=torch.float32).abs()
    got = _loss_function("l1-tail", torch.ones(1), tail_fraction=0.07, tail_weight=1.0)(
        big, torch.zeros_like(big))
    want = big.mean() + big.flatten().sort().values[-7:].mean()
    assert torch.isclose(got[0], want, rtol=1e-6)
    for bad, msg in (({"tail_fraction": 0.0}, r"tail_fraction = 0 .*\(0, 1\]"),
                     ({"tail_weight": -1.0}, r"tail_weight = -1 .*\[0, 1000\]")):
        with pytest.raises(InputError, match=msg):
            TrainConfig(loss="l1-tail", **bad)
    assert "tail_weight" not in TrainConfig().to_json()  # older records compare equal
    assert TrainConfig(loss="l1-tail").to_json()["tail_fraction"] == 0.1

    # the point of it: targets that do not depend on the inputs, 0 on 80 % of the rows and
    # 1 on 20 %. The l1 fit is their median, 0. With a tail term over the largest 10 % of
    # the errors, a constant c in [0, 1] costs 0.2 + 0.6 c + w (1 - c) below c = 1/2 (the
    # 1-valued rows' errors are the largest tenth) and 0.2 + 0.6 c + w c above: for w = 1
    # the minimum is at c = 1/2, the midpoint between the bulk and the tail.
    n = 1500
    lo, hi = (np.log([domain.BOUNDS[k][j] for k in domain.CONTINUOUS]) for j in (0, 1))
    x = domain.features(rng.integers(0, len(domain.SHAPES), n),
                        np.exp(lo + rng.random((n, len(lo))) * (hi - lo)))
    y = np.repeat((rng.random(n) < 0.2).astype(float)[:, None], domain.N_OUTPUTS, axis=1)
    tr, va, te = np.arange(1000), np.arange(1000, 1250), np.arange(1250, n)
    base = TrainConfig(hidden=(8,), n_members=2, max_epochs=60, patience=60, batch_size=100)
    fitted = {}
    for name, cfg in (("l1", base), ("l1-tail", replace(base, loss="l1-tail",
                                                         tail_weight=1.0, tail_fraction=0.1))):
        ens, _ = fit(x[tr], y[tr], x[va], y[va], cfg)
        with torch.no_grad():
            pred = ens.log_outputs(torch.as_tensor(x[te], dtype=torch.float32)).mean(0).numpy()
        fitted[name] = float(np.median(pred))
    assert abs(fitted["l1"]) < 0.1, fitted
    assert 0.35 < fitted["l1-tail"] < 0.65, fitted


def test_column_weights_multiply_each_outputs_error_and_move_the_fit_where_they_point():
    from dataclasses import replace

    from surrogate.train import _loss_function, fit

    # the value, computed independently, for both losses
    rng = np.random.default_rng(1)
    pred, target = rng.normal(size=(2, 2, 7, 3))
    std, w = np.array([0.5, 2.0, 3.0]), np.array([0.2, 1.0, 1.8])
    for name, want in (("l1", (np.abs((pred - target) * std) * w).mean(axis=(1, 2))),
                       ("mse", ((pred - target) ** 2 * w).mean(axis=(1, 2)))):
        got = _loss_function(name, torch.tensor(std, dtype=torch.float32),
                             torch.tensor(w, dtype=torch.float32))(
            torch.tensor(pred, dtype=torch.float32), torch.tensor(target, dtype=torch.float32))
        assert np.allclose(got.numpy(), want, rtol=1e-6), name
    assert TrainConfig(column_weights=(1, 3)).column_weights == (0.5, 1.5)  # mean 1
    for bad, msg in (((1.0, 0.0), r"column_weights\[1\] = 0.0 is not allowed.*> 0"),
                     ((float("nan"),), r"column_weights\[0\] = nan"), ((), "empty")):
        with pytest.raises(InputError, match=msg):
            TrainConfig(column_weights=bad)
    assert "column_weights" not in TrainConfig().to_json()  # older records compare equal

    # the point of it: one hidden unit can follow one of two unrelated targets (ln height,
    # ln tyre factor, each on half of the outputs); the weighted half gets it
    n = 500
    lo, hi = (np.log([domain.BOUNDS[k][j] for k in domain.CONTINUOUS]) for j in (0, 1))
    u = rng.random((n, len(lo)))
    x = domain.features(rng.integers(0, len(domain.SHAPES), n), np.exp(lo + u * (hi - lo)))
    half = domain.N_OUTPUTS // 2
    y = np.repeat(2 * u[:, [0, 3]], [half, domain.N_OUTPUTS - half], axis=1)
    tr, va, te = np.arange(300), np.arange(300, 400), np.arange(400, n)
    base = TrainConfig(hidden=(1,), n_members=2, max_epochs=40, patience=40, batch_size=32)
    err = {}
    for wa in (1.0, 10.0, 0.1):
        cfg = replace(base, column_weights=(wa,) * half + (1.0,) * (domain.N_OUTPUTS - half))
        ens, _ = fit(x[tr], y[tr], x[va], y[va], cfg)
        with torch.no_grad():
            p = ens.log_outputs(torch.as_tensor(x[te], dtype=torch.float32)).mean(0).numpy()
        e = np.abs(p - y[te])
        err[wa] = (float(np.median(e[:, :half])), float(np.median(e[:, half:])))
    assert err[10.0][0] < 0.6 * err[10.0][1] and err[0.1][1] < 0.6 * err[0.1][0], err
    assert err[10.0][0] < err[1.0][0] and err[0.1][1] < err[1.0][1], err
    with pytest.raises(InputError, match="column_weights has 3 entries; the network has "
                                         "184 outputs"):
        fit(x[tr], y[tr], x[va], y[va], replace(base, column_weights=(1, 2, 3)))


def test_validation_column_weights_come_from_the_validation_rows_only(toy_set, trained,
                                                                      tmp_path):
    from dataclasses import replace

    from surrogate.metrics import error_summary
    from surrogate.train import validation_column_weights

    df, model, _ = trained
    w, source = validation_column_weights(model, df, SMALL)
    va = split_frame(df, SMALL)["val"]
    s, c, y = arrays(df)
    med = np.array(list(error_summary(y[va], model.predict_arrays(s[va], c[va]).value_m_s)
                        ["median"].values()))
    assert np.allclose(w, med / med.mean(), rtol=1e-12) and np.isclose(np.mean(w), 1.0)
    assert source["n_validation"] == len(va) and source["model_dataset_hash"]
    # the test and training rows do not enter
    poisoned = df.copy()
    rows = df.index[np.r_[split_frame(df, SMALL)["test"], split_frame(df, SMALL)["train"]]]
    poisoned.loc[rows, list(domain.OUTPUT_COLUMNS)] *= 5.0
    assert validation_column_weights(model, poisoned, SMALL)[0] == w
    with pytest.raises(InputError, match="same split"):
        validation_column_weights(model, df, replace(SMALL, seed=1))
    # through train_dir: the weights and where they came from are in meta.json
    src = save_checkpoint(model.ensemble, tmp_path / "src", model.meta)
    cfg = replace(TINY, hidden=(64, 64), n_members=3)  # any architecture; SMALL's split
    out = train_dir(toy_set, tmp_path / "weighted", cfg, column_weights_from=src)
    meta = json.loads((out / META_FILE).read_text())
    assert np.allclose(meta["train_config"]["column_weights"], w)
    assert meta["column_weights_source"]["model"] == str(src)


# ------------------------------------------------------------------------ checkpoints

@pytest.mark.parametrize("fmt", ["torch", "safetensors"])
def test_checkpoint_round_trip_identical_predictions(trained, tmp_path, fmt):
    df, model, meta = trained
    out = save_checkpoint(model.ensemble, tmp_path / "m", meta, weights_format=fmt)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted([META_FILE, SAFETENSORS_FILE if fmt == "safetensors" else TORCH_FILE])
    # readable by every user of the install (mkdtemp and safetensors make private files)
    assert [oct(p.stat().st_mode & 0o777) for p in (out, *sorted(out.iterdir()))] == \
        ["0o755", "0o644", "0o644"]
    loaded = load_model(out)
    s, c, _ = arrays(df)
    a = model.predict_arrays(s, c)
    b = loaded.predict_arrays(s, c)
    assert np.array_equal(a.value_m_s, b.value_m_s) and np.array_equal(a.spread, b.spread)
    m = json.loads((out / META_FILE).read_text())
    assert m["format_version"] == FORMAT_VERSION and m["soil"] == "ducarne2017"
    assert m["architecture"]["hidden"] == [64, 64] and m["architecture"]["n_members"] == 3
    assert m["bounds"]["height_m"] == [0.025, 0.2]
    for key in ("dataset", "split", "metrics", "versions", "spread_threshold", "train_config"):
        assert key in m
    assert set(m["versions"]) >= {"code", "torch"}
    if fmt == "torch":  # readable by plain torch with weights_only=True
        state = torch.load(out / TORCH_FILE, weights_only=True)
        assert "y_mean" in state and "x_lo" in state  # scalers are buffers


def test_a_modal_model_round_trips_and_a_version_2_checkpoint_still_loads(toy_set, trained,
                                                                          tmp_path):
    df = load_dataset(toy_set)
    modal = TrainConfig(hidden=(16, 16), n_members=2, max_epochs=5, patience=5,
                        batch_size=32, features="modal")
    model, meta = train(df, modal)
    assert model.features == "modal"
    assert model.ensemble.config.n_features == domain.N_FEATURES + domain.N_MODAL
    s, c, y = arrays(df)
    x = domain.features(s, c)   # the "physics" columns only: refused, not trained on
    with pytest.raises(InputError, match="training rows have 22 features; features = "
                                         "'modal' has 110"):
        fit(x[:20], np.log(y[:20]), x[20:30], np.log(y[20:30]), modal)
    out = save_checkpoint(model.ensemble, tmp_path / "modal", meta, weights_format="torch")
    arch = json.loads((out / META_FILE).read_text())["architecture"]
    assert arch["features"] == "modal" and arch["n_features"] == 110
    loaded = load_model(out)
    assert loaded.features == "modal"
    a, b = model.predict_arrays(s, c), loaded.predict_arrays(s, c)
    assert np.array_equal(a.value_m_s, b.value_m_s)
    # batched prediction and log_members see the same features
    np.testing.assert_allclose(np.log(a.value_m_s),
                               loaded.log_members(s, c).mean(axis=0), rtol=0, atol=2e-5)
    # a checkpoint written before feature sets were recorded (format version 2): "physics"
    _, physics, physics_meta = trained
    old = save_checkpoint(physics.ensemble, tmp_path / "v2", physics_meta,
                          weights_format="torch")
    m = json.loads((old / META_FILE).read_text())
    del m["architecture"]["features"]
    (old / META_FILE).write_text(json.dumps(m | {"format_version": 2}))
    v2 = load_model(old)
    assert v2.ensemble.config.features == "physics"
    assert np.array_equal(v2.predict_arrays(s, c).value_m_s,
                          physics.predict_arrays(s, c).value_m_s)


def test_a_single_member_without_correction_gets_no_interval(toy_set):
    """One member has no spread: a factor times zero would be a zero-width "95 %" interval."""
    df = load_dataset(toy_set)
    one = TrainConfig(**(TINY.to_json() | {"n_members": 1, "hidden": TINY.hidden}))
    model, meta = train(df, one)
    assert meta["interval"]["factor"] is None and "no spread" in meta["interval"]["note"]
    s, c, _ = arrays(df)
    pred = model.predict_arrays(s[:5], c[:5])
    assert pred.half_width_ln is None and np.all(pred.spread == 0)
    assert meta["metrics"]["test"]["interval"] is None
    # two members do have one
    _, meta2 = train(df, TINY)
    assert meta2["interval"]["factor"] is not None


def test_train_dir_and_load_by_soil_id(toy_set, tmp_path, monkeypatch):
    small = load_dataset(toy_set)  # noqa: F841 - the set exists
    out = train_dir(toy_set, tmp_path / "models" / "ducarne2017", TINY)
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path))
    m = load_model("ducarne2017")
    assert m.path == out and m.soil == "ducarne2017"
    with pytest.raises(InputError, match="no registered surrogate.*registered: ducarne2017"):
        load_model("other-site")


class _Payload:
    """Unpickling this creates a marker file: proof that a load executed code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture
def checkpoint(trained, tmp_path):
    _, model, meta = trained
    return save_checkpoint(model.ensemble, tmp_path / "ckpt", meta, weights_format="torch")


def _fix_hash(ckpt):
    """Make meta.json vouch for whatever weights.pt now holds (an attacker can do that)."""
    import hashlib

    m = json.loads((ckpt / META_FILE).read_text())
    m["weights"]["sha256"] = hashlib.sha256((ckpt / TORCH_FILE).read_bytes()).hexdigest()
    (ckpt / META_FILE).write_text(json.dumps(m))


def test_refuses_pickle_payload_without_executing(checkpoint, tmp_path):
    marker = tmp_path / "EXECUTED"
    # a bare pickle in place of the weights
    (checkpoint / TORCH_FILE).write_bytes(pickle.dumps(_Payload(marker)))
    _fix_hash(checkpoint)
    with pytest.raises(InputError, match="not a torch zip archive"):
        load_model(checkpoint)
    # the same payload inside a genuine torch zip archive
    torch.save({"x_lo": _Payload(marker)}, checkpoint / TORCH_FILE)
    assert zipfile.is_zipfile(checkpoint / TORCH_FILE)
    _fix_hash(checkpoint)
    with pytest.raises(InputError, match="not a plain tensor state_dict"):
        load_model(checkpoint)
    # handed in directly as a file
    evil = tmp_path / "model.pkl"
    evil.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(InputError, match="not a single file"):
        load_model(evil)
    assert not marker.exists()


def test_refuses_truncated_and_foreign_files(checkpoint, tmp_path):
    w = checkpoint / TORCH_FILE
    good = w.read_bytes()
    w.write_bytes(good[: len(good) // 2])
    with pytest.raises(InputError, match="SHA-256.*truncated or replaced"):
        load_model(checkpoint)
    _fix_hash(checkpoint)  # even when meta.json is made to agree
    with pytest.raises(InputError, match="not a usable surrogate checkpoint"):
        load_model(checkpoint)
    w.write_bytes(good)
    _fix_hash(checkpoint)
    load_model(checkpoint)  # intact again
    m = json.loads((checkpoint / META_FILE).read_text())
    for other in (1, max(READ_FORMAT_VERSIONS) + 1):  # older (7 features) and newer
        (checkpoint / META_FILE).write_text(json.dumps(m | {"format_version": other}))
        with pytest.raises(InputError, match=f"format_version = {other}"):
            load_model(checkpoint)
    assert FORMAT_VERSION < EXPERTS_FORMAT_VERSION   # the version of an ensemble per shape
    (checkpoint / META_FILE).write_text(json.dumps(m | {"format_version": EXPERTS_FORMAT_VERSION}))
    with pytest.raises(InputError, match="go together"):
        load_model(checkpoint)
    (checkpoint / META_FILE).write_text("{broken json")
    with pytest.raises(InputError, match="does not parse as JSON"):
        load_model(checkpoint)
    (checkpoint / META_FILE).write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(InputError, match="format"):
        load_model(checkpoint)
    with pytest.raises(InputError, match="meta.json is missing"):
        load_model(tmp_path)
    # a state_dict of the wrong architecture
    (checkpoint / META_FILE).write_text(json.dumps(m))
    torch.save({"weights.0": torch.zeros(3)}, w)
    _fix_hash(checkpoint)
    with pytest.raises(InputError, match="do not match the architecture"):
        load_checkpoint(checkpoint)


def test_the_same_weights_are_the_same_safetensors_file(trained, tmp_path):
    """Saved again, the same weights give the same bytes, so the SHA-256 that meta.json
    (and a fine-tuning's ``init_from``) records names the weights. safetensors writes
    its metadata in a random order (safetensors/safetensors#584): with the two entries
    written before, about half of the saves differed."""
    df, model, meta = trained
    digests = {json.loads((save_checkpoint(model.ensemble, tmp_path / f"m{i}", meta,
                                           weights_format="safetensors") / META_FILE
                           ).read_text())["weights"]["sha256"] for i in range(8)}
    assert len(digests) == 1


def test_refuses_bad_safetensors(trained, tmp_path):
    _, model, meta = trained
    ckpt = save_checkpoint(model.ensemble, tmp_path / "st", meta, weights_format="safetensors")
    (ckpt / SAFETENSORS_FILE).write_bytes(b"\xff" * 64)
    m = json.loads((ckpt / META_FILE).read_text())
    import hashlib

    m["weights"]["sha256"] = hashlib.sha256(b"\xff" * 64).hexdigest()
    (ckpt / META_FILE).write_text(json.dumps(m))
    with pytest.raises(InputError, match="cannot be read"):
        load_model(ckpt)


def test_limit_distance_table_against_a_power_law():
    """y = a / r at every output: the limit distance of a limit L is a / L exactly (the
    log-log interpolation is exact for a power law), so a prediction 1.1 y puts it 0.1 a / L
    too far (never unsafe) and 0.8 y 0.2 a / L too close (unsafe where that exceeds 1 m)."""
    from surrogate.evaluate import limit_distance_table

    rng = np.random.default_rng(3)
    limit = 1e-4
    a = limit * rng.uniform(2.1, 23.0, 200)     # true limit distance 2.1-23 m
    r = domain.DISTANCES
    y = np.tile(a[:, None] / r[None, :], (1, 8))
    assert y.shape == (200, domain.N_OUTPUTS)
    d = a / limit
    rows = limit_distance_table(y, {"high": 1.1 * y, "low": 0.8 * y},
                                limits=(("test limit", "kbf_max", limit),), tol_m=1.0)
    high, low = rows
    assert high["n_inside"] == low["n_inside"] == 200
    over = np.minimum(1.1 * d, 24.0) - d
    assert high["median_error_m"] == pytest.approx(np.median(over), rel=1e-9)
    assert high["p95_error_m"] == pytest.approx(np.quantile(over, 0.95), rel=1e-9)
    assert high["unsafe"] == 0.0 and high["agree"] == pytest.approx(np.mean(over <= 1.0))
    assert low["median_error_m"] == pytest.approx(np.median(0.2 * d), rel=1e-9)
    assert low["unsafe"] == pytest.approx(np.mean(0.2 * d > 1.0))
    # the verdict "met beyond" is the same wherever both limit distances are inside 2-24 m
    assert low["status_agree"] == pytest.approx(np.mean(0.8 * d > 2.0))
    # with a band x exp(+-h): the limit distance moves to d exp(-+h) x the prediction's
    wide, narrow = np.full_like(y, np.log(1.2)), np.full_like(y, np.log(1.05))
    high_b, low_b = limit_distance_table(y, {"high": 1.1 * y, "low": 0.8 * y},
                                         limits=(("test limit", "kbf_max", limit),),
                                         half_widths={"high": wide, "low": narrow})
    assert high_b["band_coverage"] == 1.0       # 1.1 / 1.2 < 1 < 1.1 x 1.2
    assert low_b["band_coverage"] == 0.0        # 0.8 x 1.05 < 1
    width = np.minimum(1.1 * 1.2 * d, 24.0) - np.maximum(1.1 / 1.2 * d, 2.0)
    assert high_b["band_width_median_m"] == pytest.approx(np.median(width), rel=1e-9)
    assert high["band_coverage"] is None        # no band given
    # a limit above every value: met everywhere for both, no scenario inside
    (top,) = limit_distance_table(y, {"high": 1.1 * y}, limits=(("top", "ppv", 1.0),))
    assert top["status_agree"] == 1.0 and top["n_inside"] == 0


# ------------------------------------------------------------------- calibrated interval

def test_error_by_input_finds_where_the_error_is():
    from surrogate.evaluate import error_by_input_table

    rng = np.random.default_rng(3)
    n = 4000
    shape_idx = rng.integers(0, 3, n)
    lo = np.log([domain.BOUNDS[k][0] for k in domain.CONTINUOUS])
    hi = np.log([domain.BOUNDS[k][1] for k in domain.CONTINUOUS])
    cont = np.exp(lo + (hi - lo) * rng.random((n, 4)))
    # 1 % everywhere, 10 % for lengths of 4-6 m and for the Watts shape, in every cell
    bad = (cont[:, 1] > 4.0) & (cont[:, 1] < 6.0)
    err = np.where((bad | (shape_idx == 2))[:, None], 0.10, 0.01) * np.ones((1, 184))
    rows = error_by_input_table(shape_idx, cont, err, "m", domain.BOUNDS)
    by = {(r["input"], r["bin"]): r for r in rows}
    assert [by["shape", s]["median_rel_err"] for s in domain.SHAPES] == [0.01, 0.01, 0.10]
    length = [r for r in rows if r["input"] == "length_m"]
    edges = np.geomspace(1.0, 8.0, 9)
    assert [r["lo"] for r in length] == pytest.approx(edges[:-1])
    assert length[6]["bin"] == "4.76-6.17" and by["shape", "watts"]["lo"] is None
    assert sum(r["n_scenarios"] for r in length) == n
    for r in length:
        inside = (cont[:, 1] >= r["lo"]) & (cont[:, 1] < r["hi"])
        expect = err[inside, 0]
        assert r["n_scenarios"] == inside.sum()
        assert r["median_rel_err"] == pytest.approx(np.median(expect))
        assert r["p95_rel_err"] == pytest.approx(np.quantile(expect, 0.95))
    # the bins 3.67-4.76 and 4.76-6.17 m lie two thirds and nine tenths inside 4-6 m, and a
    # third of the rest is Watts: their median is the bad value, the others' the good one
    bad_bins = [r["lo"] for r in length if r["median_rel_err"] == 0.10]
    assert bad_bins == pytest.approx(edges[5:7])
    assert {r["median_rel_err"] for r in length} == {0.01, 0.10}
    # the speed does not matter: every speed bin has the same median (Watts third -> 1 %)
    assert {r["median_rel_err"] for r in rows if r["input"] == "speed_m_s"} == {0.01}


def test_conformal_factor_is_the_order_statistic_and_covers():
    from surrogate.metrics import conformal_factor, interval_coverage

    # n = 19 ratios 1..19 (shuffled): the 95 % factor is the ceil(20 x 0.95) = 19th smallest
    ratios = np.random.default_rng(0).permutation(np.arange(1.0, 20.0))[:, None]
    assert conformal_factor(ratios, np.ones_like(ratios), 0.95)[0] == 19.0
    assert conformal_factor(2 * ratios, 2 * np.ones_like(ratios), 0.5)[0] == 10.0
    assert np.isinf(conformal_factor(ratios[:18], np.ones((18, 1)), 0.95)[0])  # too few
    # ... and then a checkpoint stores no interval rather than an infinite one
    from surrogate.train import interval_calibration

    class Stub:
        interval_scale = "spread"

        def predict_arrays(self, shape_idx, cont):
            return type("P", (), {"value_m_s": np.full((len(cont), 2), 1.1),
                                  "spread": np.full((len(cont), 2), 0.1), "scale": None})()

    few = interval_calibration(Stub(), None, np.zeros((18, 4)), np.ones((18, 2)), 0.95)
    assert few["factor"] is None and "at least 19" in few["note"]
    enough = interval_calibration(Stub(), None, np.zeros((19, 4)), np.ones((19, 2)), 0.95)
    assert enough["factor"] == pytest.approx([10 * np.log(1.1)] * 2)
    with pytest.raises(ValueError, match="level = 1.0"):
        conformal_factor(ratios, ratios, 1.0)
    # exchangeable errors |N(0, (c sigma)^2)| with a spread sigma that is c times too small:
    # calibrated on one half, the interval holds 95 % of the other half (binomial 3 sigma)
    rng = np.random.default_rng(1)
    n, k, c = 4000, 6, 2.7
    sigma = rng.uniform(0.01, 0.2, (2 * n, k))
    err = np.abs(rng.normal(0.0, c * sigma))
    factor = conformal_factor(err[:n], sigma[:n], 0.95)
    assert factor == pytest.approx(c * 1.96, rel=0.06)   # the normal quantile, times c
    cov = interval_coverage(err[n:], factor * sigma[n:])
    assert np.all(np.abs(cov - 0.95) < 3 * np.sqrt(0.95 * 0.05 / n)), cov


def test_training_calibrates_the_interval_on_validation_and_calibrate_redoes_it(
        trained, toy_set, tmp_path):
    from surrogate.train import calibrate_dir

    df, model, meta = trained
    iv = meta["interval"]
    assert iv["level"] == 0.95 and iv["calibrated_on"] == "validation"
    assert iv["n_scenarios"] == meta["split"]["n_val"] and len(iv["factor"]) == domain.N_OUTPUTS
    assert all(0 < f < np.inf for f in iv["factor"])
    parts = split_frame(df, SMALL)
    s, c, y = arrays(df)
    te = parts["test"]
    pred = model.predict_arrays(s[te], c[te])
    np.testing.assert_allclose(pred.half_width_ln, pred.spread * np.float32(iv["factor"]),
                               rtol=1e-6)
    inside = np.abs(np.log(pred.value_m_s / y[te])) <= pred.half_width_ln
    assert meta["metrics"]["test"]["interval"]["coverage"] == pytest.approx(inside.mean())
    # held-out coverage near the level (about 150 validation and 150 test scenarios)
    assert 0.85 < inside.mean() < 1.0, inside.mean()
    res = model.predict([Scenario(Hump("watts", 0.1, 3.6), 40 / 3.6)])[0]
    assert {"ppv_rel", "ppv_rel_95", "kbf_max_rel_95"} == set(res.uncertainty)
    # a checkpoint without the interval gets the same one back from `surrogate calibrate`
    want = meta["interval"]
    ck = save_checkpoint(model.ensemble, tmp_path / "m",
                         {k: v for k, v in meta.items() if k != "interval"})
    assert load_model(ck).predict_arrays(s[te], c[te]).half_width_ln is None
    new = calibrate_dir(ck, toy_set, echo=None)
    assert new["interval"] == want
    # the rest of what training said about the held-out rows comes back unchanged too
    assert new["spread_threshold"] == meta["spread_threshold"]
    assert new["metrics"] == meta["metrics"]
    assert json.loads((ck / META_FILE).read_text())["interval"] == want
    assert (ck / META_FILE).stat().st_mode & 0o777 == 0o644
    other = tmp_path / "other"
    generate(other, n=30, seed=5, runner=ToyRunner(), progress=False, jobs=1)
    with pytest.raises(InputError, match="dataset hash differs"):
        calibrate_dir(ck, other, echo=None)


def test_max_of_components_is_the_largest_component_column_by_column():
    rng = np.random.default_rng(3)
    logs = rng.normal(size=(5, 7, domain.N_OUTPUTS))
    want = logs.copy()
    out = domain.max_of_components(logs)
    assert out is logs   # in place
    for ind in domain.INDICATORS:
        for k in range(len(domain.DISTANCES)):
            cols = [domain.OUTPUT_COLUMNS.index(f"{ind}_{c}_{int(domain.DISTANCES[k]):02d}m")
                    for c in ("x", "y", "z", "max")]
            np.testing.assert_array_equal(logs[..., cols[3]], want[..., cols[:3]].max(axis=-1))
            np.testing.assert_array_equal(logs[..., cols[:3]], want[..., cols[:3]])


def test_a_prediction_s_max_is_its_largest_component(trained):
    """As in the full solver (highfi.indicators: "max" is the largest of x, y, z): each
    member's "max" is the largest of the network's own x, y and z outputs, its components
    are the network's, and the prediction (both passes) is the members' mean of that."""
    df, model, _ = trained
    s, c, _ = arrays(df)
    blocks = [[domain.output_block(ind, comp) for comp in domain.OUT_COMPONENTS]
              for ind in domain.INDICATORS]
    for rows in (slice(0, 1), slice(0, 40)):   # the numpy and the torch pass
        x = torch.from_numpy(domain.features(s[rows], c[rows], np.float32, model.features))
        with torch.no_grad():
            raw = model.ensemble.log_outputs(x).numpy()   # the network's own outputs
        members = model.log_members(s[rows], c[rows])
        v = model.predict_arrays(s[rows], c[rows]).value_m_s
        np.testing.assert_allclose(np.log(v), members.mean(axis=0), rtol=0, atol=2e-5)
        for b in blocks:
            comps = np.stack([raw[..., blk] for blk in b[:3]])
            for blk in b[:3]:
                np.testing.assert_array_equal(members[..., blk], raw[..., blk])
            np.testing.assert_array_equal(members[..., b[3]], comps.max(axis=0))
            assert not np.array_equal(raw[..., b[3]], comps.max(axis=0))  # it did change
            # the mean of the members' maxima is never below the largest component's mean
            vc = np.stack([v[:, blk] for blk in b[:3]])
            assert np.all(v[:, b[3]] >= vc.max(axis=0) * (1 - 2e-6))


def test_output_block_names_its_columns():
    for ind in domain.INDICATORS:
        for comp in domain.OUT_COMPONENTS:
            names = domain.OUTPUT_COLUMNS[domain.output_block(ind, comp)]
            assert names == tuple(f"{ind}_{comp}_{int(d):02d}m" for d in domain.DISTANCES)


def test_a_components_network_learns_x_y_z_only_and_its_max_is_their_largest(
        toy_set, trained, tmp_path):
    """``outputs="components"``: the network has the 138 x, y, z outputs, the "max"
    columns of the training set never reach the loss, and the prediction's "max" is the
    members' largest component, as for an "all" network; its checkpoint (format 4)
    round-trips, and an architecture whose outputs and width disagree is refused."""
    from dataclasses import replace

    df = load_dataset(toy_set)
    s, c, y = arrays(df)
    x = domain.features(s, c)
    logy = np.log(y)
    parts = split_frame(df, TINY)
    tr, va = parts["train"], parts["val"]
    cfg = replace(TINY, outputs="components")
    ens, _ = fit(x[tr], logy[tr], x[va], logy[va], cfg)
    assert ens.config.n_outputs == domain.N_COMPONENT_OUTPUTS == 138
    assert ens.weights[-1].shape[-1] == 138 and ens.y_mean.shape == (138,)
    # the "max" columns do not enter: garbage there gives the same weights bit for bit ...
    garbage = logy.copy()
    garbage[:, domain.MAX_J] = np.random.default_rng(0).normal(size=(len(y), 46))
    same, _ = fit(x[tr], garbage[tr], x[va], garbage[va], cfg)
    assert all(torch.equal(a, b) for a, b in zip(ens.parameters(), same.parameters(),
                                                 strict=True))
    # ... while an "all" network trains on them (the check can fail)
    full, _ = fit(x[tr], logy[tr], x[va], logy[va], TINY)
    other, _ = fit(x[tr], garbage[tr], x[va], garbage[va], TINY)
    assert not torch.equal(full.weights[0], other.weights[0])
    # the network's outputs are the prediction's x, y, z; its "max" their largest
    model, meta = train(df, cfg)
    rows = slice(0, 40)
    xt = torch.from_numpy(domain.features(s[rows], c[rows], np.float32))
    with torch.no_grad():
        raw = model.ensemble.log_outputs(xt).numpy()       # (members, 40, 138)
    members = model.log_members(s[rows], c[rows])
    assert members.shape == (2, 40, domain.N_OUTPUTS)
    np.testing.assert_array_equal(members[..., domain.COMPONENT_J], raw)
    for ind in domain.INDICATORS:
        comps = np.stack([members[..., domain.output_block(ind, k)] for k in domain.COMPONENTS])
        np.testing.assert_array_equal(members[..., domain.output_block(ind, "max")],
                                      comps.max(axis=0))
    for n in (1, 40):   # the numpy and the torch pass
        np.testing.assert_allclose(np.log(model.predict_arrays(s[:n], c[:n]).value_m_s),
                                   members[:, :n].mean(axis=0), rtol=0, atol=2e-5)
    assert meta["metrics"]["test"]["n_scenarios"] > 0
    assert len(meta["metrics"]["test"]["per_output"]["median"]) == domain.N_OUTPUTS
    assert len(meta["interval"]["factor"]) == domain.N_OUTPUTS
    assert meta["train_config"]["outputs"] == "components"
    assert "outputs" not in TINY.to_json()   # older records compare equal
    # checkpoint
    out = save_checkpoint(model.ensemble, tmp_path / "components", meta, weights_format="torch")
    m = json.loads((out / META_FILE).read_text())
    assert m["format_version"] == FORMAT_VERSION == 5
    assert m["architecture"]["outputs"] == "components" and m["architecture"]["n_outputs"] == 138
    loaded = load_model(out)
    a, b = model.predict_arrays(s, c), loaded.predict_arrays(s, c)
    assert np.array_equal(a.value_m_s, b.value_m_s) and np.array_equal(a.spread, b.spread)
    for arch, why in (({"outputs": "all"}, "n_outputs = 138 does not match outputs = 'all'"),
                      ({"outputs": "maxima"}, "outputs = 'maxima' is not known")):
        (out / META_FILE).write_text(json.dumps(m | {"architecture": m["architecture"] | arch}))
        with pytest.raises(InputError, match=why):
            load_model(out)
    # the weights of an earlier model's validation errors: one per network output
    _, src_model, _ = trained
    src = save_checkpoint(src_model.ensemble, tmp_path / "src", src_model.meta)
    wdir = train_dir(toy_set, tmp_path / "weighted", replace(cfg, seed=SMALL.seed),
                     column_weights_from=src)
    assert len(json.loads((wdir / META_FILE).read_text())["train_config"]
               ["column_weights"]) == 138
    with pytest.raises(InputError, match="outputs = 'maxima' is not known"):
        TrainConfig(outputs="maxima")
    with pytest.raises(InputError, match=r"y_train has shape \(10, 138\)"):
        fit(x[:10], logy[:10, domain.COMPONENT_J], x[10:20], logy[10:20], cfg)


def test_heads_are_a_shared_trunk_and_a_network_per_component(toy_set, tmp_path):
    """``heads="component"``: the first ``trunk_layers`` hidden layers shared, the others
    and the output layer one head each for x, y and z. Its outputs against the same
    network written out in numpy, head by head; a head's weights move its component's
    outputs only; it trains, predicts as its members, round-trips (format 5), and
    ``surrogate pool`` refuses it."""
    from dataclasses import replace

    from scipy.special import expit

    from surrogate.model import Ensemble, ModelConfig
    from surrogate.pool import pool_dir

    rng = np.random.default_rng(2)
    cfg = ModelConfig(hidden=(12, 10, 8), n_members=2, outputs="components",
                      heads="component", trunk_layers=1)
    torch.manual_seed(0)
    ens = Ensemble(cfg).eval()
    lo = rng.uniform(-3, -1, domain.N_FEATURES)
    hi = lo + rng.uniform(1, 4, domain.N_FEATURES)
    mean, std = rng.uniform(-16, -9, 138), rng.uniform(0.3, 2, 138)
    ens.set_scalers(lo, hi, mean, std)
    x = rng.uniform(-3, 3, (25, domain.N_FEATURES))
    with torch.no_grad():
        got = ens.log_outputs(torch.as_tensor(x, dtype=torch.float32)).numpy()

    def silu(z):
        return z * expit(z)

    w = [t.detach().double().numpy() for t in ens.weights]
    b = [t.detach().double().numpy() for t in ens.biases]
    hw = [t.detach().double().numpy() for t in ens.head_weights]
    hb = [t.detach().double().numpy() for t in ens.head_biases]
    assert len(w) == 1 and [t.shape for t in hw] == [(2, 3, 12, 10), (2, 3, 10, 8),
                                                     (2, 3, 8, 46)]
    xs = 2 * (x - lo) / (hi - lo) - 1
    for k in range(2):
        trunk = silu(xs @ w[0][k] + b[0][k])
        for g, cols in enumerate(domain.HEAD_GROUPS["component"]):
            z = silu(silu(trunk @ hw[0][k, g] + hb[0][k, g]) @ hw[1][k, g] + hb[1][k, g])
            out = (z @ hw[2][k, g] + hb[2][k, g]) * std[cols] + mean[cols]
            np.testing.assert_allclose(got[k][:, cols], out, rtol=0, atol=2e-5)
    # the y head's weights move the y outputs only
    with torch.no_grad():
        ens.head_weights[2][:, 1] += 0.5
        moved = ens.log_outputs(torch.as_tensor(x, dtype=torch.float32)).numpy()
    cols_y = domain.HEAD_GROUPS["component"][1]
    others = np.setdiff1d(np.arange(138), cols_y)
    np.testing.assert_array_equal(moved[..., others], got[..., others])
    assert np.abs(moved[..., cols_y] - got[..., cols_y]).min() > 0
    # trained, predicted, saved and loaded
    df = load_dataset(toy_set)
    tiny = replace(TINY, outputs="components", heads="component", trunk_layers=1)
    assert tiny.to_json()["heads"] == "component" and "heads" not in TINY.to_json()
    model, meta = train(df, tiny)
    assert model.ensemble.config.heads == "component"
    s, c, _ = arrays(df)
    members = model.log_members(s[:40], c[:40])
    for n in (1, 40):   # the numpy and the torch pass
        np.testing.assert_allclose(np.log(model.predict_arrays(s[:n], c[:n]).value_m_s),
                                   members[:, :n].mean(axis=0), rtol=0, atol=2e-5)
    out = save_checkpoint(model.ensemble, tmp_path / "heads", meta)
    m = json.loads((out / META_FILE).read_text())
    assert m["format_version"] == FORMAT_VERSION == 5
    assert m["architecture"]["heads"] == "component" and m["architecture"]["trunk_layers"] == 1
    a, b2 = model.predict_arrays(s, c), load_model(out).predict_arrays(s, c)
    assert np.array_equal(a.value_m_s, b2.value_m_s) and np.array_equal(a.spread, b2.spread)
    # pooled with itself (tests/test_surrogate_pool.py has the rest): the same prediction
    pool_dir([out, out], toy_set, tmp_path / "pooled", echo=None)
    twice = load_model(tmp_path / "pooled")
    assert twice.ensemble.config.heads == "component" and twice.ensemble.config.n_members == 4
    np.testing.assert_allclose(twice.predict_arrays(s, c).value_m_s, a.value_m_s, rtol=2e-5)
    for bad, why in (({"outputs": "all"}, "heads = 'component' needs outputs = 'components'"),
                     ({"trunk_layers": 4}, "trunk_layers = 4: allowed 1-3"),
                     ({"heads": "none"}, "trunk_layers = 1 is set but heads = 'none'")):
        with pytest.raises(InputError, match=why):
            ModelConfig(**{**dict(hidden=(12, 10, 8), outputs="components",
                                  heads="component", trunk_layers=1), **bad})
