"""An ensemble per hump shape (``surrogate experts``): each scenario goes through the
members of its own shape only.

One network with the shape as a one-hot input fits each shape less well than a network of
its own (docs/surrogate.md, "Session 23": one member trained on the flat-top rows alone
took that shape's test median from 1.85 to 1.40 % and its worst p95 from 15.2 to 12.5 %):
the shapes compete for the same weights. Members per shape cost no prediction time, as a
scenario is evaluated by its shape's ensemble only; they cost three trainings, each on a
third of the rows, and three times the weights.

A shape's checkpoint is an ordinary one trained with ``surrogate train --shape S``
(``TrainConfig.shape``): its split is the whole set's restricted to that shape (the
validation and test scenarios are those of the whole set's split), and it may carry its
own residual correction (``surrogate correct``, from its shape's training rows) and its
own calibrated interval (its shape's validation rows). ``surrogate experts A B C --data
DIR --out OUT`` checks that the three are of the same soil, vehicle, domain, training set
and split, one per shape, and writes::

    OUT/meta.json      format "humpvib-surrogate", ``experts`` = {"by": "shape",
                       "models": {shape: sub-directory}}, soil, vehicle, bounds, dataset,
                       split (of all shapes), the test metrics of the whole test split
    OUT/<shape>/       each shape's checkpoint, copied as it is (its own meta.json,
                       weights and residual table, each checked on loading)

:func:`surrogate.predict.load_model` gives an :class:`ExpertsModel`, which predicts like a
:class:`surrogate.predict.SurrogateModel` (the same ``predict``, ``predict_arrays``,
``Result`` documents and ``in_domain``: a shape's box, spread threshold and interval).
"""

from __future__ import annotations

import copy
import shutil
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from highfi.errors import InputError
from surrogate import domain
from surrogate.model import (
    EXPERTS_FORMAT_VERSION,
    EXPERTS_KEY,
    FORMAT,
    META_FILE,
    refusal,
    staged_dir,
    versions,
)
from surrogate.predict import Prediction, SurrogateModel, gate_of, input_arrays, without_gate

KEY = EXPERTS_KEY
BY = "shape"
# what every shape's checkpoint must share (meta.json keys; "split" less its shape)
SHARED_META = ("soil", "vehicle", "bounds", "inputs", "outputs")


def _split_of_all(meta: dict) -> dict:
    """A shape checkpoint's split as the whole set's (no shape, no counts)."""
    return {k: v for k, v in (meta.get("split") or {}).items()
            if k in ("seed", "val_fraction", "test_fraction", "method")}


def check_experts(models: dict[str, SurrogateModel], where: str) -> None:
    """Raise :class:`InputError` unless ``models`` maps every hump shape to a checkpoint of
    that shape only, all of the same soil, vehicle, domain, training set, split and interval
    (``where`` names them in the message). Their intervals must be of the same level; their
    scales may differ (a corrected shape's is the spread and its neighbours')."""
    if sorted(models) != sorted(domain.SHAPES):
        raise InputError(f"{where}: the shapes are {', '.join(models) or 'none'}; give one "
                         f"checkpoint for each of {', '.join(domain.SHAPES)}")
    first_shape = domain.SHAPES[0]
    first = models[first_shape]
    for shape, m in models.items():
        name = f"{where}: the {shape!r} checkpoint ({str(m.path)!r})"
        if isinstance(m, ExpertsModel):
            raise InputError(f"{name} is itself an ensemble per shape")
        if m.shape != shape:
            what = "all shapes" if m.shape is None else repr(m.shape)
            raise InputError(f"{name} is trained on {what}; train it with surrogate train "
                             f"--shape {shape}")
        for key in SHARED_META:
            if m.meta.get(key) != first.meta.get(key):
                raise InputError(f"{name} differs in {key!r} from the {first_shape!r} one")
        if (m.meta.get("dataset") or {}).get("hash") != (
                first.meta.get("dataset") or {}).get("hash"):
            raise InputError(f"{name} is trained on another training set (dataset hash) than "
                             f"the {first_shape!r} one")
        if _split_of_all(m.meta) != _split_of_all(first.meta):
            raise InputError(f"{name} has another split (seed or fractions) than the "
                             f"{first_shape!r} one")
        if m.interval_level != first.interval_level:
            raise InputError(f"{name} has another calibrated interval (level "
                             f"{m.interval_level!r}, against {first.interval_level!r}); "
                             "calibrate them alike (surrogate calibrate --level)")


class ExpertsModel(SurrogateModel):
    """A :class:`surrogate.predict.SurrogateModel` per hump shape (``experts[shape]``),
    loaded from an ``experts`` checkpoint directory (:func:`load_experts`); a scenario is
    predicted by its shape's model. Predicts through the same interface; ``ensemble`` and
    ``correction`` are those of the first shape's model (for their configuration)."""

    def __init__(self, experts: dict[str, SurrogateModel], meta: dict,
                 path: Path | None = None) -> None:   # no super().__init__: no network of its own
        check_experts(experts, str(path) if path else "experts")
        self.experts = {s: experts[s] for s in domain.SHAPES}
        first = self.experts[domain.SHAPES[0]]
        self.meta, self.path = meta, path
        self.soil, self.vehicle, self.bounds = first.soil, first.vehicle, first.bounds
        self.shape = None
        self.interval_level = first.interval_level
        scales = {m.interval_scale for m in self.experts.values()}
        self.interval_scale = scales.pop() if len(scales) == 1 else None   # None: per shape
        self.ensemble, self.correction = first.ensemble, first.correction
        self.gate = gate_of(meta, self.interval_level is not None)
        # each shape's model applies its own limit (surrogate.dataset.STEEP_HUMPS_CHANGED);
        # the whole is reported as the strictest
        self.made_by = first.made_by
        limits = [m.steep_limit for m in self.experts.values() if m.steep_limit is not None]
        self.steep_limit = min(limits) if limits else None

    def __repr__(self) -> str:
        return (f"ExpertsModel(soil={self.soil!r}, members per shape="
                f"{[m.ensemble.config.n_members for m in self.experts.values()]}, "
                f"path={str(self.path) if self.path else None!r})")

    def network_alone(self) -> ExpertsModel:
        return ExpertsModel({s: m.network_alone() for s, m in self.experts.items()},
                            without_gate(self.meta), self.path)

    def log_members(self, shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
        raise InputError("an ensemble per shape has members per shape: use "
                         "experts[shape].log_members")

    def predict_arrays(self, shape_idx, cont, *, vehicle_ok=None) -> Prediction:
        """The prediction of each row's shape's model, as one :class:`Prediction`."""
        shape_idx, cont = input_arrays(shape_idx, cont)
        n = len(cont)
        parts = [(np.flatnonzero(shape_idx == s), m)
                 for s, m in enumerate(self.experts.values())]
        parts = [(rows, m) for rows, m in parts if len(rows)]
        if len(parts) == 1:   # one shape (a single scenario, say): its model's prediction
            return parts[0][1].predict_arrays(shape_idx, cont, vehicle_ok=vehicle_ok)
        value = np.empty((n, domain.N_OUTPUTS))
        spread = np.empty((n, domain.N_OUTPUTS), dtype=np.float32)
        in_box, in_domain = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        half = None if self.interval_level is None else np.empty_like(spread)
        scale = np.empty_like(spread)
        for rows, m in parts:
            p = m.predict_arrays(shape_idx[rows], cont[rows],
                                 vehicle_ok=None if vehicle_ok is None else vehicle_ok[rows])
            value[rows], spread[rows], scale[rows] = p.value_m_s, p.spread, p.scale
            in_box[rows], in_domain[rows] = p.in_box, p.in_domain
            if half is not None:
                half[rows] = p.half_width_ln
        return Prediction(value, spread, in_box, in_domain, half, scale)

    def domain_report(self, scenario) -> list[str]:
        """Why ``scenario`` is outside the domain of its shape's model ([] if inside)."""
        domain.scenario_inputs([scenario])   # an uncovered shape raises here
        return self.experts[scenario.hump.shape].domain_report(scenario)


def _safe_subdir(path: Path, name) -> Path:
    """``path / name`` for a plain directory name (no separators, not "." or ".."), or a
    refusal: a checkpoint names its parts, it does not point elsewhere."""
    if (not isinstance(name, str) or not name or name in (".", "..") or "/" in name
            or "\\" in name or name.startswith(".")):
        raise refusal(path, f"{META_FILE}: {KEY} names {name!r}, not a sub-directory name")
    return path / name


def load_experts(path: Path, meta: dict) -> ExpertsModel:
    """The :class:`ExpertsModel` of an ``experts`` checkpoint directory (meta.json read and
    checked by :func:`surrogate.model.read_meta`), or :class:`InputError`."""
    from surrogate.predict import load_model

    doc = meta.get(KEY)
    if not isinstance(doc, dict) or doc.get("by") != BY or not isinstance(doc.get("models"),
                                                                          dict):
        raise refusal(path, f"{META_FILE}: {KEY} must be {{'by': {BY!r}, 'models': "
                            "{shape: sub-directory}}")
    models = {}
    for shape, name in doc["models"].items():
        sub = _safe_subdir(path, name)
        # refuses what is not a checkpoint, without executing it (and ExpertsModel what
        # is not one checkpoint of each shape)
        models[shape] = load_model(sub)
    try:
        return ExpertsModel(models, meta, path)
    except InputError as exc:
        raise refusal(path, str(exc)) from None


def experts_meta(models: dict[str, SurrogateModel], df) -> dict:
    """The metadata of an ensemble per shape over the training table ``df``: the first
    shape's soil, domain, dataset and split (of all shapes), the shapes' sub-directories,
    the test metrics and interval coverage of the whole test split (the prediction path of
    :class:`ExpertsModel`) and a record of each shape's checkpoint."""
    from surrogate.dataset import arrays
    from surrogate.metrics import error_summary, interval_summary
    from surrogate.train import split_labels

    first = models[domain.SHAPES[0]].meta
    meta = {k: copy.deepcopy(first[k]) for k in (*SHARED_META, "dataset") if k in first}
    meta["split"] = _split_of_all(first)
    lab = split_labels(df, meta["split"])
    meta["split"] |= {f"n_{name}": int(np.sum(lab == k))
                      for k, name in enumerate(("train", "val", "test"))}
    meta[KEY] = {"by": BY, "models": {s: s for s in domain.SHAPES}}
    meta["sources"] = {}
    for s, m in models.items():
        test = (m.meta.get("metrics") or {}).get("test")   # its own shape's test rows
        meta["sources"][s] = {
            "path": str(m.path), "weights_sha256": m.meta["weights"]["sha256"],
            "n_members": m.ensemble.config.n_members, "correction": m.correction is not None,
            "train_config": m.meta.get("train_config"), "history": m.meta.get("history"),
            "test": None if not test else {k: test[k] for k in (
                "n_scenarios", "overall_median", "worst_median", "worst_p95")}}
    first_model = models[domain.SHAPES[0]]
    if first_model.interval_level is not None:
        meta["interval"] = {"level": first_model.interval_level,
                            "scale": {s: m.interval_scale for s, m in models.items()}}
    te = np.flatnonzero(lab == 2)
    if len(te):
        shape_idx, cont, y = arrays(df)
        model = ExpertsModel(models, meta)
        pred = model.predict_arrays(shape_idx[te], cont[te])
        summary = error_summary(y[te], pred.value_m_s)
        test = {k: summary[k] for k in ("n_scenarios", "worst_median", "worst_p95",
                                        "overall_median")}
        test["per_output"] = {"median": summary["median"], "p95": summary["p95"]}
        if pred.half_width_ln is not None:
            test["interval"] = interval_summary(y[te], pred.value_m_s, pred.half_width_ln)
        meta["metrics"] = {"test": test}
    else:
        meta["metrics"] = {"test": None}
    meta["versions"] = versions()
    meta["created_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
    meta["made_by"] = "surrogate experts"
    return meta


def experts_dir(model_dirs: Sequence[str | Path], data: str | Path, out: str | Path, *,
                echo=print) -> dict:
    """``surrogate experts``: load one checkpoint per hump shape (``model_dirs``, any
    order), check them (:func:`check_experts`) against their training set ``data``, and
    write the ensemble per shape to ``out`` atomically (each checkpoint copied into
    ``out/<shape>/`` without its ``evaluation/``). Returns its meta.json."""
    from surrogate.dataset import dataset_hash, load_dataset, write_json
    from surrogate.predict import load_model

    loaded = [load_model(d) for d in model_dirs]
    by_shape: dict[str, SurrogateModel] = {}
    for d, m in zip(model_dirs, loaded, strict=True):
        if m.shape is None:   # (an ExpertsModel has none either)
            what = "an ensemble per shape" if isinstance(m, ExpertsModel) else "of all shapes"
            raise InputError(f"{str(d)!r} is {what}; give checkpoints trained with "
                             "surrogate train --shape S, one per shape")
        if m.shape in by_shape:
            raise InputError(f"{str(d)!r} and {str(by_shape[m.shape].path)!r} are both of "
                             f"the {m.shape!r} shape; give one checkpoint per shape")
        by_shape[m.shape] = m
    check_experts(by_shape, "surrogate experts")
    df = load_dataset(data)
    if dataset_hash(df) != by_shape[domain.SHAPES[0]].meta["dataset"]["hash"]:
        raise InputError(f"data = {str(data)!r} is not the training set of the checkpoints "
                         "(dataset hash differs); give the set they were trained on")
    meta = experts_meta(by_shape, df)
    dst = Path(out)
    with staged_dir(dst) as tmp:
        for shape, m in by_shape.items():
            (tmp / shape).mkdir()
            for p in Path(m.path).iterdir():   # the checkpoint's files, not its evaluation
                if p.is_file():
                    shutil.copy2(p, tmp / shape / p.name)
        write_json(tmp / META_FILE, meta | {"format": FORMAT,
                                            "format_version": EXPERTS_FORMAT_VERSION})
    test = meta["metrics"]["test"]
    if echo is not None:
        echo(f"{dst}: an ensemble per shape ("
             + ", ".join(f"{s} {m.ensemble.config.n_members} members"
                         + (" corrected" if m.correction is not None else "")
                         for s, m in by_shape.items()) + ")")
        if test:
            echo(f"{dst}: test split ({test['n_scenarios']} scenarios): worst median "
                 f"{100 * test['worst_median']:.2f} %, worst p95 "
                 f"{100 * test['worst_p95']:.2f} %, overall median "
                 f"{100 * test['overall_median']:.2f} %")
    return meta
