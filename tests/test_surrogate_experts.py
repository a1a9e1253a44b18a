"""An ensemble per hump shape (``surrogate train --shape``, ``surrogate experts``,
surrogate/experts.py): a shape's checkpoint is trained, validated and tested on its shape's
rows of the whole set's split only, and the composite predicts each scenario with its
shape's checkpoint (checked against each checkpoint's own predictions and against the
test figures computed here); what is not such a composite is refused."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from highfi.errors import InputError
from highfi.road import Hump
from highfi.scenario import Scenario
from surrogate import domain, load_model
from surrogate.cli import build_parser, main
from surrogate.correct import correct_dir
from surrogate.dataset import arrays, generate, load_dataset
from surrogate.experts import ExpertsModel, experts_dir
from surrogate.metrics import error_summary
from surrogate.model import META_FILE, load_checkpoint, save_checkpoint
from surrogate.toy import ToyRunner
from surrogate.train import OUTSIDE, TrainConfig, calibrate_dir, split_labels, train

torch.set_num_threads(1)

TINY = TrainConfig(hidden=(16, 16), n_members=2, max_epochs=30, patience=30, batch_size=32)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """A toy set of 600 scenarios and one tiny checkpoint per shape (the last corrected)."""
    root = tmp_path_factory.mktemp("experts")
    data = root / "data"
    generate(data, n=600, seed=0, runner=ToyRunner(), progress=False, jobs=1)
    df = load_dataset(data)
    dirs = {}
    for shape in domain.SHAPES:
        cfg = TrainConfig(**(TINY.to_json() | {"shape": shape, "hidden": TINY.hidden}))
        model, meta = train(df, cfg)
        dirs[shape] = save_checkpoint(model.ensemble, root / shape, meta)
    correct_dir(dirs["watts"], data, echo=None)
    return root, data, df, dirs


def test_a_shape_checkpoint_is_trained_and_tested_on_its_shape_only(toy):
    _, _, df, dirs = toy
    whole = split_labels(df, {"seed": 0, "val_fraction": 0.15, "test_fraction": 0.15})
    shapes = df["shape"].astype(str).to_numpy()
    for shape, d in dirs.items():
        _, meta = load_checkpoint(d)
        assert meta["split"]["shape"] == shape and meta["train_config"]["shape"] == shape
        lab = split_labels(df, meta["split"])
        mine = shapes == shape
        # its own rows keep the whole split's labels; the others are outside
        np.testing.assert_array_equal(lab[mine], whole[mine])
        assert np.all(lab[~mine] == OUTSIDE)
        for k, name in enumerate(("train", "val", "test")):
            assert meta["split"][f"n_{name}"] == np.sum(mine & (whole == k)) > 0
        assert meta["metrics"]["test"]["n_scenarios"] == np.sum(mine & (whole == 2))
    # a corrected shape checkpoint's table holds its own shape's training rows only
    _, meta = load_checkpoint(dirs["watts"])
    assert meta["correction"]["n_rows"] == np.sum((shapes == "watts") & (whole == 0))
    # a configuration of all shapes records no shape (older records compare equal)
    assert "shape" not in TrainConfig().to_json()
    with pytest.raises(InputError, match="shape = 'round'.*flat-top"):
        TrainConfig(shape="round")


def test_a_shape_checkpoint_is_out_of_domain_for_the_other_shapes(toy):
    _, _, df, dirs = toy
    model = load_model(dirs["half-sine"])
    s, c, _ = arrays(df)
    pred = model.predict_arrays(s[:60], c[:60])
    assert np.array_equal(pred.in_domain & (s[:60] != 1), np.zeros(60, bool))
    assert pred.in_domain[s[:60] == 1].any()
    other = Scenario(Hump("watts", 0.08, 3.6), 30 / 3.6)
    assert any("'watts'" in why and "'half-sine' humps only" in why
               for why in model.domain_report(other))


def test_the_composite_predicts_each_shape_with_its_own_checkpoint(toy, tmp_path):
    root, data, df, dirs = toy
    out = tmp_path / "experts"
    # any order of the three; the evaluation of a source is not copied
    (dirs["flat-top"] / "evaluation").mkdir(exist_ok=True)
    meta = experts_dir([dirs["watts"], dirs["flat-top"], dirs["half-sine"]], data, out,
                       echo=None)
    assert sorted(p.name for p in out.iterdir()) == sorted([META_FILE, *domain.SHAPES])
    assert not (out / "flat-top" / "evaluation").exists()
    model = load_model(out)
    assert isinstance(model, ExpertsModel) and model.soil == "ducarne2017"
    assert model.experts["watts"].correction is not None
    assert model.experts["flat-top"].correction is None
    s, c, y = arrays(df)
    pred = model.predict_arrays(s, c)
    # row by row what the shape's own checkpoint, loaded alone, predicts
    for k, shape in enumerate(domain.SHAPES):
        own = load_model(dirs[shape])
        rows = np.flatnonzero(s == k)
        p = own.predict_arrays(s[rows], c[rows])
        np.testing.assert_allclose(pred.value_m_s[rows], p.value_m_s, rtol=1e-6)
        np.testing.assert_array_equal(pred.in_domain[rows], p.in_domain)
        np.testing.assert_allclose(pred.half_width_ln[rows], p.half_width_ln, rtol=1e-6)
    # the test figures are those of the whole test split, computed here from them
    te = split_labels(df, meta["split"]) == 2
    assert meta["split"]["n_test"] == te.sum() and "shape" not in meta["split"]
    want = error_summary(y[te], pred.value_m_s[te])
    test = meta["metrics"]["test"]
    assert test["n_scenarios"] == te.sum()
    assert test["worst_p95"] == pytest.approx(want["worst_p95"], rel=1e-6)
    assert test["overall_median"] == pytest.approx(want["overall_median"], rel=1e-6)
    assert "coverage" in test["interval"]
    # scenarios: one by one equals the batch, and the documents carry the interval
    scen = [Scenario(Hump(domain.SHAPES[i % 3], 0.04 + 0.01 * i, 2.0 + 0.3 * i),
                     (20 + 3 * i) / 3.6) for i in range(7)]
    batch = model.predict(scen)
    for sc, r in zip(scen, batch, strict=True):
        one = model.predict([sc])[0]
        assert one.source == r.source == "surrogate"
        np.testing.assert_allclose(one.ppv_m_s["max"], r.ppv_m_s["max"], rtol=1e-6)
        assert "ppv_rel_95" in r.uncertainty and r.in_domain == one.in_domain
    assert model.domain_report(scen[0]) == load_model(dirs["flat-top"]).domain_report(scen[0])
    far = Scenario(Hump("half-sine", 0.5, 3.0), 30 / 3.6)
    assert any("height" in why for why in model.domain_report(far))
    # the planner's estimate (what the app serves) reads it as any checkpoint
    from planner.core import surrogate_estimate

    est = surrogate_estimate(model, scen[2])
    assert est.source == "surrogate" and "calibrated 95 % interval" in est.band_note
    assert "held the full solver's value" in est.band_note
    np.testing.assert_allclose(est.doc["ppv_mm_s"]["max"], 1e3 * batch[2].ppv_m_s["max"],
                               rtol=1e-5)
    assert surrogate_estimate(model, far).reasons


def test_what_is_not_an_ensemble_per_shape_is_refused(toy, tmp_path):
    root, data, df, dirs = toy
    with pytest.raises(InputError, match="both of the 'watts' shape"):
        experts_dir([dirs["watts"], dirs["watts"], dirs["half-sine"]], data, tmp_path / "a",
                    echo=None)
    with pytest.raises(InputError, match="give one checkpoint for each of"):
        experts_dir([dirs["watts"], dirs["half-sine"]], data, tmp_path / "a", echo=None)
    whole, meta = train(df, TINY)
    all_dir = save_checkpoint(whole.ensemble, tmp_path / "whole", meta)
    with pytest.raises(InputError, match="of all shapes; give checkpoints trained with"):
        experts_dir([all_dir, dirs["watts"], dirs["half-sine"]], data, tmp_path / "a",
                    echo=None)
    other_split = TrainConfig(**(TINY.to_json() | {"shape": "flat-top", "seed": 3,
                                                   "hidden": TINY.hidden}))
    m, mt = train(df, other_split)
    odd = save_checkpoint(m.ensemble, tmp_path / "odd", mt)
    with pytest.raises(InputError, match="another split"):
        experts_dir([odd, dirs["watts"], dirs["half-sine"]], data, tmp_path / "a", echo=None)
    # a composite is whole: its parts are checked, its names cannot point elsewhere
    out = tmp_path / "experts"
    experts_dir(list(dirs.values()), data, out, echo=None)
    with pytest.raises(InputError, match="surrogate experts.*load it with load_model"):
        load_checkpoint(out)
    with pytest.raises(InputError, match="ensemble per hump shape: calibrate each"):
        calibrate_dir(out, data)
    with pytest.raises(InputError, match="is an ensemble per shape; give checkpoints"):
        experts_dir([out, dirs["watts"], dirs["half-sine"]], data, tmp_path / "a", echo=None)
    bad = tmp_path / "bad"
    for why, edit in (("not a sub-directory name",
                       lambda d: d["experts"]["models"].update(watts="../x")),
                      ("go together", lambda d: d.update(format_version=5)),
                      ("experts must be", lambda d: d.update(experts={"by": "speed"}))):
        shutil.rmtree(bad, ignore_errors=True)
        shutil.copytree(out, bad)
        doc = json.loads((bad / META_FILE).read_text())
        edit(doc)
        (bad / META_FILE).write_text(json.dumps(doc))
        with pytest.raises(InputError, match=f"not a usable surrogate checkpoint.*{why}"):
            load_model(bad)
    shutil.rmtree(bad)
    shutil.copytree(out, bad)
    w = bad / "half-sine" / "model.safetensors"
    if not w.exists():
        w = bad / "half-sine" / "weights.pt"
    w.write_bytes(w.read_bytes()[:-10])
    with pytest.raises(InputError, match="half-sine.*SHA-256"):
        load_model(bad)
    shutil.rmtree(bad)
    shutil.copytree(out, bad)
    shutil.rmtree(bad / "flat-top")
    shutil.copytree(dirs["watts"], bad / "flat-top")   # the wrong shape under a name
    with pytest.raises(InputError, match="trained on 'watts'"):
        load_model(bad)


def test_cli_train_shape_and_experts(toy, tmp_path, capsys):
    root, data, df, dirs = toy
    # the CLI's choices are the surrogate's shapes (written out to keep the CLI light)
    train_parser = build_parser()._subparsers._group_actions[0].choices["train"]
    choices = next(a.choices for a in train_parser._actions if a.dest == "shape")
    assert tuple(choices) == domain.SHAPES
    out = tmp_path / "cli-watts"
    assert main(["train", "--data", str(data), "--out", str(out), "--hidden", "8",
                 "--members", "2", "--epochs", "3", "--patience", "3", "--quiet",
                 "--shape", "watts"]) == 0
    assert load_model(out).shape == "watts"
    assert main(["experts", str(dirs["flat-top"]), str(dirs["half-sine"]), str(out),
                 "--data", str(data), "--out", str(tmp_path / "cli")]) == 0
    printed = capsys.readouterr().out
    assert "an ensemble per shape (flat-top 2 members, half-sine 2 members, watts 2 members)" \
        in printed and "test split" in printed
    # surrogate evaluate reads it as any checkpoint (all shapes' test rows)
    assert main(["evaluate", "--model", str(tmp_path / "cli"), "--data", str(data), "--out",
                 str(tmp_path / "ev"), "--no-gp"]) == 0
    errors = json.loads((tmp_path / "ev" / "errors.json").read_text())
    assert "mlp" in json.dumps(errors) and (tmp_path / "ev" / "parity.png").is_file()
    assert main(["experts", str(dirs["flat-top"]), "--data", str(data), "--out",
                 str(tmp_path / "x")]) == 2
    assert "give one checkpoint for each of" in capsys.readouterr().err
