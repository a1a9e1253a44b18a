"""Training hyperparameters (no torch import: the CLI reads the defaults cheaply)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from highfi.errors import InputError, check_range

LOSSES = ("l1", "mse", "l1-tail")
# the input feature sets (surrogate.domain.FEATURE_SETS has their widths)
FEATURE_SETS = ("physics", "modal", "modal-kinks")
# what the network predicts (surrogate.domain.NETWORK_OUTPUTS has their columns): "all"
# 184 outputs, or "components": the 138 x, y and z ones ("max" is their largest)
NETWORK_OUTPUTS = ("all", "components")
# heads of their own on a shared trunk (surrogate.domain.head_groups has their outputs):
# "none" one network per member; "component" a head each for x, y and z
NETWORK_HEADS = ("none", "component")


def check_heads(heads: str, outputs: str, trunk_layers: int | None,
                hidden: tuple[int, ...]) -> int | None:
    """Validate a network's heads (``ModelConfig.heads``, ``TrainConfig.heads``); return its
    number of shared hidden layers (None without heads; the default: all but the last two,
    at least one)."""
    if heads not in NETWORK_HEADS:
        raise InputError(f"heads = {heads!r} is not known; allowed values: "
                         f"{', '.join(NETWORK_HEADS)}")
    if heads == "none":
        if trunk_layers is not None:
            raise InputError(f"trunk_layers = {trunk_layers} is set but heads = 'none'; give "
                             "heads, or leave trunk_layers unset")
        return None
    if outputs != "components":
        raise InputError(f"heads = {heads!r} needs outputs = 'components' (its heads predict "
                         f"the x, y and z outputs), not {outputs!r}")
    if trunk_layers is None:
        return max(1, len(hidden) - 2)
    if not 1 <= trunk_layers <= len(hidden):
        raise InputError(f"trunk_layers = {trunk_layers}: allowed 1-{len(hidden)} (the hidden "
                         f"layers shared by the heads; hidden = {tuple(hidden)})")
    return int(trunk_layers)


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters (stored in meta.json as ``train_config``)."""

    hidden: tuple[int, ...] = (128, 128, 128)
    n_members: int = 5
    activation: str = "silu"
    loss: str = "l1"                  # "l1": mean |ln(pred / true)| (its minimiser is the
    #                                   median, the statistic of the accuracy target);
    #                                   "mse": mean squared standardised ln;
    #                                   "l1-tail": l1 plus tail_weight x the mean of
    #                                   each output's largest tail_fraction of |ln|
    #                                   errors in a minibatch (aims at the p95 too)
    tail_fraction: float = 0.1        # "l1-tail" only: the share of a minibatch's rows
    tail_weight: float = 1.0          # in each output's tail term, and its weight
    lr: float = 3e-3                  # Adam, cosine-decayed to lr * lr_final_factor
    lr_final_factor: float = 1e-2
    weight_decay: float = 0.0
    batch_size: int = 128
    max_epochs: int = 2000
    patience: int = 200               # epochs without validation improvement, per member
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    seed: int = 0                     # the split's, and the initialisation's unless
    #                                   ``init_seed`` is given
    init_seed: int | None = None      # initial weights and batch order (None: ``seed``);
    #                                   another value trains other members on the same
    #                                   split, which ``surrogate pool`` can then pool
    threads: int | None = 1           # torch.set_num_threads while training (None: as is);
    #                                   1 is fastest for these small matrices on a shared CPU
    spread_quantile: float = 0.99     # threshold = factor x this quantile of the validation
    spread_factor: float = 2.0        # scenarios' largest ensemble spread
    interval_level: float = 0.95      # the calibrated interval (split conformal, validation)
    max_seconds: float | None = None  # wall-time cap (a safety net: a run stopped by it is
    #                                   not reproducible; history records "stopped_by")
    features: str = "physics"         # input features (surrogate.domain.features):
    #                                   "physics", or "modal": the same and the modal
    #                                   phase features (they paid on 91,677 training rows;
    #                                   on 2,795 they only over-fitted; docs/surrogate.md);
    #                                   "modal-kinks": those of each shape's own kinks
    column_weights: tuple[float, ...] | None = None  # per output, multiply its |ln error|
    #                                   in the loss (normalised to mean 1); None: all 1.
    #                                   See surrogate.train.validation_column_weights
    #                                   (one per output of ``outputs``)
    outputs: str = "all"              # NETWORK_OUTPUTS: "components" leaves the 46 "max"
    #                                   outputs out of the network and the loss (the
    #                                   prediction reads "max" as the largest component
    #                                   either way)
    heads: str = "none"               # NETWORK_HEADS: "component" shares the first
    #                                   ``trunk_layers`` hidden layers and gives x, y and
    #                                   z the rest of their own (needs outputs="components")
    trunk_layers: int | None = None   # shared hidden layers with heads (None: all but the
    #                                   last two, at least one)
    shape: str | None = None          # train on the scenarios of this hump shape only
    #                                   (surrogate.domain.SHAPES; a member of an ensemble
    #                                   per shape, surrogate.experts); None: all shapes
    init_from: str | None = None      # a checkpoint directory whose weights and output
    #                                   scaling start the training (fine-tuning a model
    #                                   of another soil on this set: surrogate retrain
    #                                   --base); its architecture, feature set, domain
    #                                   and shape must be this configuration's. None:
    #                                   fresh weights

    def __post_init__(self) -> None:
        from surrogate.domain import SHAPES  # domain imports this module

        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.shape is not None and self.shape not in SHAPES:
            raise InputError(f"shape = {self.shape!r} is not known; allowed values: "
                             f"{', '.join(SHAPES)}, or None (all shapes)")
        if self.loss not in LOSSES:
            raise InputError(f"loss = {self.loss!r} is not known; allowed values: "
                             f"{', '.join(LOSSES)}")
        if self.features not in FEATURE_SETS:
            raise InputError(f"features = {self.features!r} is not known; allowed values: "
                             f"{', '.join(FEATURE_SETS)}")
        if self.outputs not in NETWORK_OUTPUTS:
            raise InputError(f"outputs = {self.outputs!r} is not known; allowed values: "
                             f"{', '.join(NETWORK_OUTPUTS)}")
        check_heads(self.heads, self.outputs, self.trunk_layers, self.hidden)
        check_range("tail_fraction", self.tail_fraction, 0.0, 1.0, "(-)", lo_open=True)
        check_range("tail_weight", self.tail_weight, 0.0, 1e3, "(-)")
        check_range("val_fraction", self.val_fraction, 0.0, 0.5, "(-)", lo_open=True)
        check_range("test_fraction", self.test_fraction, 0.0, 0.5, "(-)")
        check_range("batch_size", self.batch_size, 1, 1e6, "rows")
        check_range("max_epochs", self.max_epochs, 1, 1e7, "epochs")
        check_range("interval_level", self.interval_level, 0.0, 1.0, "(-)", lo_open=True,
                    hi_open=True)
        if self.column_weights is not None:
            w = tuple(float(v) for v in self.column_weights)
            bad = [(i, v) for i, v in enumerate(w) if not (math.isfinite(v) and v > 0)]
            if not w:
                raise InputError("column_weights is empty: give one weight per output, or "
                                 "None for equal weights")
            if bad:
                i, v = bad[0]
                raise InputError(f"column_weights[{i}] = {v} is not allowed: every weight "
                                 "must be a finite number > 0 (-)")
            mean = sum(w) / len(w)
            object.__setattr__(self, "column_weights", tuple(v / mean for v in w))

    def to_json(self) -> dict:
        """The hyperparameters as stored in meta.json (``column_weights`` only when set,
        ``features`` only when not "physics", ``outputs`` only when not "all", ``heads``,
        ``trunk_layers``, ``init_seed``, ``shape`` and ``init_from`` only when set,
        ``tail_fraction`` and ``tail_weight`` only with the "l1-tail" loss, so that older
        records compare equal)."""
        out = asdict(self) | {"hidden": list(self.hidden)}
        if self.features == "physics":
            del out["features"]
        if self.outputs == "all":
            del out["outputs"]
        if self.heads == "none":
            del out["heads"]
        if self.trunk_layers is None:
            del out["trunk_layers"]
        if self.init_seed is None:
            del out["init_seed"]
        if self.shape is None:
            del out["shape"]
        if self.init_from is None:
            del out["init_from"]
        if self.loss != "l1-tail":
            del out["tail_fraction"], out["tail_weight"]
        if self.column_weights is None:
            del out["column_weights"]
        else:
            out["column_weights"] = list(self.column_weights)
        return out

    @property
    def model_config(self):
        """The :class:`surrogate.model.ModelConfig` of these hyperparameters."""
        from surrogate.model import ModelConfig

        return ModelConfig(hidden=self.hidden, n_members=self.n_members,
                           activation=self.activation, features=self.features,
                           outputs=self.outputs, heads=self.heads,
                           trunk_layers=self.trunk_layers)


# Fine-tuning a model of another soil on a new site's set (surrogate retrain --base): on
# the example site's 4,000 scenarios, 300 epochs at 1e-3 gave the same test errors as 600
# at 1e-3 and 300 at 3e-4 (docs/surrogate.md, "Session 30")
FINETUNE_EPOCHS = 300
FINETUNE_LR = 1e-3
FINETUNE_BATCH_SIZE = 64


# what a recorded train_config fixes of its network: architecture, features, outputs,
# heads, loss and shape (a fine-tuning keeps them; the schedule and the split are its own)
RECIPE_KEYS = ("hidden", "n_members", "activation", "loss", "tail_fraction", "tail_weight",
               "features", "outputs", "heads", "trunk_layers", "shape")


def recipe_of(train_config: dict) -> dict:
    """The :data:`RECIPE_KEYS` a meta.json ``train_config`` records (TrainConfig keywords)."""
    return {k: train_config[k] for k in RECIPE_KEYS if k in train_config}


def finetune_config(base_train_config: dict, init_from: str, *,
                    epochs: int = FINETUNE_EPOCHS, lr: float = FINETUNE_LR,
                    batch_size: int = FINETUNE_BATCH_SIZE, threads: int | None = 1,
                    seed: int = 0) -> TrainConfig:
    """The :class:`TrainConfig` that continues the checkpoint ``init_from``, whose
    meta.json ``train_config`` is ``base_train_config``, on another training set: its
    architecture, features, outputs, heads, loss and shape; the cosine schedule over
    ``epochs`` from ``lr``, early stopping only by keeping each member's best validation
    epoch (patience = epochs); the split of ``seed`` (the new set's split, as a training
    from scratch would have it); the default spread and interval settings."""
    check_range("epochs", epochs, 1, 1e7, "epochs")
    check_range("lr", lr, 0, 1, "(-)", lo_open=True)
    return TrainConfig(**recipe_of(base_train_config), max_epochs=int(epochs),
                       patience=int(epochs), lr=float(lr),
                       batch_size=int(batch_size), threads=threads, seed=int(seed),
                       init_from=str(init_from))
