"""The accuracy gate (``surrogate gate``): which predictions the surrogate answers, and
which it leaves to the full solver so that what a user is given meets the accuracy target.

The surrogate alone does not meet the 95th-percentile half of the target (docs/surrogate.md:
its worst cell's p95 is 8.2 % against 5 %), and no training lever has moved that tail.
What is served can meet it anyway: the app answers a scenario from the surrogate only when
its calibrated interval is narrow, and from the full solver (``highfi.run``, whose answer
is the reference itself) otherwise. The gate is that rule, set from the validation split:

- the score of a prediction is its largest calibrated ln half-width over all 184 outputs
  (``Prediction.half_width_ln``), or its largest ensemble spread for a checkpoint without
  a calibrated interval (:data:`SCORES`);
- a prediction is *answered* when it is in the surrogate's domain (``in_domain``) and its
  score is at or below the gate's threshold; the others go to the full solver;
- the threshold is the largest for which, over the validation scenarios, the *served*
  errors (an answered scenario's own error, 0 for one sent to the full solver) have a
  median at or below ``median`` and a 95th percentile at or below ``p95`` in every one of
  the 184 cells (:func:`gate_threshold`). Answering fewer scenarios only lowers every
  cell's quantiles, so the largest such threshold is found by bisection.

``meta["gate"]`` records the rule, the targets, the validation and test figures (the
test split is scored, never used to set it) and what set it (command, training-set hash,
versions, time). :meth:`Gate.answered` applies it to a
:class:`surrogate.predict.Prediction`. A threshold that would answer every validation
scenario is recorded as their largest score (what lies beyond was not checked), one that
would answer none as null.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from highfi.errors import InputError, check_range
from surrogate import domain
from surrogate.metrics import TARGET_MEDIAN, TARGET_P95

KEY = "gate"
#: what a gate's threshold compares: the largest calibrated ln half-width (a checkpoint
#: with an interval), or the largest ensemble spread (std of ln over the members)
SCORES = ("largest calibrated ln half-width", "largest spread")


@dataclass(frozen=True)
class Gate:
    """A model's accuracy gate: ``score`` (one of :data:`SCORES`) at or below
    ``threshold`` (ln units) is answered by the surrogate; ``median`` and ``p95`` are the
    per-cell targets (relative error, -) it was set for."""

    score: str
    threshold: float
    median: float = TARGET_MEDIAN
    p95: float = TARGET_P95

    @classmethod
    def from_meta(cls, meta: dict) -> Gate | None:
        """The gate recorded in a checkpoint's ``meta`` (None if it has none), or
        :class:`InputError` for one this code cannot apply."""
        doc = meta.get(KEY)
        if doc is None:
            return None
        if not isinstance(doc, dict):
            raise InputError(f"meta.json: {KEY} must be an object, not {type(doc).__name__}")
        score, t = doc.get("score"), doc.get("threshold")
        if score not in SCORES:
            raise InputError(f"meta.json: {KEY} score = {score!r}; this code knows "
                             f"{' and '.join(map(repr, SCORES))}")
        if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)
                              or math.isnan(t)):
            raise InputError(f"meta.json: {KEY} threshold = {t!r}: give a number or null "
                             "(null: nothing is answered)")
        targets = doc.get("targets") or {}
        if not isinstance(targets, dict):
            raise InputError(f"meta.json: {KEY} targets must be an object, not "
                             f"{type(targets).__name__}")
        median, p95 = (check_range(f"meta.json: {KEY} target {k}", targets.get(k, d), 0.0,
                                   1.0, "(-)", lo_open=True)
                       for k, d in (("median", TARGET_MEDIAN), ("p95", TARGET_P95)))
        return cls(score, -math.inf if t is None else float(t), median, p95)

    def score_of(self, pred) -> np.ndarray:
        """Each prediction's score (n,) for this gate."""
        if self.score == SCORES[0]:
            if pred.half_width_ln is None:
                raise InputError(f"the gate compares the {SCORES[0]}, but this model has no "
                                 "calibrated interval (surrogate calibrate adds one)")
            return pred.half_width_ln.max(axis=1)
        return pred.spread.max(axis=1)

    def answered(self, pred) -> np.ndarray:
        """(n,) True where the surrogate answers: in its domain and within the gate."""
        return np.asarray(pred.in_domain) & (self.score_of(pred) <= self.threshold)


def score_name(pred) -> str:
    """The score a gate uses for a model whose predictions look like ``pred``."""
    return SCORES[0] if pred.half_width_ln is not None else SCORES[1]


def served(err: np.ndarray, answered: np.ndarray) -> np.ndarray:
    """The errors of what is served (n, k): an answered row's own, 0 for a row sent to
    the full solver (whose answer is the reference)."""
    return np.where(np.asarray(answered)[:, None], err, 0.0)


def served_figures(err: np.ndarray, answered: np.ndarray, *, median: float = TARGET_MEDIAN,
                   p95: float = TARGET_P95) -> dict:
    """What serving ``answered`` rows from the surrogate and the rest from the full solver
    gives, per cell: the answered fraction, the served errors' worst median and p95, the
    cells at each target and at both, and the answered rows' own worst p95."""
    e = served(err, answered)
    med, q = np.median(e, axis=0), np.quantile(e, 0.95, axis=0)
    a = np.asarray(answered)
    own = float(np.quantile(err[a], 0.95, axis=0).max()) if a.any() else None
    return {"n_scenarios": int(len(e)), "answered_fraction": float(a.mean()) if len(a) else 0.0,
            "worst_median": float(med.max()), "worst_p95": float(q.max()),
            "overall_median": float(np.median(e)),
            "cells_at_median_target": int(np.sum(med <= median)),
            "cells_at_p95_target": int(np.sum(q <= p95)),
            "cells_at_both_targets": int(np.sum((med <= median) & (q <= p95))),
            "answered_worst_p95": own}


def _meets(err, answered, median, p95) -> bool:
    """Every cell of the served errors at or below both targets (what the bisection asks,
    without the rest of :func:`served_figures`)."""
    e = served(err, answered)
    return bool(np.all(np.median(e, axis=0) <= median)
                and np.all(np.quantile(e, 0.95, axis=0) <= p95))


def gate_threshold(err: np.ndarray, score: np.ndarray, ok: np.ndarray | None = None, *,
                   median: float = TARGET_MEDIAN, p95: float = TARGET_P95) -> float:
    """The largest threshold on ``score`` (n,) at which serving the rows with ``ok`` (in
    the domain; all if None) and score <= threshold from the surrogate, and the rest from
    the full solver, keeps every column of the errors ``err`` (n, k) at or below both
    targets. ``inf`` when everything in the domain may be answered, ``-inf`` when nothing
    may (or when there are no rows)."""
    err, score = np.asarray(err, dtype=float), np.asarray(score, dtype=float)
    ok = np.ones(len(score), dtype=bool) if ok is None else np.asarray(ok, dtype=bool)
    if err.ndim != 2 or len(err) != len(score) or len(ok) != len(score):
        raise ValueError(f"err {err.shape}, score {score.shape} and ok {ok.shape} must have "
                         "one row per scenario")
    if not len(score):
        return -math.inf
    if _meets(err, ok, median, p95):
        return math.inf
    cand = np.unique(score[ok])
    lo, hi = -1, len(cand) - 1   # answering up to cand[lo] meets (lo = -1: none); cand[hi] not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _meets(err, ok & (score <= cand[mid]), median, p95):
            lo = mid
        else:
            hi = mid
    return -math.inf if lo < 0 else float(cand[lo])


def gate_meta(model, df, *, median: float = TARGET_MEDIAN, p95: float = TARGET_P95) -> dict:
    """``meta["gate"]`` of ``model`` (a :class:`surrogate.predict.SurrogateModel` or an
    ensemble per shape) over its training table ``df``: the threshold from the validation
    split, and the served figures of the validation and the test split."""
    from surrogate.dataset import arrays
    from surrogate.metrics import relative_error
    from surrogate.train import split_labels

    lab = split_labels(df, model.meta["split"])
    shape_idx, cont, y = arrays(df)
    rows = {name: np.flatnonzero(lab == k) for k, name in ((1, "validation"), (2, "test"))}
    if not len(rows["validation"]):
        raise InputError("the model's split has no validation scenarios in this training set: "
                         "the gate is set on them")
    preds = {name: model.predict_arrays(shape_idx[r], cont[r]) for name, r in rows.items()}
    errs = {name: relative_error(y[rows[name]], preds[name].value_m_s) for name in rows}
    name = score_name(preds["validation"])
    probe = Gate(name, math.inf, median, p95)
    score = probe.score_of(preds["validation"])
    ok = np.asarray(preds["validation"].in_domain)
    t = gate_threshold(errs["validation"], score, ok, median=median, p95=p95)
    if t == math.inf:   # every validation scenario: up to the largest score checked
        t = float(score[ok].max()) if ok.any() else -math.inf
    gate = Gate(name, t, median, p95)
    doc = {"score": name, "threshold": None if t == -math.inf else t,
           "targets": {"median": median, "p95": p95}}
    for split, pred in preds.items():
        if len(rows[split]):
            doc[split] = served_figures(errs[split], gate.answered(pred), median=median,
                                        p95=p95)
    return doc


def gate_dir(model_dir: str | Path, data: str | Path, *, median_pct: float = 100 * TARGET_MEDIAN,
             p95_pct: float = 100 * TARGET_P95, echo=print) -> dict:
    """``surrogate gate``: set the accuracy gate of the checkpoint (or ensemble per shape)
    ``model_dir`` from the validation split of its training set ``data``, score it on the
    test split, and rewrite its ``meta.json`` in place (atomically). Returns the gate."""
    from surrogate.dataset import dataset_hash, load_dataset, write_json
    from surrogate.model import META_FILE, versions
    from surrogate.predict import load_model

    check_range("median target", median_pct, 0.0, 100.0, "%", lo_open=True)
    check_range("p95 target", p95_pct, 0.0, 100.0, "%", lo_open=True)
    model = load_model(model_dir)
    df = load_dataset(data)
    if model.meta["dataset"]["hash"] != dataset_hash(df):
        raise InputError(f"data = {str(data)!r} is not the training set of "
                         f"{str(model_dir)!r} (dataset hash differs); set the gate on the "
                         "set the model was trained on")
    doc = gate_meta(model, df, median=median_pct / 100, p95=p95_pct / 100)
    doc |= {"made_by": "surrogate gate", "dataset_hash": model.meta["dataset"]["hash"],
            "versions": versions(), "created_utc": datetime.now(UTC).isoformat(
                timespec="seconds")}
    meta = copy.deepcopy(model.meta)
    meta[KEY] = doc
    path = Path(model.path) / META_FILE
    write_json(path, meta)
    if echo is not None:
        t = doc["threshold"]
        echo(f"{path}: gate on the {doc['score']} <= "
             + ("(none: nothing is answered)" if t is None else f"{t:.4g}")
             + f", for a median <= {median_pct:g} % and a p95 <= {p95_pct:g} % in every cell")
        for split in ("validation", "test"):
            f = doc.get(split)
            if f:
                echo(f"{path}: {split} ({f['n_scenarios']} scenarios): the surrogate answers "
                     f"{100 * f['answered_fraction']:.1f} %, the full solver the rest; served "
                     f"worst median {100 * f['worst_median']:.2f} %, worst p95 "
                     f"{100 * f['worst_p95']:.2f} %, cells at both targets "
                     f"{f['cells_at_both_targets']}/{domain.N_OUTPUTS}")
    return doc
