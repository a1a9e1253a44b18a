"""Prediction and the ``surrogate`` command: batched equals one by one, the result
document, the domain of validity (box check and ensemble spread), CLI exit codes, and
the retrain orchestration with its stages resumed (Green's-function stage stubbed)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import highfi
from highfi.errors import InputError
from highfi.road import Hump
from highfi.scenario import DISTANCES_M, Scenario
from surrogate import domain, load_model
from surrogate import retrain as rt
from surrogate.cli import main
from surrogate.dataset import (
    DEFAULT_SHARD_SIZE,
    dataset_hash,
    design,
    generate,
    load_dataset,
    read_manifest,
)
from surrogate.model import save_checkpoint
from surrogate.toy import ToyRunner
from surrogate.train import TrainConfig, train, train_dir, training_state_path

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
TINY = TrainConfig(hidden=(32, 32), n_members=3, max_epochs=30, patience=30, batch_size=32)
SEED_CASE = {"shape": "flat-top", "height_mm": 54, "length_m": 1.7, "speed_kmh": 30,
             "tyre_factor": 1.0, "vehicle": "volvo-fl6", "soil": "ducarne2017"}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("pred")
    data = generate(root / "data", n=150, seed=0, runner=ToyRunner(), progress=False)
    return train_dir(data, root / "models" / "ducarne2017", TINY)


@pytest.fixture(scope="module")
def model(model_dir):
    return load_model(model_dir)


# ----------------------------------------------------------------------------- predict

def test_batched_equals_one_by_one(model, monkeypatch):
    import surrogate.predict as predict_module
    from surrogate.predict import CHUNK_ROWS

    n = CHUNK_ROWS + 6  # two blocks of rows, the second a short one; shapes mixed
    scenarios = design(n, seed=11)
    batch = model.predict(scenarios)
    assert len(batch) == n
    rows = [*range(0, n, 16), CHUNK_ROWS - 1, CHUNK_ROWS, n - 1]
    single = [model.predict([scenarios[i]])[0] for i in rows]
    for b, s in zip((batch[i] for i in rows), single, strict=True):
        assert b.scenario == s.scenario and b.in_domain == s.in_domain
        for c in ("x", "y", "z", "max"):
            # one float32 pass over 512 rows or over 1: equal to the float32 rounding of
            # the ln outputs (|ln y| ~ 17, one ulp ~ 2e-6), i.e. a few ulps
            np.testing.assert_allclose(b.ppv_m_s[c], s.ppv_m_s[c], rtol=1e-5, atol=0)
            np.testing.assert_allclose(b.kbf_max_m_s[c], s.kbf_max_m_s[c], rtol=1e-5, atol=0)
        # the spread is a difference of those ln values: a few of their ulps, absolute
        # (the earlier atol of 1e-6 was half an ulp; 1,030 rows found a 2e-6)
        np.testing.assert_allclose(b.uncertainty["ppv_rel"], s.uncertainty["ppv_rel"],
                                   rtol=0, atol=6e-6)
    assert model.predict([]) == []
    # over both blocks, the mean and spread equal the members' of the module's own pass
    members = model.log_members(*_inputs(scenarios))
    arrays = model.predict_arrays(*_inputs(scenarios))
    np.testing.assert_allclose(np.log(arrays.value_m_s), members.mean(axis=0), rtol=0,
                               atol=2e-5)
    np.testing.assert_allclose(arrays.spread, members.std(axis=0), rtol=0, atol=2e-5)
    # the results with the arrays of the same pass (what the app reads the band from)
    results, pred = model.predict_with_arrays(scenarios)
    assert [r.to_dict() for r in results] == [r.to_dict() for r in batch]
    arrays = model.predict_arrays(*_inputs(scenarios))
    np.testing.assert_array_equal(pred.value_m_s, arrays.value_m_s)
    np.testing.assert_array_equal(pred.spread, arrays.spread)
    assert model.predict_with_arrays([]) == ([], None)
    # blocks of features (computed at once) that do not line up with the blocks of rows
    monkeypatch.setattr(predict_module, "FEATURE_ROWS", 200)
    monkeypatch.setattr(predict_module, "CHUNK_ROWS", 64)
    with warnings.catch_warnings():   # torch warns when it resizes an output it was given
        warnings.simplefilter("error")
        again = model.predict_arrays(*_inputs(scenarios))
    np.testing.assert_allclose(np.log(again.value_m_s), members.mean(axis=0), rtol=0,
                               atol=2e-5)
    np.testing.assert_allclose(again.spread, members.std(axis=0), rtol=0, atol=2e-5)


def test_result_document(model):
    r = model.predict([Scenario.from_dict(SEED_CASE)])[0]
    doc = r.to_dict()
    assert doc["scenario"] == SEED_CASE
    assert doc["source"] == "surrogate" and doc["in_domain"] is True
    assert doc["distances_m"] == list(DISTANCES_M)
    for key in ("ppv_mm_s", "kbf_max_mm_s"):
        assert set(doc[key]) == {"x", "y", "z", "max"}
        assert all(len(v) == 23 and min(v) > 0 for v in doc[key].values())
    rel = doc["uncertainty"]["ppv_rel"]
    assert len(rel) == 23 and min(rel) >= 0 and max(rel) < model.spread_threshold
    # the ensemble mean is the geometric mean of the members (their spread is ln-based)
    members = model.log_members(*_inputs([r.scenario]))
    assert r.ppv_m_s["max"] == pytest.approx(np.exp(members[:, 0, 69:92].mean(axis=0)),
                                             rel=1e-5)


def _inputs(scenarios):
    from surrogate.domain import scenario_inputs

    return scenario_inputs(scenarios)


@pytest.mark.parametrize("key, inside, outside", [
    ("height_mm", 200.0, 201.0), ("height_mm", 25.0, 24.0),
    ("length_m", 8.0, 8.1), ("length_m", 1.0, 0.95),
    ("speed_kmh", 70.0, 71.0), ("speed_kmh", 10.0, 9.5),
    ("tyre_factor", 5.0, 5.2), ("tyre_factor", 0.5, 0.45),
])
def test_box_check(model, key, inside, outside):
    ok, bad = (model.predict([Scenario.from_dict(SEED_CASE | {key: v})])[0]
               for v in (inside, outside))
    assert ok.in_domain is True  # the bounds themselves belong to the domain
    assert bad.in_domain is False
    assert bad.to_dict()["in_domain"] is False
    why = model.domain_report(bad.scenario)
    assert len(why) == 1 and why[0].startswith(key) and "outside the training domain" in why[0]


def test_a_model_of_0_4_0_leaves_steep_humps_to_the_full_solver(model):
    """A model whose training set 0.4.0 made: humps steeper than STEEP_SLOPE (whose numbers
    0.5.0's tyre changed) are outside its domain, with the reason; gentler ones and a
    model of this version's set are not affected. The slope is the hump's own
    (highfi.road.Hump.max_slope)."""
    from surrogate.dataset import STEEP_SLOPE
    from surrogate.predict import SurrogateModel

    steep = Scenario.from_dict(SEED_CASE | {"height_mm": 100.0, "length_m": 1.5})
    gentle = Scenario.from_dict(SEED_CASE | {"height_mm": 50.0, "length_m": 3.0})
    assert steep.hump.max_slope > STEEP_SLOPE > gentle.hump.max_slope
    old = SurrogateModel(model.ensemble, model.meta | {
        "dataset": model.meta["dataset"] | {"code_version": "0.4.0"}})
    assert [r.in_domain for r in old.predict([steep, gentle])] == [False, True]
    assert [r.in_domain for r in model.predict([steep, gentle])] == [True, True]
    (why,) = old.domain_report(steep)
    assert f"hump slope {steep.hump.max_slope:.2f} above 0.3" in why and "0.4.0" in why
    assert old.domain_report(gentle) == [] and model.domain_report(steep) == []
    # a plateau other than the seed's fraction (not in the training set): outside, for any
    plateau = Scenario(Hump("flat-top", 0.05, 1.5, plateau_m=1.4), 30 / 3.6, 1.0)
    assert not model.predict([plateau])[0].in_domain
    assert any("plateau = 1.4 m" in w for w in model.domain_report(plateau))
    # the same values, only the domain differs
    np.testing.assert_array_equal(old.predict_arrays(*domain.scenario_inputs([steep]))
                                  .value_m_s, model.predict_arrays(
                                      *domain.scenario_inputs([steep])).value_m_s)


def test_spread_threshold_and_other_vehicle(model):
    s = Scenario.from_dict(SEED_CASE)
    old = model.spread_threshold
    try:
        model.spread_threshold = 0.0
        assert model.predict([s])[0].in_domain is False
        assert "ensemble spread" in model.domain_report(s)[0]
    finally:
        model.spread_threshold = old
    bus = Scenario.from_dict(SEED_CASE | {"vehicle": "city-bus"})
    assert model.predict([bus])[0].in_domain is False


def test_refuses_what_it_cannot_predict(model):
    with pytest.raises(InputError, match="trained for soil 'ducarne2017'"):
        model.predict([Scenario.from_dict(SEED_CASE | {"soil": "example-site"})])
    tab = Scenario(Hump.from_table([-1, 0, 1], [0, 0.05, 0]), 8.0)
    with pytest.raises(InputError, match=r"scenarios\[0\]: shape = 'tabulated' is not covered"):
        model.predict([tab, SEED_CASE])  # the first bad entry is named
    shape_idx, cont = _inputs([Scenario.from_dict(SEED_CASE)] * 2)
    with pytest.raises(InputError, match="shape_idx = 0..3: allowed values 0..2"):
        model.predict_arrays(np.array([0, 3]), cont)
    with pytest.raises(InputError, match=r"must be \(n,\) and \(n, 4\)"):
        model.predict_arrays(shape_idx[:1], cont)
    with pytest.raises(InputError, match="list of Scenario"):
        model.predict(Scenario.from_dict(SEED_CASE))
    with pytest.raises(InputError, match=r"scenarios\[1\] = .* must be a highfi.Scenario"):
        model.predict([Scenario.from_dict(SEED_CASE), SEED_CASE])


# --------------------------------------------------------------------------------- CLI

FLAGS = ["--shape", "flat-top", "--height-mm", "54", "--length-m", "1.7", "--speed-kmh", "30",
         "--tyre-factor", "1"]


def test_cli_predict_json(model, model_dir, capsys, monkeypatch):
    assert main(["predict", *FLAGS, "--model", str(model_dir), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == model.predict([Scenario.from_dict(SEED_CASE)])[0].to_dict()
    # by soil id, from the data directory
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(model_dir.parents[1]))
    assert main(["predict", *FLAGS, "--soil", "ducarne2017", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == doc
    assert main(["predict", *FLAGS]) == 0  # the table, with the calibrated interval
    out = capsys.readouterr().out
    assert "in_domain: true" in out and "PPV 95 % interval" in out
    first = out.splitlines()[2].split()   # d, PPV, KB_F,max, PPV lo-hi, KB_F,max lo-hi
    lo, hi = (float(x) for x in first[3].split("-"))
    ppv, half = doc["ppv_mm_s"]["max"][0], doc["uncertainty"]["ppv_rel_95"][0]
    assert (lo, hi) == pytest.approx((ppv * np.exp(-half), ppv * np.exp(half)), rel=1e-3)
    # a file inside a checkpoint directory names the checkpoint
    assert main(["predict", *FLAGS, "--model", str(model_dir / "meta.json"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == doc


@pytest.mark.parametrize("flags, message", [
    (["--shape", "square"], "--shape = 'square' is not known"),
    (["--height-mm", "900"], "--height-mm = 900 mm is out of range"),
    (["--speed-kmh", "-3"], "--speed-kmh = -3 km/h is out of range"),
    (["--vehicle", "tractor"], "vehicle = 'tractor' is not known"),
    (["--soil", "nowhere"], "no registered surrogate"),
])
def test_cli_predict_bad_input_exit_2(model_dir, capsys, flags, message, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(model_dir.parents[1]))
    assert main(["predict", *FLAGS, *flags, "--json"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_cli_out_of_domain_warns(model_dir, capsys):
    assert main(["predict", *FLAGS[:-4], "--speed-kmh", "90", "--model", str(model_dir),
                 "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["in_domain"] is False
    assert "speed_kmh = 90 km/h outside the training domain [10, 70] km/h" in out.err


def test_console_script_bad_flag_no_traceback(model_dir):
    exe = shutil.which("surrogate")
    cmd = [exe] if exe else [sys.executable, "-m", "surrogate.cli"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([*cmd, "predict", "--speed-kmh", "fast"], capture_output=True,
                       text=True, env=env, timeout=120)
    assert p.returncode == 2 and "invalid float value: 'fast'" in p.stderr
    assert "Traceback" not in p.stderr


def test_cli_dataset_train_evaluate(tmp_path, capsys):
    d, m, e = tmp_path / "d", tmp_path / "m", tmp_path / "e"
    assert main(["dataset", "--runner", "toy", "--n", "80", "--out", str(d), "--jobs", "1",
                 "--quiet"]) == 0
    assert main(["train", "--data", str(d), "--out", str(m), "--hidden", "16,16",
                 "--members", "2", "--epochs", "10"]) == 0
    assert main(["evaluate", "--model", str(m), "--data", str(d), "--out", str(e),
                 "--gp-max-train", "40"]) == 0
    out = capsys.readouterr().out
    assert "mlp:" in out and "knn:" in out and "gp:" in out
    assert {p.name for p in e.iterdir()} == {"errors.csv", "errors.json", "limits.csv",
                                             "error_by_input.csv", "parity.png",
                                             "error_vs_distance.png", "limit_distance.png",
                                             "error_by_input.png"}
    assert "where the mlp is weakest" in out
    doc = json.loads((e / "errors.json").read_text())
    assert len(doc["rows"]) == 3 * 184 and set(doc["summary"]) == {"mlp", "knn", "gp"}
    assert len(doc["limits"]) == 3 * 6 and "DIN 4150-2 residential night A_u" in out
    assert (e / "parity.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # per model and input, the non-empty bins hold every test scenario once
    for model in ("mlp", "knn", "gp"):
        for name in ("shape", *domain.CONTINUOUS):
            rows = [r for r in doc["by_input"] if r["model"] == model and r["input"] == name]
            assert 0 < len(rows) <= (3 if name == "shape" else 8)
            assert min(r["n_scenarios"] for r in rows) >= 1
            assert sum(r["n_scenarios"] for r in rows) == doc["n_test"]
    w = tmp_path / "w"  # the loss weighted by the first model's validation errors, for a
    #                     network of the x, y, z outputs only (one weight each)
    assert main(["train", "--data", str(d), "--out", str(w), "--hidden", "16,16",
                 "--members", "2", "--epochs", "3", "--quiet", "--column-weights-from",
                 str(m), "--outputs", "components"]) == 0
    wmeta = json.loads((w / "meta.json").read_text())
    weights = wmeta["train_config"]["column_weights"]
    assert len(weights) == 138 and np.isclose(np.mean(weights), 1.0) and np.std(weights) > 0
    assert wmeta["architecture"]["outputs"] == "components"
    assert main(["evaluate", "--model", str(w), "--data", str(d), "--out", str(tmp_path / "we"),
                 "--gp-max-train", "40"]) == 0
    assert len(json.loads((tmp_path / "we" / "errors.json").read_text())["rows"]) == 3 * 184
    capsys.readouterr()
    pooled = tmp_path / "pooled"   # the two ensembles as one of four members
    assert main(["pool", str(m), str(w), "--data", str(d), "--out", str(pooled)]) == 0
    assert "4 members (components outputs) from 2 checkpoints" in capsys.readouterr().out
    pmeta = json.loads((pooled / "meta.json").read_text())
    assert [s["path"] for s in pmeta["pooled_from"]] == [str(m), str(w)]
    assert pmeta["architecture"]["n_members"] == 4 and pmeta["metrics"]["test"]["n_scenarios"]
    assert main(["predict", *FLAGS, "--model", str(pooled), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == "surrogate"
    assert main(["pool", str(m), "--data", str(d), "--out", str(pooled)]) == 2
    assert "pooling needs at least two checkpoint directories" in capsys.readouterr().err
    hd = tmp_path / "heads"   # a head each for x, y and z on one shared layer
    assert main(["train", "--data", str(d), "--out", str(hd), "--hidden", "16,16",
                 "--members", "2", "--epochs", "2", "--quiet", "--outputs", "components",
                 "--heads", "component", "--trunk-layers", "1"]) == 0
    arch = json.loads((hd / "meta.json").read_text())["architecture"]
    assert arch["heads"] == "component" and arch["trunk_layers"] == 1
    assert main(["predict", *FLAGS, "--model", str(hd), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == "surrogate"
    assert main(["train", "--data", str(d), "--out", str(hd), "--heads", "component"]) == 2
    assert "heads = 'component' needs outputs = 'components'" in capsys.readouterr().err
    tl = tmp_path / "tail"   # the l1-tail loss and its two parameters, as stored, and the
    #                          modal-kinks features, which the prediction computes again
    assert main(["train", "--data", str(d), "--out", str(tl), "--hidden", "16", "--members",
                 "2", "--epochs", "2", "--quiet", "--loss", "l1-tail", "--tail-weight", "0.5",
                 "--tail-fraction", "0.2", "--features", "modal-kinks"]) == 0
    tmeta = json.loads((tl / "meta.json").read_text())
    tcfg = tmeta["train_config"]
    assert (tcfg["loss"], tcfg["tail_weight"], tcfg["tail_fraction"]) == ("l1-tail", 0.5, 0.2)
    assert tmeta["architecture"]["features"] == "modal-kinks"
    half_sine = ["--shape", "half-sine", *FLAGS[2:]]
    assert main(["predict", *half_sine, "--model", str(tl), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    kinks_model = load_model(tl).network_alone()
    row = (np.array([1]), np.array([[0.054, 1.7, 30 / 3.6, 1.0]]))
    with torch.no_grad():   # the network on the features of each set, by hand
        by_hand = {fs: np.exp(domain.complete_outputs(kinks_model.ensemble.log_outputs(
            torch.as_tensor(domain.features(*row, np.float32, fs))).numpy()).mean(0))[0]
                   for fs in ("modal-kinks", "modal")}
    got = kinks_model.predict_arrays(*row).value_m_s[0]
    np.testing.assert_allclose(got, by_hand["modal-kinks"], rtol=1e-5)
    assert np.abs(got / by_hand["modal"] - 1).max() > 1e-4   # the mask is what it runs on
    assert np.isclose(doc["ppv_mm_s"]["max"][0], 1e3 * got[domain.OUTPUT_COLUMNS.index(
        "ppv_max_02m")], rtol=1e-4)
    for flag, value in (("--tail-weight", "2"), ("--tail-fraction", "0.1")):  # even the default
        assert main(["train", "--data", str(d), "--out", str(tl), flag, value]) == 2
        assert (f"{flag} = {value} is given with --loss l1; it is used by --loss l1-tail only"
                in capsys.readouterr().err)
    assert main(["train", "--data", str(d), "--out", str(tl), "--loss", "l1-tail",
                 "--tail-fraction", "0"]) == 2
    assert "--tail-fraction = 0 (-) is out of range; allowed range (0, 1]" in (
        capsys.readouterr().err)
    assert main(["train", "--data", str(d), "--out", str(w), "--column-weights-from",
                 str(tmp_path / "no-model")]) == 2
    err = capsys.readouterr().err   # the message alone: no epoch bar drawn above it
    assert "no-model" in err and "training:" not in err
    assert main(["train", "--data", str(tmp_path / "nothing"), "--out", str(m)]) == 2
    with pytest.raises(SystemExit) as exc:  # argparse's own errors: status 2
        main(["train", "--data", str(d), "--out", str(m), "--hidden", "0"])
    assert exc.value.code == 2
    assert "--hidden = '0': widths must be >= 1" in capsys.readouterr().err


def test_cli_train_interrupted_then_resumed(tmp_path, capsys, monkeypatch):
    import surrogate.train as st

    d, m = tmp_path / "d", tmp_path / "m"
    assert main(["dataset", "--runner", "toy", "--n", "60", "--out", str(d), "--jobs", "1",
                 "--quiet"]) == 0
    flags = ["train", "--data", str(d), "--out", str(m), "--hidden", "8", "--members", "2",
             "--epochs", "5", "--patience", "5"]
    real_bar = st.epoch_bar

    def stopping_bar(max_epochs):  # Ctrl-C as epoch 2 is reported
        def update(epoch, val_loss):
            if epoch == 2:
                raise KeyboardInterrupt
        update.close = lambda: None
        return update

    monkeypatch.setattr(st, "epoch_bar", stopping_bar)
    assert main(flags) == 130
    err = capsys.readouterr().err
    state = tmp_path / ".m.training-state.pt"
    assert f"training state kept at the end of epoch 2 in {state}" in err
    assert state.is_file() and not m.exists()
    monkeypatch.setattr(st, "epoch_bar", real_bar)
    assert main(flags) == 0
    err = capsys.readouterr().err
    assert f"resuming the training from the end of epoch 2 ({state}" in err
    assert "wrote" in err and not state.exists()
    assert "scenarios): median relative error " in err and "(target 1.5 % / 5 %)" in err
    runs = json.loads((m / "meta.json").read_text())["history"]["runs"]
    assert [r["from_epoch"] for r in runs] == [1, 3]
    monkeypatch.setattr(st, "epoch_bar", stopping_bar)
    assert main(flags) == 130   # another settings' state is refused, --restart drops it
    assert main([*flags[:-1], "6"]) == 2
    err = capsys.readouterr().err
    assert "belongs to another training (patience 5 there, 6 now)" in err
    assert "resuming" not in err   # announced only once the state is accepted
    monkeypatch.setattr(st, "epoch_bar", real_bar)
    assert main([*flags[:-1], "6", "--restart", "--quiet"]) == 0
    assert "runs" not in json.loads((m / "meta.json").read_text())["history"]


# ----------------------------------------------------------------------------- retrain

SITE = REPO / "data" / "soils" / "example_site.toml"


def _fake_green(calls):
    def compute(soil, out_dir, progress, **kwargs):
        calls.append(soil.id)
        (Path(out_dir) / "green.npz").write_bytes(b"stub Green's function of " + soil.id.encode())
    return compute


def test_retrain_stages_resume_and_register(tmp_path, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path / "data"))
    calls = []
    monkeypatch.setattr(rt, "_compute_green", _fake_green(calls))
    real_train = rt.stage_train

    def failing_train(ctx):  # the real training, stopped after its second epoch
        def stop(epoch, val_loss):
            if epoch == 2:
                raise RuntimeError("interrupted during training")
        train_dir(ctx.dataset_dir, ctx.model_dir, ctx.config, progress=stop)

    monkeypatch.setattr(rt, "stage_train", failing_train)
    kw = dict(n=60, seed=1, jobs=1, config=TINY, runner=ToyRunner(), progress=False,
              echo=lambda s: None)
    with pytest.raises(RuntimeError, match="interrupted"):
        rt.retrain(SITE, **kw)
    work = tmp_path / "data" / "retrain" / "example-site"
    done = sorted(p.stem for p in (work / "stages").glob("*.done"))
    assert done == ["dataset", "green", "soil"]
    assert (tmp_path / "data" / "green" / "example-site" / "green.npz").is_file()
    assert not (tmp_path / "data" / "models" / "example-site").exists()
    state = training_state_path(work / "model")
    assert state.is_file()

    monkeypatch.setattr(rt, "stage_train", real_train)
    real_dataset = rt.stage_dataset
    monkeypatch.setattr(rt, "stage_dataset", lambda ctx: pytest.fail("dataset redone"))
    log = []
    target = rt.retrain(SITE, **(kw | {"echo": log.append}))
    assert calls == ["example-site"]  # the Green stage ran once
    assert any("dataset: done before, skipped" in s for s in log)
    assert target == tmp_path / "data" / "models" / "example-site"
    m = load_model("example-site")
    assert m.soil == "example-site"
    assert m.meta["dataset"]["green_hash"] is not None
    assert [r["from_epoch"] for r in m.meta["history"]["runs"]] == [1, 3]  # went on
    assert "resuming the training from the end of epoch 2" in log
    assert not state.exists()
    s = Scenario.from_dict(SEED_CASE | {"soil": "example-site"})
    assert m.predict([s])[0].source == "surrogate"
    # the training stage set the accuracy gate, on the registered model's own predictions
    assert m.gate is not None and m.meta["gate"]["made_by"] == "surrogate gate"
    assert m.meta["gate"]["dataset_hash"] == m.meta["dataset"]["hash"]
    assert any("the surrogate answers" in s for s in log), log
    assert {"meta.json", "soil.toml", "evaluation"} <= {p.name for p in target.iterdir()}
    assert not [p for p in target.parent.iterdir() if p.name.startswith(".")]

    # a run with other parameters in the same work directory is refused (a smaller set
    # too: test_retrain_grows_its_training_set shows a larger one)
    with pytest.raises(InputError, match="other parameters.*seed"):
        rt.retrain(SITE, **(kw | {"seed": 2}))
    with pytest.raises(InputError, match="--n 59 is smaller than its 60 scenarios"):
        rt.retrain(SITE, **(kw | {"n": 59}))
    # ... but other training settings redo the training stages only, on the same set
    log = []
    other = TrainConfig(**{**TINY.__dict__, "loss": "mse"})
    state.write_bytes(b"an interrupted training of the old settings")  # dropped, not read
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert any("training settings changed (loss)" in s for s in log), log
    assert any("dataset: done before, skipped" in s for s in log)
    assert not any("train: done before" in s for s in log)
    assert calls == ["example-site"]
    assert load_model("example-site").meta["train_config"]["loss"] == "mse"
    assert json.loads((work / "retrain.json").read_text())["train_config"]["loss"] == "mse"
    # an interrupted training of other rows (the set made again in between) is not
    # resumed: the training starts from epoch 1
    for stage in ("train", "evaluate", "register"):
        (work / "stages" / f"{stage}.done").unlink()
    odd = load_dataset(work / "dataset").iloc[:40]
    odd.attrs = {}

    def stop(epoch, val_loss):
        raise RuntimeError("stopped")

    with pytest.raises(RuntimeError):
        train(odd, other, state_file=state, progress=stop)
    assert state.is_file()
    log = []
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert any("belongs to another training (other training or validation rows): "
               "training from epoch 1" in s for s in log), log
    assert not any("resuming" in s for s in log), log   # a refused state is not announced
    assert "runs" not in load_model("example-site").meta["history"] and not state.exists()
    # a finished run, resumed, trains nothing while its training set is unchanged ...
    log = []
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert any("train: done before, skipped" in s for s in log), log
    # ... and trains again when the set no longer holds what the model was trained on
    meta_path = work / "model" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["dataset"]["hash"] = "0" * 64
    meta_path.write_text(json.dumps(meta))
    log = []
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert any("the training set changed since the model was trained" in s for s in log), log
    assert not any("train: done before" in s for s in log)
    assert any("dataset: done before, skipped" in s for s in log)
    assert load_model("example-site").meta["dataset"]["hash"] == dataset_hash(
        load_dataset(work / "dataset"))
    # a set of another code version is moved aside, made again and trained on
    man = work / "dataset" / "manifest.json"
    doc = json.loads(man.read_text())
    man.write_text(json.dumps(doc | {"code_version": "0.2.0"}))
    monkeypatch.setattr(rt, "stage_dataset", real_dataset)
    log = []
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert any("made by code version 0.2.0" in s and "cubic" in s for s in log), log
    assert json.loads((work / "dataset.v0.2.0" / "manifest.json").read_text())[
        "code_version"] == "0.2.0"
    assert not any("dataset: done before" in s or "train: done before" in s for s in log)
    assert load_model("example-site").meta["dataset"]["code_version"] == highfi.__version__
    # a set of a version with the same numbers (as 0.3.0 was for 0.4.0; none since 0.5.0,
    # so one is put in SAME_RESULTS here) and of this runner is kept ...
    import surrogate.dataset

    monkeypatch.setattr(surrogate.dataset, "SAME_RESULTS", {"0.3.0": "same numbers (a test)"})
    doc = json.loads(man.read_text())
    man.write_text(json.dumps(doc | {"code_version": "0.3.0"}))
    log = []
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert not any("moved to" in s for s in log), log
    assert any("dataset: done before, skipped" in s for s in log)
    assert any("train: done before, skipped" in s for s in log)
    # ... one of another runner (0.3.0's DOP853 default, say) is moved aside
    man.write_text(json.dumps(doc | {"code_version": "0.3.0", "runner": "highfi.pipeline.run"}))
    log = []
    rt.retrain(SITE, **(kw | {"config": other, "echo": log.append}))
    assert any("with the runner highfi.pipeline.run, this run uses toy-smooth" in s
               for s in log), log
    assert (work / "dataset.v0.3.0").is_dir()
    assert read_manifest(work / "dataset")["runner"] == "toy-smooth"
    # a bad soil file fails before anything is written
    bad = tmp_path / "bad.toml"
    bad.write_text('id = "x"\nname = "x"\n[[layer]]\nyoungs_modulus_pa = -1\n')
    with pytest.raises(InputError):
        rt.retrain(bad, **kw)
    assert not (tmp_path / "data" / "retrain" / "x").exists()


def test_a_stored_green_function_is_kept_only_for_the_same_soil_and_spec(test_green, tmp_path,
                                                                         monkeypatch):
    """The retrain's Green stage keeps a stored file only if it is what it would compute:
    one made with an older spec (before the absorbing margins, say) is computed again."""
    from dataclasses import replace

    from highfi.green import TEST_GREEN, save_green
    from highfi.soil import DUCARNE2017

    path = save_green(test_green, tmp_path / "green.npz")
    assert not rt._stored_green_matches(path, DUCARNE2017)  # production spec != test spec
    monkeypatch.setattr(rt, "_green_spec", lambda soil, x_by_reciprocity=True: replace(
        TEST_GREEN, x_by_reciprocity=x_by_reciprocity))
    x = TEST_GREEN.x_by_reciprocity
    assert rt._stored_green_matches(path, DUCARNE2017, x)
    assert not rt._stored_green_matches(path, DUCARNE2017, not x)
    assert not rt._stored_green_matches(path, replace(DUCARNE2017, name="another site"), x)
    assert not rt._stored_green_matches(tmp_path / "missing.npz", DUCARNE2017, x)


def test_registration_is_atomic(model_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path))
    target = tmp_path / "models" / "ducarne2017"
    shutil.copytree(model_dir, target)
    before = load_model("ducarne2017").predict([Scenario.from_dict(SEED_CASE)])[0].to_dict()
    ctx = rt.RetrainContext(soil_file=SITE, work=tmp_path / "w", progress=False)
    ctx.soil = type("S", (), {"id": "ducarne2017"})()
    shutil.copytree(model_dir, ctx.model_dir)
    (ctx.work / "soil.toml").write_text("")

    def broken_copytree(*a, **k):
        raise OSError("disk full")

    ctx.evaluation_dir.mkdir()
    monkeypatch.setattr(rt.shutil, "copytree", broken_copytree)
    with pytest.raises(OSError, match="disk full"):
        rt.stage_register(ctx)
    after = load_model("ducarne2017").predict([Scenario.from_dict(SEED_CASE)])[0].to_dict()
    assert after == before  # the registered model is untouched
    assert not [p for p in target.parent.iterdir() if p.name.startswith(".")]


def test_checkpoint_save_replaces_atomically(model, tmp_path):
    out = save_checkpoint(model.ensemble, tmp_path / "m", model.meta)
    save_checkpoint(model.ensemble, out, model.meta)  # over an existing one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m"]


def test_retrain_grows_its_training_set(tmp_path, monkeypatch):
    """A larger --n in the same work directory grows the set: the finished shards are kept
    (not run again, the same numbers), the new scenarios are run (and those of a last,
    partial shard again), and the model is trained, evaluated and registered again on the
    whole set."""
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setattr(rt, "_compute_green", _fake_green([]))
    kw = dict(n=60, seed=1, jobs=1, config=TINY, runner=ToyRunner(), progress=False,
              echo=lambda s: None)
    rt.retrain(SITE, **kw)
    work = tmp_path / "data" / "retrain" / "example-site"
    first = load_dataset(work / "dataset")
    assert len(first) == 60 and load_model("example-site").meta["dataset"]["n_scenarios"] == 60

    ran = []

    class Recording(ToyRunner):
        def __call__(self, scenario):
            ran.append(scenario)
            return super().__call__(scenario)

    log = []
    rt.retrain(SITE, **(kw | {"n": 90, "runner": Recording(), "echo": log.append}))
    assert any("the training set grows from 60 to 90 scenarios" in s for s in log), log
    # the 30 new ones and the 10 of the partial shard [50, 60), which is now [50, 90)
    assert DEFAULT_SHARD_SIZE == 50 and len(ran) == 30 + 10
    grown = load_dataset(work / "dataset")
    assert len(grown) == 90
    pd.testing.assert_frame_equal(grown.iloc[:60].reset_index(drop=True),
                                  first.reset_index(drop=True), check_like=True)
    m = load_model("example-site")
    assert m.meta["dataset"]["n_scenarios"] == 90
    assert m.meta["dataset"]["hash"] == dataset_hash(grown)
    assert json.loads((work / "retrain.json").read_text())["n"] == 90
    # resumed again at the new size: nothing to do
    log = []
    rt.retrain(SITE, **(kw | {"n": 90, "echo": log.append}))
    assert any("train: done before, skipped" in s for s in log), log
