"""Training hyperparameters (no torch import: the CLI reads the defaults cheaply)."""

from __future__ import annotations

from dataclasses import dataclass

from highfi.errors import InputError, check_range

LOSSES = ("l1", "mse")


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters (stored in meta.json as ``train_config``)."""

    hidden: tuple[int, ...] = (128, 128, 128)
    n_members: int = 5
    activation: str = "silu"
    loss: str = "l1"                  # "l1": mean |ln(pred / true)| (its minimiser is the
    #                                   median, the statistic of the accuracy target);
    #                                   "mse": mean squared standardised ln
    lr: float = 3e-3                  # Adam, cosine-decayed to lr * lr_final_factor
    lr_final_factor: float = 1e-2
    weight_decay: float = 0.0
    batch_size: int = 128
    max_epochs: int = 2000
    patience: int = 200               # epochs without validation improvement, per member
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    seed: int = 0
    threads: int | None = 1           # torch.set_num_threads while training (None: as is);
    #                                   1 is fastest for these small matrices on a shared CPU
    spread_quantile: float = 0.99     # threshold = factor x this quantile of the validation
    spread_factor: float = 2.0        # scenarios' largest ensemble spread
    interval_level: float = 0.95      # the calibrated interval (split conformal, validation)
    max_seconds: float | None = None  # wall-time cap (a safety net: a run stopped by it is
    #                                   not reproducible; history records "stopped_by")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.loss not in LOSSES:
            raise InputError(f"loss = {self.loss!r} is not known; allowed values: "
                             f"{', '.join(LOSSES)}")
        check_range("val_fraction", self.val_fraction, 0.0, 0.5, "(-)", lo_open=True)
        check_range("test_fraction", self.test_fraction, 0.0, 0.5, "(-)")
        check_range("batch_size", self.batch_size, 1, 1e6, "rows")
        check_range("max_epochs", self.max_epochs, 1, 1e7, "epochs")
        check_range("interval_level", self.interval_level, 0.0, 1.0, "(-)", lo_open=True,
                    hi_open=True)

    @property
    def model_config(self):
        """The :class:`surrogate.model.ModelConfig` of these hyperparameters."""
        from surrogate.model import ModelConfig

        return ModelConfig(hidden=self.hidden, n_members=self.n_members,
                           activation=self.activation)
