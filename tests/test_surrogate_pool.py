"""Pooling ensembles (``surrogate pool``): the pooled members predict what their sources'
members predict, the pooled prediction is the mean and spread over all of them, the
output scaling of another source is re-expressed exactly, held-out figures are computed
for the pooled ensemble, and checkpoints that do not pool are refused by name."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from highfi.errors import InputError
from surrogate import domain, load_model
from surrogate.dataset import arrays, generate, load_dataset
from surrogate.metrics import relative_error
from surrogate.model import Ensemble, ModelConfig, load_checkpoint, save_checkpoint
from surrogate.pool import check_poolable, pool_dir, pool_ensembles
from surrogate.toy import ToyRunner
from surrogate.train import TrainConfig, calibrate_dir, split_frame, train

torch.set_num_threads(1)

TINY = TrainConfig(hidden=(16, 16), n_members=2, max_epochs=8, patience=8, batch_size=32)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """A toy set and three checkpoints trained on it with the same split (the seed sets
    it): "all" outputs, "components" outputs, and a 3-member "all" one."""
    root = tmp_path_factory.mktemp("pool")
    data = root / "data"
    generate(data, n=300, seed=0, runner=ToyRunner(), progress=False, jobs=1)
    df = load_dataset(data)
    dirs = {}
    for name, cfg in (("all", TINY), ("components", replace(TINY, outputs="components")),
                      ("three", replace(TINY, n_members=3))):
        model, meta = train(df, cfg)
        dirs[name] = save_checkpoint(model.ensemble, root / name, meta)
    return data, df, dirs


def _members(path, s, c) -> np.ndarray:
    return load_model(path).log_members(s, c)


def test_pooled_members_are_their_sources_and_the_prediction_their_mean(toy, tmp_path):
    data, df, dirs = toy
    s, c, y = arrays(df)
    out = tmp_path / "pooled"
    meta = pool_dir([dirs["all"], dirs["components"], dirs["three"]], data, out, echo=None)
    pooled = load_model(out)
    cfg = pooled.ensemble.config
    assert cfg.n_members == 7 and cfg.outputs == "components" and cfg.hidden == (16, 16)
    # member for member what the sources predict ("max" the largest component in both)
    ref = np.concatenate([_members(dirs[k], s, c) for k in ("all", "components", "three")])
    got = pooled.log_members(s, c)
    assert got.shape == (7, len(df), domain.N_OUTPUTS)
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5)
    # the prediction: mean and population spread of the seven, computed here from the sources
    for rows in (slice(0, 1), slice(None)):   # the numpy pass and the torch pass
        pred = pooled.predict_arrays(s[rows], c[rows])
        np.testing.assert_allclose(np.log(pred.value_m_s), ref[:, rows].mean(axis=0),
                                   rtol=0, atol=2e-5)
        np.testing.assert_allclose(pred.spread, ref[:, rows].std(axis=0), rtol=0, atol=2e-5)
    # the held-out figures are the pooled ensemble's, on the sources' test split
    te = split_frame(df, TINY)["test"]
    err = relative_error(y[te], pooled.predict_arrays(s[te], c[te]).value_m_s)
    test = meta["metrics"]["test"]
    assert test["n_scenarios"] == len(te) > 0
    assert test["overall_median"] == pytest.approx(float(np.median(err)), rel=1e-6)
    assert test["worst_p95"] == pytest.approx(float(np.quantile(err, 0.95, axis=0).max()),
                                              rel=1e-6)
    assert len(meta["interval"]["factor"]) == domain.N_OUTPUTS
    # and `surrogate calibrate` on the pooled checkpoint says the same
    again = calibrate_dir(out, data, echo=None)
    assert again["metrics"] == meta["metrics"] and again["interval"] == meta["interval"]
    assert again["spread_threshold"] == meta["spread_threshold"]
    # what it came from
    srcs = meta["pooled_from"]
    assert [r["n_members"] for r in srcs] == [2, 2, 3]
    assert [r["outputs"] for r in srcs] == ["all", "components", "all"]
    for r, k in zip(srcs, ("all", "components", "three"), strict=True):
        assert r["weights_sha256"] == json.loads((dirs[k] / "meta.json").read_text())[
            "weights"]["sha256"]
    assert len(meta["history"]["best_epoch"]) == 7
    assert meta["dataset"] == json.loads((dirs["all"] / "meta.json").read_text())["dataset"]


def test_an_ensemble_pooled_with_itself_predicts_what_it_did(toy, tmp_path):
    data, df, dirs = toy
    s, c, _ = arrays(df)
    out = pool_dir([dirs["all"], dirs["all"]], data, tmp_path / "twice", echo=None)
    twice = load_model(tmp_path / "twice")
    assert twice.ensemble.config.outputs == "all" and out["architecture"]["n_members"] == 4
    a, b = load_model(dirs["all"]).predict_arrays(s, c), twice.predict_arrays(s, c)
    np.testing.assert_allclose(b.value_m_s, a.value_m_s, rtol=2e-5)
    np.testing.assert_allclose(b.spread, a.spread, rtol=0, atol=2e-5)
    # the same output scaling: the weights are copied bit for bit
    one = load_model(dirs["all"]).ensemble
    for w1, w2 in zip(one.weights, twice.ensemble.weights, strict=True):
        assert torch.equal(w2[:2], w1) and torch.equal(w2[2:], w1)
    for b1, b2 in zip(one.biases, twice.ensemble.biases, strict=True):
        assert torch.equal(b2[2:], b1)


@pytest.mark.parametrize("heads", ["none", "component"])
def test_another_output_scaling_is_re_expressed(heads):
    """Sources with different output standardisations (as ensembles trained on other rows
    would have): each pooled member gives its source's ln outputs, on the shared columns;
    with heads, each head's last layer is re-expressed for its own columns."""
    rng = np.random.default_rng(4)
    x = torch.as_tensor(rng.uniform(-1, 1, (50, domain.N_FEATURES)), dtype=torch.float32)
    ens = []
    kinds = ("all", "components") if heads == "none" else ("components", "components")
    for k, outputs in enumerate(kinds):
        torch.manual_seed(k)
        cfg = (ModelConfig(hidden=(12,), n_members=2, outputs=outputs) if heads == "none"
               else ModelConfig(hidden=(12, 10), n_members=2, outputs=outputs, heads=heads,
                                trunk_layers=1))
        e = Ensemble(cfg).eval()
        n = e.config.n_outputs
        e.set_scalers(np.full(domain.N_FEATURES, -1.0), np.ones(domain.N_FEATURES),
                      rng.uniform(-18, -8, n), rng.uniform(0.2, 3, n))
        ens.append(e)
    pooled = pool_ensembles(ens)
    assert pooled.config.outputs == "components" and pooled.config.n_members == 4
    with torch.inference_mode():
        got = pooled.log_outputs(x).numpy()
        first = ens[0].log_outputs(x).numpy()
        want = np.concatenate([first if heads != "none" else first[..., domain.COMPONENT_J],
                               ens[1].log_outputs(x).numpy()])
        folded = pooled.folded()(x).numpy()   # the prediction's network says the same
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-5)
    np.testing.assert_allclose(folded, want, rtol=0, atol=5e-5)
    # the first source's scaling is the pooled one's; the second's layer is not a copy
    np.testing.assert_array_equal(pooled.y_mean.numpy(), ens[0].y_mean.numpy()[
        slice(None) if heads != "none" else domain.COMPONENT_J])
    last = "head_weights" if heads != "none" else "weights"
    assert pooled.config.heads == heads
    cols = slice(None) if heads != "none" else torch.from_numpy(domain.COMPONENT_J)
    assert torch.equal(getattr(pooled, last)[-1][:2], getattr(ens[0], last)[-1][..., cols])
    assert not torch.equal(getattr(pooled, last)[-1][2:], getattr(ens[1], last)[-1])
    for w_p, w_0, w_1 in zip(pooled.weights[:-1] if heads == "none" else pooled.weights,
                             ens[0].weights, ens[1].weights, strict=False):
        assert torch.equal(w_p, torch.cat([w_0, w_1]))   # hidden (trunk) layers: copies


def test_ensembles_with_heads_pool(toy, tmp_path):
    """Two trainings with heads per component pool into one ensemble with heads whose
    members are their sources'; heads and a plain network do not pool."""
    data, df, dirs = toy
    s, c, _ = arrays(df)
    cfg = replace(TINY, hidden=(16, 16, 16), outputs="components", heads="component",
                  trunk_layers=2)
    srcs = []
    for k, init in enumerate((None, 5)):
        model, meta = train(df, replace(cfg, init_seed=init))
        srcs.append(save_checkpoint(model.ensemble, tmp_path / f"heads{k}", meta))
    meta = pool_dir(srcs, data, tmp_path / "pooled", echo=None)
    pooled = load_model(tmp_path / "pooled")
    pc = pooled.ensemble.config
    assert (pc.heads, pc.trunk_layers, pc.n_members) == ("component", 2, 4)
    assert meta["architecture"]["heads"] == "component"
    ref = np.concatenate([_members(d, s, c) for d in srcs])
    np.testing.assert_allclose(pooled.log_members(s, c), ref, rtol=0, atol=2e-5)
    for rows in (slice(0, 1), slice(None)):   # the numpy pass and the torch pass
        pred = pooled.predict_arrays(s[rows], c[rows])
        np.testing.assert_allclose(np.log(pred.value_m_s), ref[:, rows].mean(axis=0),
                                   rtol=0, atol=2e-5)
        np.testing.assert_allclose(pred.spread, ref[:, rows].std(axis=0), rtol=0, atol=2e-5)
    for name, other in (("plain", replace(cfg, heads="none", trunk_layers=None)),
                        ("trunk1", replace(cfg, trunk_layers=1))):
        model, m = train(df, other)
        refused = save_checkpoint(model.ensemble, tmp_path / name, m)
        what = "heads = 'none'" if name == "plain" else "trunk_layers = 1"
        with pytest.raises(InputError, match=f"architecture {what}"):
            pool_dir([srcs[0], refused], data, tmp_path / "p", echo=None)
    assert not (tmp_path / "p").exists()


def test_checkpoints_that_do_not_pool_are_refused_by_name(toy, tmp_path):
    data, df, dirs = toy
    other_data = tmp_path / "other"
    generate(other_data, n=60, seed=3, runner=ToyRunner(), progress=False, jobs=1)
    other_df = load_dataset(other_data)

    def ckpt(name, cfg, frame=df):
        model, meta = train(frame, cfg)
        return save_checkpoint(model.ensemble, tmp_path / name, meta)

    with pytest.raises(InputError, match="pooling needs at least two"):
        pool_dir([dirs["all"]], data, tmp_path / "p", echo=None)
    with pytest.raises(InputError, match="dataset hash"):
        pool_dir([dirs["all"], ckpt("other-set", TINY, other_df)], data, tmp_path / "p",
                 echo=None)
    with pytest.raises(InputError, match=r"architecture hidden = \(8, 8\)"):
        pool_dir([dirs["all"], ckpt("narrow", replace(TINY, hidden=(8, 8)))], data,
                 tmp_path / "p", echo=None)
    with pytest.raises(InputError, match="architecture features = 'modal'"):
        pool_dir([dirs["all"], ckpt("modal", replace(TINY, features="modal"))], data,
                 tmp_path / "p", echo=None)
    with pytest.raises(InputError, match="has split = .*'seed': 7"):
        pool_dir([dirs["all"], ckpt("split", replace(TINY, seed=7))], data, tmp_path / "p",
                 echo=None)
    # another initialisation on the same split pools (init_seed leaves the split alone)
    ok = pool_dir([dirs["all"], ckpt("init", replace(TINY, init_seed=7))], data,
                  tmp_path / "ok", echo=None)
    assert ok["architecture"]["n_members"] == 4
    assert ok["pooled_from"][1]["train_config"]["init_seed"] == 7
    with pytest.raises(InputError, match="train_config spread_quantile = 0.9"):
        pool_dir([dirs["all"], ckpt("quantile", replace(TINY, spread_quantile=0.9))], data,
                 tmp_path / "p", echo=None)
    with pytest.raises(InputError, match="is not the training set of the models"):
        pool_dir([dirs["all"], dirs["components"]], other_data, tmp_path / "p", echo=None)
    assert not (tmp_path / "p").exists()
    # inputs scaled otherwise (the bounds set the scaling, so only a doctored checkpoint)
    a, meta_a = load_checkpoint(dirs["all"])
    b, meta_b = load_checkpoint(dirs["components"])
    with torch.no_grad():
        b.x_lo += 0.1
    with pytest.raises(InputError, match=r"scales its inputs otherwise \(x_lo\)"):
        check_poolable([(dirs["all"], a, meta_a), (dirs["components"], b, meta_b)])
