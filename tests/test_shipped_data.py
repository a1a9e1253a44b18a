"""The data that ships in ``data/``: the registered surrogates load, were made from the
training sets and Green's functions shipped beside them, and give today the test-split
figures recorded when they were evaluated and gated (README, docs/surrogate.md).

A change to the loader, the checkpoint format, the features or the prediction that moved
what the shipped models answer fails here. The recorded figures were computed by
``surrogate evaluate`` and ``surrogate gate`` when the models were registered; this test
recomputes them from the checkpoint and the stored full-solver values."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from highfi.pipeline import data_dir
from surrogate import load_model
from surrogate.dataset import arrays, dataset_hash, load_dataset
from surrogate.gate import gate_meta
from surrogate.metrics import relative_error
from surrogate.train import split_labels

# (model id, training set under data/, Green's functions under data/green/)
SHIPPED = [("ducarne2017", "datasets/ducarne2017", "ducarne2017"),
           ("example-site", "retrain/example-site/dataset", "example-site")]

# Prediction runs in float32: on another CPU (another BLAS kernel) a value may differ in
# its last bits, which moves a median or a 95th percentile over thousands of errors by far
# less than this relative amount; a changed model or feature moves them by percents.
REL = 1e-4


@pytest.fixture(scope="module", params=SHIPPED, ids=[s[0] for s in SHIPPED])
def shipped(request):
    model_id, data_rel, green_id = request.param
    root = data_dir()
    model = load_model(root / "models" / model_id)
    df = load_dataset(root / data_rel)
    return model, df, root / "green" / green_id


def test_the_model_names_the_set_and_green_functions_it_was_made_from(shipped):
    model, df, green = shipped
    meta = model.meta
    assert meta["dataset"]["n_scenarios"] == len(df)
    assert meta["dataset"]["hash"] == dataset_hash(df)
    assert meta["gate"]["dataset_hash"] == meta["dataset"]["hash"]
    # the SHA-256 of the Green's function file the full solver reads
    assert meta["dataset"]["green_hash"] == hashlib.sha256(
        (green / "green.npz").read_bytes()).hexdigest()


def test_the_test_split_figures_are_those_recorded(shipped):
    model, df, _ = shipped
    meta = model.meta
    lab = split_labels(df, meta["split"])
    assert [int((lab == k).sum()) for k in (0, 1, 2)] == [
        meta["split"]["n_train"], meta["split"]["n_val"], meta["split"]["n_test"]]
    test = np.flatnonzero(lab == 2)
    s, c, y = arrays(df)
    err = relative_error(y[test], model.predict_arrays(s[test], c[test]).value_m_s)
    rec = meta["metrics"]["test"]
    assert rec["n_scenarios"] == len(test)
    assert np.median(err) == pytest.approx(rec["overall_median"], rel=REL)


def test_the_gate_serves_what_was_recorded(shipped):
    """The gate's threshold set again from the validation split, and what it serves on
    both splits: the figures of README's tables (ducarne2017: 68.5 % of the test scenarios
    answered by the surrogate, every cell at both targets)."""
    model, df, _ = shipped
    rec = model.meta["gate"]
    now = gate_meta(model, df)
    assert now["threshold"] == pytest.approx(rec["threshold"], rel=REL)
    for split in ("validation", "test"):
        for k in ("n_scenarios", "cells_at_median_target", "cells_at_p95_target",
                  "cells_at_both_targets"):
            assert now[split][k] == rec[split][k], (split, k)
        assert now[split]["answered_fraction"] == pytest.approx(
            rec[split]["answered_fraction"], abs=2 / rec[split]["n_scenarios"])
        assert now[split]["worst_p95"] == pytest.approx(rec[split]["worst_p95"], rel=1e-3)
    if model.soil == "ducarne2017":   # the example site's 4,000 scenarios: 183 on test
        assert now["test"]["cells_at_both_targets"] == 184
