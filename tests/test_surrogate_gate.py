"""The accuracy gate (``surrogate gate``, surrogate/gate.py): its threshold is the largest
that keeps every served cell at both targets (against a search over every candidate
written here), answering fewer scenarios never makes a cell worse, the recorded figures
are those of the model's own prediction, a gate this code cannot apply is refused, a
checkpoint's gate is dropped when its held-out figures are recomputed, and the app's
estimate falls back where the gate says so."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch

from highfi.errors import InputError
from surrogate import load_model
from surrogate.cli import main
from surrogate.dataset import arrays, generate, scenarios_from_arrays
from surrogate.evaluate import evaluate
from surrogate.gate import (
    SCORES,
    Gate,
    gate_dir,
    gate_meta,
    gate_threshold,
    served,
    served_figures,
)
from surrogate.metrics import relative_error
from surrogate.toy import ToyRunner
from surrogate.train import calibrate_dir, split_labels

torch.set_num_threads(1)


def _meets(err, answered, median, p95):
    e = np.where(answered[:, None], err, 0.0)
    return bool(np.all(np.median(e, 0) <= median) and np.all(np.quantile(e, 0.95, 0) <= p95))


@pytest.mark.parametrize("seed", range(6))
def test_threshold_is_the_largest_that_meets_the_targets(seed):
    rng = np.random.default_rng(seed)
    n, k = 300, 7
    score = rng.lognormal(-2, 0.5, n)
    # errors that grow with the score, and noise, so that a threshold exists in between
    err = np.abs(rng.normal(0, 0.02, (n, k))) * (score[:, None] / 0.13) ** rng.uniform(0, 3, k)
    ok = rng.random(n) > 0.05
    median, p95 = 0.012, 0.04
    t = gate_threshold(err, score, ok, median=median, p95=p95)
    # every candidate, one by one: the largest whose served errors meet both targets
    want = -math.inf
    for c in np.sort(np.unique(score[ok])):
        if _meets(err, ok & (score <= c), median, p95):
            want = c
    if _meets(err, ok, median, p95):
        want = math.inf
    assert t == want
    # an interior threshold: the case answers some scenarios and sends others on
    assert 0.3 < np.mean(ok & (score <= t)) < 0.9
    assert _meets(err, ok & (score <= t), median, p95)
    # answering fewer scenarios never raises a cell's median or p95
    for lo, hi in zip(np.quantile(score, [0.2, 0.5, 0.7]), np.quantile(score, [0.5, 0.7, 1.0]),
                      strict=True):
        a, b = served_figures(err, score <= lo), served_figures(err, score <= hi)
        assert a["worst_p95"] <= b["worst_p95"] and a["worst_median"] <= b["worst_median"]
        assert a["answered_fraction"] <= b["answered_fraction"]


def test_threshold_ends():
    err = np.full((40, 3), 0.01)
    assert gate_threshold(err, np.arange(40.0)) == math.inf          # all may be answered
    # 5 % of the rows may miss the p95 target: 2 of 40 ...
    assert gate_threshold(np.full((40, 3), 0.2), np.arange(40.0)) == 1.0
    # ... none of 10 (one of them is 10 %)
    assert gate_threshold(np.full((10, 3), 0.2), np.arange(10.0)) == -math.inf
    assert gate_threshold(np.zeros((0, 3)), np.zeros(0)) == -math.inf
    with pytest.raises(ValueError, match="one row per scenario"):
        gate_threshold(np.zeros((4, 3)), np.zeros(5))


def test_served_figures():
    err = np.array([[0.1, 0.0], [0.02, 0.3], [0.0, 0.01], [0.05, 0.05]])
    answered = np.array([True, False, True, True])
    np.testing.assert_array_equal(served(err, answered)[1], [0.0, 0.0])
    f = served_figures(err, answered, median=0.03, p95=0.2)
    e = served(err, answered)
    assert f["answered_fraction"] == 0.75 and f["n_scenarios"] == 4
    assert f["worst_p95"] == pytest.approx(np.quantile(e, 0.95, 0).max())
    assert f["worst_median"] == pytest.approx(np.median(e, 0).max())
    assert f["answered_worst_p95"] == pytest.approx(np.quantile(err[answered], 0.95, 0).max())
    assert f["cells_at_both_targets"] == int(np.sum((np.median(e, 0) <= 0.03)
                                                    & (np.quantile(e, 0.95, 0) <= 0.2)))
    none = served_figures(err, np.zeros(4, dtype=bool))
    assert none["worst_p95"] == 0 and none["answered_worst_p95"] is None


def test_gate_from_meta():
    assert Gate.from_meta({}) is None
    g = Gate.from_meta({"gate": {"score": SCORES[1], "threshold": 0.2,
                                 "targets": {"median": 0.01, "p95": 0.04}}})
    assert (g.threshold, g.median, g.p95) == (0.2, 0.01, 0.04)
    assert Gate.from_meta({"gate": {"score": SCORES[0], "threshold": None}}).threshold == -math.inf
    for bad, match in (([1], "must be an object"),
                       ({"score": "largest error", "threshold": 0.1}, "score = 'largest error'"),
                       ({"score": SCORES[0], "threshold": "0.1"}, "threshold = '0.1'"),
                       ({"score": SCORES[0], "threshold": float("nan")}, "threshold = nan"),
                       ({"score": SCORES[0], "threshold": True}, "threshold = True"),
                       ({"score": SCORES[0], "threshold": 0.1, "targets": [0.1]},
                        "targets must be an object"),
                       ({"score": SCORES[0], "threshold": 0.1, "targets": {"p95": 5}},
                        r"target p95 = 5 \(-\) is out of range")):
        with pytest.raises(InputError, match=match):
            Gate.from_meta({"gate": bad})


@pytest.fixture
def toy(toy_checkpoint):   # tests/conftest.py: (data, table, checkpoint), read only
    return toy_checkpoint


def _copy(checkpoint, dst):
    """A copy of a checkpoint directory to write into."""
    shutil.copytree(checkpoint, dst)
    return dst


def test_gate_dir_records_what_the_model_serves(toy, tmp_path, capsys):
    data, df, plain = toy
    out = _copy(plain, tmp_path / "m")
    # a loose target, so that the toy's network has something to answer and something not
    assert main(["gate", "--model", str(out), "--data", str(data), "--median-pct", "20",
                 "--p95-pct", "40"]) == 0
    assert "the surrogate answers" in capsys.readouterr().out
    model = load_model(out)
    gate = model.gate
    doc = json.loads((out / "meta.json").read_text())["gate"]
    assert gate.score == SCORES[0] and gate.threshold == doc["threshold"]
    assert (gate.median, gate.p95) == (0.2, 0.4)
    assert doc["made_by"] == "surrogate gate" and "torch" in doc["versions"]
    assert doc["dataset_hash"] == model.meta["dataset"]["hash"]
    s, c, y = arrays(df)
    lab = split_labels(df, model.meta["split"])
    for k, name in ((1, "validation"), (2, "test")):
        rows = np.flatnonzero(lab == k)
        pred = model.predict_arrays(s[rows], c[rows])
        err = relative_error(y[rows], pred.value_m_s)
        answered = model.answered(pred)
        np.testing.assert_array_equal(
            answered, pred.in_domain & (pred.half_width_ln.max(1) <= gate.threshold))
        assert doc[name] == pytest.approx(served_figures(err, answered, median=0.2, p95=0.4))
        if name == "validation":   # set there: both targets met in every cell
            assert doc[name]["cells_at_both_targets"] == y.shape[1]
            assert 0 < doc[name]["answered_fraction"] < 1
        test_doc = doc[name]   # (the test split's, after the loop)
    # surrogate evaluate reports what is served through the gate, on the test split
    ev = evaluate(out, data, tmp_path / "eval", baselines=("knn",), plots=False, echo=None)
    sv = ev["served"]
    assert sv["gate"] == {"score": gate.score, "threshold": gate.threshold,
                          "targets": {"median": 0.2, "p95": 0.4}}
    for k in ("answered_fraction", "worst_median", "worst_p95", "overall_median"):
        assert sv[k] == pytest.approx(test_doc[k])
    # against the design's targets (1.5 % / 5 %), not the gate's
    assert sv["meets_target"] == (sv["worst_median"] <= 0.015 and sv["worst_p95"] <= 0.05)
    # targets every scenario meets: the gate answers up to the largest validation score
    doc_all = gate_meta(model, df, median=1e9, p95=1e9)
    va = np.flatnonzero(lab == 1)
    p_va = model.predict_arrays(s[va], c[va])
    assert doc_all["threshold"] == pytest.approx(
        float(p_va.half_width_ln[p_va.in_domain].max(axis=1).max()))
    assert doc_all["validation"]["answered_fraction"] == pytest.approx(p_va.in_domain.mean())
    assert math.isfinite(doc_all["threshold"])   # plain JSON: no Infinity written
    # the network alone predicts otherwise: the gate does not carry over
    assert model.network_alone().gate is None
    # held-out figures computed again (here: another interval level) drop the gate
    calibrate_dir(out, data, 0.9, echo=None)
    assert load_model(out).gate is None and "gate" not in json.loads(
        (out / "meta.json").read_text())


def test_gate_refusals(toy, tmp_path):
    data, df, plain = toy
    with pytest.raises(InputError, match="p95 target"):
        gate_dir(plain, data, p95_pct=0, echo=None)
    other = tmp_path / "other"
    generate(other, n=40, seed=1, runner=ToyRunner(), progress=False, jobs=1)
    with pytest.raises(InputError, match="dataset hash differs"):
        gate_dir(plain, other, echo=None)
    # a gate on the interval of a model that has none is refused on loading
    bad = _copy(plain, tmp_path / "bad")
    meta = json.loads((bad / "meta.json").read_text())
    meta["interval"] = {"level": 0.95, "factor": None}
    meta["gate"] = {"score": SCORES[0], "threshold": 0.1}
    (bad / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="no calibrated interval"):
        load_model(bad)


def test_the_app_and_the_cli_where_the_gate_says_no(toy, tmp_path, capsys):
    from planner import core

    data, df, plain = toy
    out = _copy(plain, tmp_path / "g")
    gate_dir(out, data, median_pct=20, p95_pct=40, echo=None)
    model = load_model(out)
    s, c, _ = arrays(df)
    pred = model.predict_arrays(s, c)
    answered = model.answered(pred)
    inside = np.flatnonzero(pred.in_domain & answered)
    outside = np.flatnonzero(pred.in_domain & ~answered)
    assert len(inside) and len(outside)
    yes = scenarios_from_arrays(s[inside[:1]], c[inside[:1]])[0]
    no = scenarios_from_arrays(s[outside[:1]], c[outside[:1]])[0]
    big = 1e9   # the app's spread threshold out of the way
    est = core.surrogate_estimate(model, yes, big)
    assert est.trusted and est.gate_passed is True
    est = core.surrogate_estimate(model, no, big)
    assert not est.trusted and est.gate_passed is False
    assert "accuracy target" in est.reasons[0] and "accuracy gate" in est.reasons[0]
    # switched off in the app: the surrogate answers
    est = core.surrogate_estimate(model, no, big, accuracy_gate=False)
    assert est.trusted and est.gate_passed is None
    # the CLI says so too, on stderr, and still prints the estimate (the scenario the
    # furthest outside the gate, so that the flags' rounding cannot move it inside)
    far = outside[np.argmax(pred.half_width_ln[outside].max(axis=1))]
    x = scenarios_from_arrays(s[far:far + 1], c[far:far + 1])[0]
    capsys.readouterr()
    assert main(["predict", "--model", str(out), "--shape", x.hump.shape,
                 "--height-mm", repr(1e3 * x.hump.height_m), "--length-m", repr(x.hump.length_m),
                 "--speed-kmh", repr(3.6 * x.speed_m_s), "--tyre-factor", repr(x.tyre_factor)]) == 0
    cap = capsys.readouterr()
    assert "above the accuracy gate" in cap.err and "in_domain: true" in cap.out
