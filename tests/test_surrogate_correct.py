"""The residual correction (``surrogate correct``, surrogate/correct.py): the estimate is
the inverse-distance-weighted mean of the nearest training residuals (against a brute-force
search written here), the stored residuals are the network's on the training split only,
the corrected prediction is the network's ln mean plus the estimate with "max" the largest
corrected component, the held-out figures are the corrected prediction's, and a table that
is missing, altered or not a table is refused."""

from __future__ import annotations

import io
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from highfi.errors import InputError
from surrogate import domain, load_model
from surrogate.cli import main
from surrogate.correct import (
    EPS,
    RESIDUALS_FILE,
    Correction,
    CorrectionConfig,
    ResidualTable,
    correct_dir,
    residual_table,
)
from surrogate.dataset import arrays, generate
from surrogate.metrics import relative_error
from surrogate.model import load_checkpoint
from surrogate.predict import SurrogateModel
from surrogate.toy import ToyRunner
from surrogate.train import TrainConfig, calibrate_dir, split_labels

torch.set_num_threads(1)

TINY = TrainConfig(hidden=(16, 16), n_members=2, max_epochs=40, patience=40, batch_size=32)
BOUNDS = domain.BOUNDS


def _random_cont(rng, n, bounds=BOUNDS) -> np.ndarray:
    lo, hi = np.array([bounds[k] for k in domain.CONTINUOUS]).T
    return np.exp(rng.uniform(np.log(lo), np.log(hi), (n, len(lo))))


def _brute_force(table: ResidualTable, shape_idx, cont, bounds, *, dispersion=False):
    """The k nearest rows of the same shape by a full sort of all distances, computed from
    the inputs' definition (log axes, 0-1 over the bounds, times the scales): their
    weighted mean residual, and with ``dispersion`` also their weighted standard deviation
    about it (computed as the root of the weighted mean square deviation)."""
    cfg = table.config
    lo, hi = np.array([bounds[k] for k in domain.CONTINUOUS]).T
    c = np.clip(cont, lo, hi)
    uq = (np.log(c) - np.log(lo)) / (np.log(hi) - np.log(lo)) * np.array(cfg.scales)
    res = table.q.astype(np.float64) * cfg.step
    out = np.zeros((len(cont), res.shape[1]))
    disp = np.zeros_like(out)
    for n in range(len(cont)):
        rows = np.flatnonzero(table.shape_idx == shape_idx[n])
        if len(rows) < cfg.k:
            continue
        d = np.sqrt(((table.u[rows].astype(np.float64) - uq[n]) ** 2).sum(axis=1))
        near = np.argsort(d, kind="stable")[:cfg.k]
        w = 1 / (d[near] + EPS)
        out[n] = w @ res[rows[near]] / w.sum()
        disp[n] = np.sqrt(w @ (res[rows[near]] - out[n]) ** 2 / w.sum())
    return (out, disp) if dispersion else out


def test_the_estimate_is_the_weighted_mean_of_the_nearest_residuals():
    rng = np.random.default_rng(0)
    n = 400
    shape_idx = rng.integers(0, 2, n)            # no rows of the third shape
    cont = _random_cont(rng, n)
    log_true = rng.normal(-9, 1, (n, domain.N_OUTPUTS))
    log_pred = log_true - rng.normal(0, 0.05, log_true.shape)
    cfg = CorrectionConfig(k=5, scales=(0.5, 1.0, 2.0, 0.8))
    table = residual_table(log_pred, log_true, shape_idx, cont, BOUNDS, cfg)
    corr = Correction(table, BOUNDS)
    q_shape = rng.integers(0, 3, 60)
    q_cont = _random_cont(rng, 60)
    q_cont[:5] *= 3.0                           # outside the box: looked up at its edge
    got = corr(q_shape, q_cont)
    want = _brute_force(table, q_shape, q_cont, BOUNDS)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert np.all(got[q_shape == 2] == 0) and np.any(got[q_shape < 2] != 0)
    # the neighbours' dispersion: the same estimate, and their weighted standard deviation
    got2, disp = corr(q_shape, q_cont, dispersion=True)
    want2, want_disp = _brute_force(table, q_shape, q_cont, BOUNDS, dispersion=True)
    np.testing.assert_array_equal(got2, got)
    np.testing.assert_allclose(disp, want_disp, rtol=0, atol=2e-5)
    assert np.all(disp[q_shape == 2] == 0) and np.median(disp[q_shape < 2]) > 0.02
    # at a stored scenario its own residual dominates (its distance is float16 rounding)
    at_rows = corr(shape_idx[:50], cont[:50])
    own = table.residuals()[:50]
    assert np.median(np.abs(at_rows - own)) < 0.1 * np.median(np.abs(own))


def test_residuals_are_quantized_in_steps_and_clipped():
    rng = np.random.default_rng(1)
    n = 30
    log_true = rng.normal(-9, 1, (n, len(domain.COMPONENT_J)))
    res = rng.normal(0, 0.1, log_true.shape)
    res[0, :3] = (0.9, -0.9, 0.508)             # beyond +-127 steps of 0.004: clipped
    cont = _random_cont(rng, n)
    table = residual_table(log_true - res, log_true, np.zeros(n, int), cont, BOUNDS,
                           CorrectionConfig(step=0.004))   # (the default at least 0.008)
    assert table.q.dtype == np.int8 and table.u.dtype == np.float16 and table.n_clipped == 2
    back = table.residuals()
    inside = np.abs(res) < 127 * 0.004
    assert np.max(np.abs(back - res)[inside]) <= 0.002 + 1e-7
    np.testing.assert_allclose(back[0, :3], (0.508, -0.508, 0.508), rtol=1e-6)
    # without a step: the smallest of at least 0.008 that clips at most 0.01 % (none here)
    big = 2 * res
    auto = residual_table(log_true - big, log_true, np.zeros(n, int), cont, BOUNDS)
    assert auto.config.step == pytest.approx(np.quantile(np.abs(big), 1 - 1e-4) / 127)
    assert auto.n_clipped == 0 and np.max(np.abs(auto.residuals() - big)) <= auto.config.step
    small = residual_table(log_true - res / 100, log_true, np.zeros(n, int), cont, BOUNDS)
    assert small.config.step == 0.008 and small.n_clipped == 0
    # stored as differences along the distances, modulo 256: read back exactly
    from surrogate.correct import _delta, _undelta
    extreme = np.tile(np.array([127, -127, 127, 0, -127], np.int8), (4, 28))[:, :138].copy()
    for q in (table.q, extreme, auto.q):
        np.testing.assert_array_equal(_undelta(_delta(q)), q)
    with pytest.raises(InputError, match="not finite"):
        residual_table(np.zeros((2, 138)), np.full((2, 138), -np.inf), np.zeros(2, int),
                       _random_cont(rng, 2), BOUNDS)
    for bad, match in (({"k": 0}, r"k = 0 \(scenarios\) is out of range"),
                       ({"k": 2.5}, "k = 2.5 is not an integer"),
                       ({"scales": (1, 1, 1)}, "give 4 weights"),
                       ({"scales": (1, 0, 1, 1)}, r"scales\[length_m\] = 0"),
                       ({"step": 0.5}, "step = 0.5")):
        with pytest.raises(InputError, match=match):
            CorrectionConfig(**bad)


@pytest.fixture
def toy(toy_checkpoint):   # tests/conftest.py: (data, table, checkpoint), read only
    return toy_checkpoint


def test_the_corrected_prediction(toy, tmp_path):
    data, df, plain = toy
    s, c, y = arrays(df)
    out = tmp_path / "corrected"
    meta = correct_dir(plain, data, out, echo=None)
    model, base = load_model(out), load_model(plain)
    assert model.correction is not None and base.correction is None
    lab = split_labels(df, meta["split"])
    tr, te = np.flatnonzero(lab == 0), np.flatnonzero(lab == 2)
    doc = meta["correction"]
    assert doc["n_rows"] == len(tr) and doc["k"] == 6 and doc["rows"] == "train split"
    assert doc["made_by"] == "surrogate correct" and "torch" in doc["versions"]
    assert (out / RESIDUALS_FILE).is_file() and not (out / "evaluation").exists()
    # the table: the network's residuals on the training rows, in int8 steps
    log_base = np.log(base.predict_arrays(s[tr], c[tr]).value_m_s)
    res = (np.log(y[tr]) - log_base)[:, domain.COMPONENT_J]
    table = model.correction.table
    step = doc["step"]
    assert len(table.q) == len(tr) and table.config.step == step >= 0.008
    np.testing.assert_allclose(table.residuals(), np.clip(res, -127 * step, 127 * step),
                               rtol=0, atol=step / 2 + 1e-6)
    assert doc["clipped_residuals"] == int(np.sum(np.abs(np.rint(res / step)) > 127))
    assert doc["clipped_residuals"] <= 1e-4 * res.size
    # the prediction: the network's ln mean plus the estimate on x, y, z; "max" the largest
    for rows in (slice(0, 3), slice(None)):        # the numpy pass and the torch pass
        p0, p1 = base.predict_arrays(s[rows], c[rows]), model.predict_arrays(s[rows], c[rows])
        want = np.log(p0.value_m_s)
        want[:, domain.COMPONENT_J] += model.correction(s[rows], c[rows])
        for ind in domain.INDICATORS:
            comps = [domain.output_block(ind, k) for k in ("x", "y", "z")]
            want[:, domain.output_block(ind, "max")] = np.max([want[:, b] for b in comps], 0)
        np.testing.assert_allclose(np.log(p1.value_m_s), want, rtol=0, atol=2e-6)
        np.testing.assert_array_equal(p1.spread, p0.spread)
    # the lookup in its own thread (the default for more than 4 rows) or in the caller's
    inline = load_model(out)
    inline.background_correction = False
    np.testing.assert_array_equal(inline.predict_arrays(s, c).value_m_s,
                                  model.predict_arrays(s, c).value_m_s)
    # one by one as batched
    one = np.concatenate([model.predict_arrays(s[i:i + 1], c[i:i + 1]).value_m_s
                          for i in range(20)])
    np.testing.assert_allclose(one, model.predict_arrays(s[:20], c[:20]).value_m_s,
                               rtol=2e-5)
    # the training rows come back nearly exact; the held-out figures are the corrected ones
    err_tr = np.median(relative_error(y[tr], model.predict_arrays(s[tr], c[tr]).value_m_s))
    err_tr0 = np.median(relative_error(y[tr], base.predict_arrays(s[tr], c[tr]).value_m_s))
    assert err_tr < 0.3 * err_tr0
    err = relative_error(y[te], model.predict_arrays(s[te], c[te]).value_m_s)
    test = meta["metrics"]["test"]
    assert test["overall_median"] == pytest.approx(float(np.median(err)), rel=1e-6)
    assert test["worst_p95"] == pytest.approx(float(np.quantile(err, 0.95, 0).max()), rel=1e-6)
    va = np.flatnonzero(lab == 1)   # what it does on the validation split, both ways
    for name, m in (("network", base), ("corrected", model)):
        e = relative_error(y[va], m.predict_arrays(s[va], c[va]).value_m_s)
        assert doc["validation"][name]["overall_median"] == pytest.approx(np.median(e),
                                                                          rel=1e-6)
        assert doc["validation"][name]["worst_median"] == pytest.approx(
            np.median(e, axis=0).max(), rel=1e-6)
    before = json.loads((plain / "meta.json").read_text())["metrics"]["test"]
    assert doc["test_before"]["worst_p95"] == before["worst_p95"]
    # corrected again (from the network alone): the same table and figures
    again = correct_dir(out, data, tmp_path / "again", echo=None)
    assert again["correction"]["test_before"] == doc["test_before"]
    assert again["correction"]["sha256"] == doc["sha256"] and again["metrics"] == meta["metrics"]
    # `surrogate calibrate` of the corrected checkpoint says the same
    again = calibrate_dir(out, data, echo=None)
    assert again["metrics"] == meta["metrics"] and again["interval"] == meta["interval"]
    # removed again: the network's figures, bit for bit those of the plain checkpoint
    removed = correct_dir(out, data, tmp_path / "removed", remove=True, echo=None)
    assert "correction" not in removed and load_model(tmp_path / "removed").correction is None
    assert removed["metrics"] == json.loads((plain / "meta.json").read_text())["metrics"]
    assert not (tmp_path / "removed" / RESIDUALS_FILE).exists()


def test_the_corrected_interval_is_scaled_by_the_neighbours_too(toy, tmp_path):
    """A corrected checkpoint's interval multiplies the members' spread and the
    neighbours' dispersion in quadrature ("max": the largest of its components'), its
    factors the split-conformal order statistic on the validation split; older
    corrected checkpoints (no "scale") keep the spread; the network alone has no interval."""
    from surrogate.predict import INTERVAL_SCALES
    data, df, plain = toy
    s, c, y = arrays(df)
    out = tmp_path / "corrected"
    meta = correct_dir(plain, data, out, echo=None)
    model, base = load_model(out), load_model(plain)
    assert meta["interval"]["scale"] == INTERVAL_SCALES[1] == model.interval_scale
    assert base.interval_scale == "spread"
    factor = np.asarray(meta["interval"]["factor"])

    def scale_of(m, rows):
        spread = m.predict_arrays(s[rows], c[rows]).spread.astype(np.float64)
        _, d = m.correction(s[rows], c[rows], dispersion=True)
        full = np.zeros_like(spread)
        full[:, domain.COMPONENT_J] = d
        for ind in domain.INDICATORS:
            comps = [full[:, domain.output_block(ind, k)] for k in ("x", "y", "z")]
            full[:, domain.output_block(ind, "max")] = np.max(comps, axis=0)
        return np.sqrt(spread ** 2 + full ** 2)

    for rows in (slice(0, 3), slice(None)):          # the numpy pass and the torch pass
        p = model.predict_arrays(s[rows], c[rows])
        np.testing.assert_allclose(p.half_width_ln, factor * scale_of(model, rows),
                                   rtol=1e-5, atol=1e-7)
    inline = load_model(out)
    inline.background_correction = False
    np.testing.assert_array_equal(inline.predict_arrays(s, c).half_width_ln,
                                  model.predict_arrays(s, c).half_width_ln)
    # the factors: per output, the ceil((n + 1) 0.95)-th smallest |ln error| / scale
    va = np.flatnonzero(split_labels(df, meta["split"]) == 1)
    ratio = (np.abs(np.log(model.predict_arrays(s[va], c[va]).value_m_s / y[va]))
             / scale_of(model, va))
    kth = int(np.ceil((len(va) + 1) * 0.95))
    np.testing.assert_allclose(factor, np.sort(ratio, axis=0)[kth - 1], rtol=1e-4)
    # the network alone: the plain checkpoint's values, and no interval of another scale
    alone = model.network_alone()
    assert alone.correction is None and alone.interval_factor is None
    np.testing.assert_array_equal(alone.predict_arrays(s, c).value_m_s,
                                  base.predict_arrays(s, c).value_m_s)
    assert alone.predict_arrays(s, c).half_width_ln is None
    # a corrected checkpoint calibrated before the scale existed: factor x spread
    path = out / "meta.json"
    old = json.loads(path.read_text())
    del old["interval"]["scale"]
    path.write_text(json.dumps(old))
    p = load_model(out).predict_arrays(s[:9], c[:9])
    np.testing.assert_allclose(p.half_width_ln, factor * p.spread, rtol=1e-6)
    # refused: an interval of the neighbours without a correction, or of an unknown scale
    removed = correct_dir(out, data, tmp_path / "removed", remove=True, echo=None)
    assert removed["interval"]["scale"] == "spread"
    for change, match in (({"scale": INTERVAL_SCALES[1]}, "needs the residual correction"),
                          ({"scale": "members"}, "interval scale = 'members'")):
        bad = json.loads((tmp_path / "removed" / "meta.json").read_text())
        bad["interval"].update(change)
        (tmp_path / "removed" / "meta.json").write_text(json.dumps(bad))
        with pytest.raises(InputError, match=match):
            load_model(tmp_path / "removed")


def test_a_bad_table_is_refused(toy, tmp_path):
    data, df, plain = toy
    out = tmp_path / "c"
    correct_dir(plain, data, out, CorrectionConfig(k=3), echo=None)
    meta_path = out / "meta.json"
    meta = json.loads(meta_path.read_text())
    blob = (out / RESIDUALS_FILE).read_bytes()
    (out / RESIDUALS_FILE).write_bytes(blob[: len(blob) // 2])      # truncated
    with pytest.raises(InputError, match="residuals.npz has SHA-256"):
        load_model(out)
    # a pickled object array, with its hash recorded: refused unread (allow_pickle=False)
    buf = io.BytesIO()
    np.savez(buf, u=np.zeros((2, 4), np.float16), shape_idx=np.zeros(2, np.int8),
             dq=np.array([{"a": 1}, None], dtype=object))
    (out / RESIDUALS_FILE).write_bytes(buf.getvalue())
    import hashlib
    meta["correction"]["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(InputError, match="not a residual table"):
        load_model(out)
    (out / RESIDUALS_FILE).unlink()
    with pytest.raises(InputError, match="residuals.npz is missing"):
        load_model(out)
    meta["correction"]["k"] = 0
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(InputError, match="not a usable surrogate checkpoint: k = 0"):
        load_model(out)
    other = tmp_path / "other"
    generate(other, n=40, seed=5, runner=ToyRunner(), progress=False, jobs=1)
    with pytest.raises(InputError, match="is not the training set"):
        correct_dir(plain, other, tmp_path / "x", echo=None)
    assert not (tmp_path / "x").exists()


def test_a_pooled_or_retrained_checkpoint_carries_no_table(toy, tmp_path):
    """The table belongs to the weights it was computed for: a checkpoint written anew
    (training, pooling) has none, and SurrogateModel without one is the network alone."""
    data, df, plain = toy
    out = correct_dir(plain, data, tmp_path / "c", echo=None)
    ens, meta = load_checkpoint(tmp_path / "c")
    assert meta["correction"] == out["correction"]
    from surrogate.pool import pool_dir
    pooled = pool_dir([tmp_path / "c", plain], data, tmp_path / "p", echo=None)
    assert "correction" not in pooled and not (tmp_path / "p" / RESIDUALS_FILE).exists()
    s, c, _ = arrays(df)
    np.testing.assert_array_equal(SurrogateModel(ens, meta).predict_arrays(s, c).value_m_s,
                                  load_model(plain).predict_arrays(s, c).value_m_s)


def test_cli_correct(toy, tmp_path, capsys):
    data, df, plain = toy
    out = tmp_path / "c"
    assert main(["correct", "--model", str(plain), "--data", str(data), "--out", str(out),
                 "--k", "4", "--scales", "0.5,1,1,1"]) == 0
    printed = capsys.readouterr().out
    assert "corrected from" in printed and "(before:" in printed
    doc = json.loads((out / "meta.json").read_text())["correction"]
    assert doc["k"] == 4 and doc["scales"] == [0.5, 1.0, 1.0, 1.0]
    flags = ["--shape", "watts", "--height-mm", "60", "--length-m", "3", "--speed-kmh", "30"]
    assert main(["predict", *flags, "--model", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == "surrogate"
    assert main(["correct", "--model", str(plain), "--data", str(data), "--out", str(out),
                 "--scales", "1,x"]) == 2
    assert "--scales = '1,x'" in capsys.readouterr().err
    assert main(["correct", "--model", str(plain), "--data", str(data), "--out", str(out),
                 "--k", "100"]) == 2
    assert "k = 100" in capsys.readouterr().err



def test_column_weights_from_a_corrected_model_are_its_networks(toy, tmp_path):
    """`surrogate train --column-weights-from` weighs the loss by the network's own
    validation errors, which a correction of the source checkpoint does not change."""
    from surrogate.train import train_dir
    data, df, plain = toy
    correct_dir(plain, data, tmp_path / "c", echo=None)
    cfg = replace(TINY, max_epochs=1, patience=1)
    weights = [json.loads((train_dir(data, tmp_path / name, cfg, column_weights_from=src)
                           / "meta.json").read_text())["train_config"]["column_weights"]
               for name, src in (("from-plain", plain), ("from-corrected", tmp_path / "c"))]
    assert weights[0] == weights[1] and np.std(weights[0]) > 0
