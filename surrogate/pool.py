"""Pool ensembles trained on the same rows into one checkpoint (``surrogate pool``).

The error of an ensemble's mean falls with its size (on the ducarne2017 set, about
1.21 % + 0.36 % / members overall, docs/surrogate.md "Session 22"), and two trainings of
five members cost what one of ten does. Pooling stacks their members into one
:class:`surrogate.model.Ensemble`, which predicts, member for member, what the sources
predict: every source must be of the same soil, vehicle, domain, training set, split,
input features and layer widths (the batched network has one width per layer).

A source that predicts all 184 columns (``outputs="all"``) and one that predicts the 138
x, y and z columns (``"components"``) pool into a components network: the first's 46
"max" rows of the last layer are dropped, which changes no prediction (the prediction's
"max" is the largest component, :func:`surrogate.domain.complete_outputs`). The output
standardisation of the first source is kept; another source's last layer is re-expressed
for it in float64 (the identity, bit for bit, when the two were computed from the same
rows, as they are for one training set and split).

What the checkpoint says about its held-out rows (spread threshold, calibrated interval,
test metrics) is then computed again from the training set, as ``surrogate calibrate``
does (:func:`surrogate.train.held_out_meta`), and ``meta["pooled_from"]`` records each
source (its weights' SHA-256, its training configuration and history).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from highfi.errors import InputError
from surrogate import domain
from surrogate.config import TrainConfig
from surrogate.dataset import arrays, dataset_hash, load_dataset
from surrogate.model import (
    Ensemble,
    ModelConfig,
    load_checkpoint,
    read_meta,
    save_checkpoint,
    versions,
)
from surrogate.train import held_out_meta, split_labels

# what every source must share (meta.json keys), and the architecture fields
SHARED_META = ("soil", "vehicle", "bounds", "inputs", "split")
SHARED_ARCHITECTURE = ("features", "n_features", "hidden", "activation", "heads",
                       "trunk_layers")
# training settings that decide the held-out metadata, which must agree too
SHARED_TRAINING = ("spread_factor", "spread_quantile", "interval_level")


def _describe(path, meta: dict) -> str:
    return f"{str(path)!r} ({meta['architecture']['n_members']} members)"


def check_poolable(sources: Sequence[tuple[Path, Ensemble, dict]]) -> None:
    """Raise :class:`InputError` naming the first setting in which a source differs from
    the first one (or if there are fewer than two)."""
    if len(sources) < 2:
        raise InputError(f"models: {len(sources)} given; pooling needs at least two "
                         "checkpoint directories")
    path0, ens0, meta0 = sources[0]
    defaults = TrainConfig().to_json()
    for path, ens, meta in sources[1:]:
        def differs(what: str, a, b, path=path, meta=meta) -> InputError:
            return InputError(f"models: {_describe(path, meta)} has {what} = {b!r}, but "
                              f"{_describe(path0, meta0)} has {a!r}; only ensembles trained on "
                              "the same rows with the same features and widths pool")
        if meta["dataset"]["hash"] != meta0["dataset"]["hash"]:
            raise differs("dataset hash", meta0["dataset"]["hash"][:12],
                          meta["dataset"]["hash"][:12])
        for key in SHARED_META:
            if meta.get(key) != meta0.get(key):
                raise differs(key, meta0.get(key), meta.get(key))
        for key in SHARED_ARCHITECTURE:
            a, b = getattr(ens0.config, key), getattr(ens.config, key)
            if a != b:
                raise differs(f"architecture {key}", a, b)
        tc0, tc = meta0.get("train_config", {}), meta.get("train_config", {})
        for key in SHARED_TRAINING:
            a, b = tc0.get(key, defaults[key]), tc.get(key, defaults[key])
            if a != b:
                raise differs(f"train_config {key}", a, b)
        for name in ("x_lo", "x_hi"):   # set by the bounds; checked in case they were not
            if not torch.equal(getattr(ens0, name), getattr(ens, name)):
                raise InputError(f"models: {_describe(path, meta)} scales its inputs "
                                 f"otherwise ({name}) than {_describe(path0, meta0)}; only "
                                 "ensembles trained on the same rows and domain pool")


def _output_scalers(ens: Ensemble, keep: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean, std) of ``ens``'s output standardisation on the 184-column positions
    ``keep`` (float64)."""
    j = torch.from_numpy(np.searchsorted(domain.NETWORK_OUTPUTS[ens.config.outputs], keep))
    return ens.y_mean.double()[j], ens.y_std.double()[j]


def _rescale_last(w: torch.Tensor, b: torch.Tensor, ratio: torch.Tensor,
                  shift: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A last layer re-expressed for other output scalers, in float64 then float32:
    (h w_k + b_k) std_k + mean_k = (h w' + b') std + mean, with ``ratio`` = std_k / std
    and ``shift`` = (mean_k - mean) / std on the layer's output positions."""
    return ((w.double() * ratio).float(), (b.double() * ratio + shift).float())


def pool_ensembles(ensembles: Sequence[Ensemble]) -> Ensemble:
    """One ensemble of all members of ``ensembles`` (in order), whose member k predicts
    what its source's member predicts: same inputs and hidden layers (and heads), the last
    layer cut to the shared outputs and re-expressed for the first source's output
    scalers. The sources must be poolable (:func:`check_poolable` on their checkpoints)."""
    first = ensembles[0]
    outputs = ("all" if all(e.config.outputs == "all" for e in ensembles) else "components")
    keep = domain.NETWORK_OUTPUTS[outputs]
    config = ModelConfig(hidden=first.config.hidden, activation=first.config.activation,
                         features=first.config.features, outputs=outputs,
                         heads=first.config.heads, trunk_layers=first.config.trunk_layers,
                         n_members=sum(e.config.n_members for e in ensembles))
    heads = config.heads != "none"
    # each head's output positions among the pooled outputs: (heads, out)
    head_cols = torch.as_tensor(np.stack(config.groups)) if heads else None
    mean, std = _output_scalers(first, keep)
    layers = [[[] for _ in first.weights], [[] for _ in first.biases],
              [[] for _ in first.head_weights], [[] for _ in first.head_biases]]
    with torch.no_grad():
        for ens in ensembles:
            mean_k, std_k = _output_scalers(ens, keep)
            ratio, shift = std_k / std, (mean_k - mean) / std
            params = [[p.detach().clone() for p in ps] for ps in
                      (ens.weights, ens.biases, ens.head_weights, ens.head_biases)]
            if heads:   # a heads network is "components": its outputs are the pooled ones
                params[2][-1], params[3][-1] = _rescale_last(
                    params[2][-1], params[3][-1], ratio[head_cols][:, None, :],
                    shift[head_cols][:, None, :])
            else:
                cols = torch.from_numpy(np.searchsorted(
                    domain.NETWORK_OUTPUTS[ens.config.outputs], keep))
                params[0][-1], params[1][-1] = _rescale_last(
                    params[0][-1][..., cols], params[1][-1][..., cols], ratio, shift)
            for pooled_ps, ps in zip(layers, params, strict=True):
                for acc, p in zip(pooled_ps, ps, strict=True):
                    acc.append(p)
        pooled = Ensemble(config)
        for acc_ps, ps in zip(layers, (pooled.weights, pooled.biases, pooled.head_weights,
                                       pooled.head_biases), strict=True):
            for acc, p in zip(acc_ps, ps, strict=True):
                p.copy_(torch.cat(acc))
        pooled.set_scalers(first.x_lo, first.x_hi, mean.float(), std.float())
    return pooled.eval()


def _source_record(path: Path, meta: dict) -> dict:
    return {"path": str(path), "weights_sha256": meta["weights"]["sha256"],
            "n_members": meta["architecture"]["n_members"],
            "outputs": meta["architecture"].get("outputs", "all"),
            "train_config": meta.get("train_config"), "history": meta.get("history"),
            "created_utc": meta.get("created_utc"),
            "test_overall_median": ((meta.get("metrics") or {}).get("test") or {}).get(
                "overall_median")}


def pooled_meta(sources: Sequence[tuple[Path, Ensemble, dict]]) -> dict:
    """The metadata of the pooled checkpoint before its held-out part is computed: the
    first source's (soil, domain, dataset, split, training configuration), the members'
    histories in member order and ``pooled_from``."""
    meta0 = sources[0][2]
    keep = ("soil", "vehicle", "bounds", "inputs", "outputs", "dataset", "split",
            "train_config")
    meta = {k: copy.deepcopy(meta0[k]) for k in keep if k in meta0}
    hist = [m.get("history") or {} for _, _, m in sources]
    meta["history"] = {
        "best_epoch": [e for h in hist for e in h.get("best_epoch", [])],
        "best_val_loss": [v for h in hist for v in h.get("best_val_loss", [])],
        "seconds": float(sum(h.get("seconds", 0.0) for h in hist)),
        "stopped_by": "pooled"}
    meta["pooled_from"] = [_source_record(p, m) for p, _, m in sources]
    meta["versions"] = versions()
    meta["created_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
    return meta


def pool_dir(model_dirs: Sequence[str | Path], data: str | Path, out: str | Path, *,
             echo=print) -> dict:
    """``surrogate pool``: load the checkpoints ``model_dirs``, check they pool, stack
    their members, compute the held-out metadata on their training set ``data`` and write
    the checkpoint to ``out`` (atomically; ``out`` may be one of the sources). Returns its
    meta.json."""
    sources = []
    for d in model_dirs:
        ens, meta = load_checkpoint(d)
        sources.append((Path(d), ens, meta))
    check_poolable(sources)
    df = load_dataset(data)
    if dataset_hash(df) != sources[0][2]["dataset"]["hash"]:
        raise InputError(f"data = {str(data)!r} is not the training set of the models "
                         "(dataset hash differs); give the set they were trained on")
    pooled = pool_ensembles([e for _, e, _ in sources])
    meta = pooled_meta(sources)
    lab = split_labels(df, meta["split"])
    va, te = np.flatnonzero(lab == 1), np.flatnonzero(lab == 2)
    shape_idx, cont, y = arrays(df)
    tc = TrainConfig().to_json() | meta.get("train_config", {})
    meta = held_out_meta(pooled, meta, shape_idx, cont, y, va, te,
                         spread_factor=tc["spread_factor"],
                         spread_quantile=tc["spread_quantile"], level=tc["interval_level"])
    path = save_checkpoint(pooled, out, meta)
    meta = read_meta(path)
    test = meta["metrics"]["test"]
    if echo is not None:
        echo(f"{path}: {pooled.config.n_members} members ({pooled.config.outputs} outputs) "
             f"from {len(sources)} checkpoints")
        if test:
            echo(f"{path}: test split ({test['n_scenarios']} scenarios): worst median "
                 f"{100 * test['worst_median']:.2f} %, worst p95 "
                 f"{100 * test['worst_p95']:.2f} %, overall median "
                 f"{100 * test['overall_median']:.2f} %")
    return meta
