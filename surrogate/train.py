"""Training the ensemble: split by scenario, early stopping on validation only.

The split is a function of the scenario index and the seed alone (a hash, not a
permutation of the rows), so a scenario keeps its split when a set grows or is resumed,
and the test scenarios never reach the optimiser or the stopping rule. Training is
seeded (``torch.manual_seed``, deterministic algorithms) and reproducible for a given
number of threads.

All members train at once (batched weights); each sees its own shuffle of the training
rows, and keeps its own best-on-validation weights (per-member early stopping). The loss
works on the log indicators, so it weighs relative errors equally over 3 decades of
amplitude. The default, ``loss="l1"``, is the mean absolute ln error: its minimiser is the
conditional median, the statistic of the accuracy target (``benchmarks/surrogate_loss.py``:
3.67 % test median against 4.82 % for the squared error, one member, the same split).
``loss="mse"`` is the mean squared error of the standardised logs, the earlier default
(a checkpoint's meta.json ``train_config.loss`` says which; absent means mse). Early
stopping uses the same loss on the validation rows.

``column_weights`` multiply each output's |ln error| in the loss. The target is met or
missed in the worst cells, so :func:`validation_column_weights` weighs each output by an
earlier model's median error on the validation rows (``surrogate train
--column-weights-from MODEL_DIR``): in docs/surrogate.md, Diagnosis item 10, that took 6-8 %
off the worst median and the worst p95 of one member at the same overall median, and 5 %
off the worst median (nothing off the worst p95) of the five-member ensemble.

Training resumes. With ``state_file`` (``surrogate train`` and ``surrogate retrain`` use
:func:`training_state_path` of the output directory) the whole state of the loop at the end
of an epoch (weights, Adam's moments, the schedule, the shuffling generator, each member's
best weights and epoch, the history) is written there atomically at most every
``state_every_s`` seconds and when the run is interrupted (Ctrl-C, SIGTERM, an error).
Run again with the same configuration and rows, training goes on from that epoch and ends
with the weights of an uninterrupted run, bit for bit for the same number of threads
(``test_interrupted_training_resumes_to_the_same_weights``). A state of another
configuration or other rows is refused, not silently continued.
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from highfi.errors import InputError, check_range
from surrogate import domain
from surrogate.config import LOSSES, TrainConfig
from surrogate.dataset import arrays, dataset_hash, load_dataset, write_json
from surrogate.metrics import conformal_factor, error_summary, interval_summary, relative_error
from surrogate.model import META_FILE, Ensemble, save_checkpoint, versions
from surrogate.predict import SurrogateModel, load_model


def split_of(scenario_index: np.ndarray, seed: int, val_fraction: float,
             test_fraction: float) -> np.ndarray:
    """Split label per scenario: 0 train, 1 validation, 2 test, from a hash of
    (index, seed) (splitmix64), independent of the other rows."""
    with np.errstate(over="ignore"):  # modular uint64 arithmetic is the point
        z = (np.asarray(scenario_index, dtype=np.uint64)
             + np.uint64(0x9E3779B97F4A7C15) * np.uint64(int(seed) + 1))
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    u = (z >> np.uint64(11)).astype(np.float64) / float(1 << 53)
    return np.where(u < test_fraction, 2, np.where(u < test_fraction + val_fraction, 1, 0))


OUTSIDE = -1   # split label of a row of another hump shape than a one-shape model's


def split_labels(df, split: dict) -> np.ndarray:
    """Split label per row of a training table (0 train, 1 validation, 2 test) for the
    ``split`` a checkpoint stores in its metadata (``meta["split"]``). A model of one hump
    shape (``split["shape"]``, ``TrainConfig.shape``) labels the rows of the other shapes
    :data:`OUTSIDE`; its own rows keep the labels they have in the full split."""
    lab = split_of(df["scenario_index"].to_numpy(), split["seed"], split["val_fraction"],
                   split["test_fraction"])
    if split.get("shape") is not None:
        lab[df["shape"].astype(str).to_numpy() != split["shape"]] = OUTSIDE
    return lab


def split_params(config: TrainConfig) -> dict:
    """The split of ``config`` as a checkpoint stores it (``meta["split"]``, less counts;
    ``shape`` only for a model of one hump shape)."""
    out = {"seed": config.seed, "val_fraction": config.val_fraction,
           "test_fraction": config.test_fraction}
    if config.shape is not None:
        out["shape"] = config.shape
    return out


def split_frame(df, config: TrainConfig) -> dict[str, np.ndarray]:
    """Row positions of the train / val / test scenarios of a training table."""
    lab = split_labels(df, split_params(config))
    return {name: np.flatnonzero(lab == k) for k, name in enumerate(("train", "val", "test"))}


def _log_bounds(bounds, n_features: int) -> tuple[np.ndarray, np.ndarray]:
    """Feature scaling of the model: the log bounds of the domain for the ln inputs; the
    one-hot columns and the physics and modal features (already about [-1, 1]) as they
    are."""
    lo = np.zeros(n_features)
    hi = np.ones(n_features)
    lo[domain.N_BASE_FEATURES:], hi[domain.N_BASE_FEATURES:] = -1.0, 1.0
    for j, name in enumerate(domain.CONTINUOUS):
        lo[len(domain.SHAPES) + j], hi[len(domain.SHAPES) + j] = np.log(bounds[name])
    return lo, hi


def fit(x_train: np.ndarray, y_train: np.ndarray, x_val: np.ndarray, y_val: np.ndarray,
        config: TrainConfig, bounds=domain.BOUNDS,
        progress: Callable[[int, float], None] | None = None, *,
        state_file: str | Path | None = None, state_every_s: float = 60.0,
        on_resume: Callable[[int], None] | None = None) -> tuple[Ensemble, dict]:
    """Train an ensemble on raw features ``x`` (n, n_features(config.features)) and ln
    outputs ``y`` (n, 184); the network learns the columns of ``config.outputs``
    (``domain.NETWORK_OUTPUTS``: all 184, or the 138 x, y and z ones).

    Early stopping looks at ``(x_val, y_val)`` only. Returns (model in eval mode, history).

    ``state_file``: where the loop's state is kept (module docstring); an existing one of
    the same configuration and rows is resumed from, one of another is refused. The caller
    deletes it once the model is saved. ``on_resume(epoch)`` is called when a state has
    been accepted, with the last epoch it finished (not for a refused one).
    """
    if len(x_train) < 2 or len(x_val) < 1:
        raise InputError(f"training needs >= 2 training and >= 1 validation scenarios; got "
                         f"{len(x_train)} and {len(x_val)}")
    for name, y in (("y_train", y_train), ("y_val", y_val)):
        if np.ndim(y) != 2 or np.shape(y)[1] != domain.N_OUTPUTS:
            raise InputError(f"{name} has shape {np.shape(y)}; expected (n, "
                             f"{domain.N_OUTPUTS}): the ln outputs of domain.OUTPUT_COLUMNS")
    cols = domain.NETWORK_OUTPUTS[config.outputs]
    y_train, y_val = np.asarray(y_train)[:, cols], np.asarray(y_val)[:, cols]
    old_threads = torch.get_num_threads()
    old_det = torch.are_deterministic_algorithms_enabled()
    if config.threads:
        torch.set_num_threads(int(config.threads))
    torch.use_deterministic_algorithms(True)
    try:
        return _fit(x_train, y_train, x_val, y_val, config, bounds, progress,
                    None if state_file is None else Path(state_file), state_every_s,
                    on_resume)
    finally:
        torch.set_num_threads(old_threads)
        torch.use_deterministic_algorithms(old_det)


def _loss_function(name: str, y_std: torch.Tensor,
                   weights: torch.Tensor | None = None, *, tail_fraction: float = 0.1,
                   tail_weight: float = 1.0) -> Callable:
    """Per-member loss (members,) of standardised predictions and targets
    (members, n, n_outputs): "l1" the mean |ln(pred / true)| (the standardised difference
    times the output's standard deviation), "mse" the mean squared standardised difference,
    "l1-tail" the l1 plus ``tail_weight`` times, for each output, the mean of the largest
    ``tail_fraction`` of the n rows' |ln(pred / true)| (at least one row), averaged over
    the outputs (n: a minibatch in training; for early stopping, all the validation rows);
    each output's term times its weight when ``weights`` (n_outputs,) are given."""
    if name not in LOSSES:
        raise InputError(f"loss = {name!r} is not known; allowed values: {', '.join(LOSSES)}")
    if name in ("l1", "l1-tail"):
        scale = y_std if weights is None else y_std * weights
        if name == "l1":
            return lambda pred, target: ((pred - target) * scale).abs().mean(dim=(1, 2))

        def l1_tail(pred, target):
            err = ((pred - target) * scale).abs()
            # (less a hair: 0.07 x 100 is 7.000000000000001 in floating point)
            k = max(1, math.ceil(tail_fraction * err.shape[1] - 1e-9))
            tail = err.topk(k, dim=1, sorted=False).values.mean(dim=(1, 2))
            return err.mean(dim=(1, 2)) + tail_weight * tail
        return l1_tail
    if weights is None:
        return lambda pred, target: ((pred - target) ** 2).mean(dim=(1, 2))
    return lambda pred, target: ((pred - target) ** 2 * weights).mean(dim=(1, 2))


def validation_column_weights(model: SurrogateModel, df, config: TrainConfig
                              ) -> tuple[tuple[float, ...], dict]:
    """Weights per output for ``config.column_weights``: ``model``'s median relative error
    on the validation scenarios of ``df`` (the split of ``config``), divided by its mean.

    The test scenarios are not looked at. ``model`` must have been made with the same split
    (seed and fractions), or its validation scenarios would include rows it trained on.
    Returns (weights, a record of where they came from for meta.json)."""
    split = model.meta.get("split", {})
    want = split_params(config)
    got = {k: split.get(k) for k in want}
    if got != want:
        raise InputError(f"column weights: the model was trained with the split {got}, this "
                         f"training uses {want}; weights must come from a model of the same "
                         "split (--train-seed)")
    va = split_frame(df, config)["val"]
    if len(va) < 1:
        raise InputError("column weights: the training set has no validation scenario")
    shape_idx, cont, y = arrays(df)
    pred = model.predict_arrays(shape_idx[va], cont[va]).value_m_s
    med = np.median(relative_error(y[va], pred), axis=0)
    if not np.all(np.isfinite(med) & (med > 0)):
        raise InputError("column weights: the model's validation errors are not all finite "
                         "and > 0 (a model of another training set?)")
    weights = tuple(float(v) for v in med / med.mean())
    source = {"statistic": "median relative error per output on the validation scenarios, "
                           "divided by its mean",
              "model_dataset_hash": model.meta.get("dataset", {}).get("hash"),
              "model_created_utc": model.meta.get("created_utc"),
              "n_validation": int(len(va)),
              "validation_median_min_max": [float(med.min()), float(med.max())]}
    return weights, source


STATE_FORMAT = "hump-vibration-training-state"
STATE_FORMAT_VERSION = 1
# what may differ between the runs of one resumed training (the rest must be equal)
_RESUMABLE_CHANGES = ("threads", "max_seconds")


def training_state_path(out: str | Path) -> Path:
    """The training state of the checkpoint directory ``out``: a hidden sibling file
    (``out`` itself is replaced whole when the checkpoint is written)."""
    out = Path(out)
    return out.parent / f".{out.name}.training-state.pt"


def state_epoch(state_file: str | Path) -> int | None:
    """The last finished epoch stored in a training state (None: no state there)."""
    path = Path(state_file)
    if not path.is_file():
        return None
    return int(_read_state(path)["epoch"])


def _state_key(x_train, y_train, x_val, y_val, config: TrainConfig) -> dict:
    """What a stored state must match to be resumed: the configuration (less what may
    change between runs) and a digest of the training and validation rows."""
    digest = hashlib.sha256()
    for a in (x_train, y_train, x_val, y_val):
        a = np.ascontiguousarray(a, dtype=np.float64)
        digest.update(str(a.shape).encode())
        digest.update(a.tobytes())
    cfg = {k: v for k, v in config.to_json().items() if k not in _RESUMABLE_CHANGES}
    if config.init_from is not None:   # the start's weights, not only its path
        cfg["init_from"] = init_record(config)
    return {"config": cfg, "rows_sha256": digest.hexdigest(), "torch": str(torch.__version__)}


def _read_state(path: Path) -> dict:
    """Load a training state without executing anything (``weights_only=True``)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same message
        first = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().split("\n")[0].split(". ")[0]
        raise InputError(f"training state {str(path)!r} cannot be read ({type(exc).__name__}: "
                         f"{first}); delete it (or pass --restart) to train from the start"
                         ) from None
    if not (isinstance(state, dict) and state.get("format") == STATE_FORMAT
            and state.get("format_version") == STATE_FORMAT_VERSION):
        raise InputError(f"training state {str(path)!r} is not a training state of format "
                         f"{STATE_FORMAT} version {STATE_FORMAT_VERSION}; delete it (or pass "
                         "--restart) to train from the start")
    return state


class TrainingStateMismatch(InputError):
    """A stored training state belongs to other settings or other rows (``reasons``)."""

    def __init__(self, path: Path, reasons: list[str]) -> None:
        self.path, self.reasons = path, reasons
        super().__init__(f"training state {str(path)!r} belongs to another training ("
                         + "; ".join(reasons) + "); delete it (or pass --restart) to train "
                         "from the start, or give the settings it was made with")


def _check_state_key(path: Path, state: dict, key: dict) -> None:
    got = state["key"]
    if got == key:
        return
    why = []
    for k in sorted(set(got["config"]) | set(key["config"])):
        if got["config"].get(k) != key["config"].get(k):
            why.append(f"{k} {got['config'].get(k)!r} there, {key['config'].get(k)!r} now")
    if got["rows_sha256"] != key["rows_sha256"]:
        why.append("other training or validation rows")
    if got["torch"] != key["torch"]:
        why.append(f"torch {got['torch']} there, {key['torch']} now")
    raise TrainingStateMismatch(path, why)


def _write_state(path: Path, state: dict) -> None:
    """torch.save to a temporary sibling, then rename: the file is old or new, never half
    (and, unlike a ``mkstemp`` file, readable as the umask allows)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@dataclass
class _Loop:
    """The training loop's bookkeeping besides the torch objects (what a state restores)."""
    best: np.ndarray                  # (members,) best validation loss so far
    best_epoch: np.ndarray            # (members,) the epoch it was reached at
    best_params: list                 # each parameter's best weights, member by member
    history: dict = field(default_factory=lambda: {"train_loss": [], "val_loss": []})
    epoch: int = 0                    # the last finished epoch
    stopped_by: str | None = None
    seconds_before: float = 0.0       # training time of the earlier runs of a resumed training
    segments: list = field(default_factory=list)   # [first epoch, threads] of each run


def _snapshot(key: dict, loop: _Loop, model, opt, sched, gen, seconds: float) -> dict:
    """The loop's state at the end of epoch ``loop.epoch`` (copies, so training may go on)."""
    return {"format": STATE_FORMAT, "format_version": STATE_FORMAT_VERSION, "key": key,
            "epoch": loop.epoch, "stopped_by": loop.stopped_by, "seconds": seconds,
            "segments": [list(x) for x in loop.segments],
            "model": copy.deepcopy(model.state_dict()),
            "optimizer": copy.deepcopy(opt.state_dict()),
            "scheduler": copy.deepcopy(sched.state_dict()),
            "generator": gen.get_state(),
            "best": torch.as_tensor(loop.best.copy()),
            "best_epoch": torch.as_tensor(loop.best_epoch.copy()),
            "best_params": [t.clone() for t in loop.best_params],
            "history": {k: list(v) for k, v in loop.history.items()}}


def _restore(state: dict, model, opt, sched, gen, config: TrainConfig) -> _Loop:
    """Load a checked state into the torch objects; return its bookkeeping."""
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    gen.set_state(state["generator"])
    loop = _Loop(best=state["best"].numpy().astype(np.float64),
                 best_epoch=state["best_epoch"].numpy().astype(int),
                 best_params=[t.clone() for t in state["best_params"]],
                 history={k: list(v) for k, v in state["history"].items()},
                 epoch=int(state["epoch"]), stopped_by=state["stopped_by"],
                 seconds_before=float(state["seconds"]), segments=list(state["segments"]))
    if loop.stopped_by == "max_seconds" and (config.max_seconds is None
                                             or loop.seconds_before < config.max_seconds):
        loop.stopped_by = None   # stopped by a wall-time cap that is now raised: go on
    return loop


def _train_epoch(model, opt, sched, loss_of, xt, yt, gen, m: int, bs: int) -> float:
    """One pass over the training rows, each member its own shuffle; the mean loss."""
    model.train()
    n = len(xt)
    steps = math.ceil(n / bs)
    perm = torch.stack([torch.randperm(n, generator=gen) for _ in range(m)])  # (m, n)
    total = 0.0
    for s in range(steps):
        idx = perm[:, s * bs:(s + 1) * bs]          # (m, b): each member its own rows
        loss = loss_of(model(xt[idx]), yt[idx]).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        total += float(loss.detach()) / m
    model.eval()
    return total / steps


def _keep_best(loop: _Loop, model, vl: np.ndarray) -> None:
    """Each member whose validation loss ``vl`` is its best so far keeps these weights."""
    better = vl < loop.best
    if better.any():
        with torch.no_grad():
            for bp, p in zip(loop.best_params, model.parameters(), strict=True):
                bp[better] = p[better]
        loop.best[better] = vl[better]
        loop.best_epoch[better] = loop.epoch


def initial_model(config: TrainConfig, bounds) -> Ensemble:
    """The checkpoint ``config.init_from`` as the start of a training, or
    :class:`InputError` if it is not one that this configuration can continue: its
    architecture (members, layers, features, outputs, heads), its domain ``bounds`` and
    its hump shape must be this configuration's."""
    from surrogate.model import load_checkpoint

    model, meta = load_checkpoint(config.init_from)
    want = config.model_config
    diff = [k for k in ("hidden", "n_members", "activation", "features", "outputs", "heads",
                        "trunk_layers") if getattr(model.config, k) != getattr(want, k)]
    if diff:
        raise InputError(
            f"init_from = {config.init_from!r}: its architecture differs from the training's "
            "in " + ", ".join(f"{k} ({getattr(model.config, k)!r} against "
                              f"{getattr(want, k)!r})" for k in diff))
    if domain.bounds_from_json(meta["bounds"]) != dict(bounds):
        raise InputError(f"init_from = {config.init_from!r} was trained on another domain "
                         f"({meta['bounds']}) than the training set's "
                         f"({domain.bounds_to_json(bounds)})")
    shape = (meta.get("train_config") or {}).get("shape")
    if shape != config.shape:
        raise InputError(f"init_from = {config.init_from!r} was trained on the "
                         f"{shape or 'all'} hump shape(s); this training is for "
                         f"{config.shape or 'all shapes'}")
    model.train()
    return model


def init_record(config: TrainConfig) -> dict | None:
    """What meta.json records of the checkpoint a fine-tuning started from (None without
    one): its path, weights' SHA-256, soil and training set."""
    if config.init_from is None:
        return None
    from surrogate.model import read_meta

    meta = read_meta(config.init_from)
    return {"path": str(config.init_from), "weights_sha256": meta["weights"]["sha256"],
            "soil": meta.get("soil"), "dataset_hash": (meta.get("dataset") or {}).get("hash")}


def _fit(x_train, y_train, x_val, y_val, config, bounds, progress, state_file=None,
         state_every_s=60.0, on_resume=None):
    init_seed = config.seed if config.init_seed is None else config.init_seed
    torch.manual_seed(init_seed)
    gen = torch.Generator().manual_seed(init_seed)
    if config.init_from is None:
        model = Ensemble(config.model_config)
        y_mean = y_train.mean(axis=0)
        y_std = np.maximum(y_train.std(axis=0), 1e-6)
    else:   # fine-tuning: the start's weights and its output scaling, which they assume
        model = initial_model(config, bounds)
        y_mean = model.y_mean.double().numpy()
        y_std = model.y_std.double().numpy()
    if x_train.shape[1] != model.config.n_features:
        raise InputError(f"the training rows have {x_train.shape[1]} features; features = "
                         f"{config.features!r} has {model.config.n_features}")
    model.set_scalers(*_log_bounds(bounds, model.config.n_features), y_mean, y_std)
    xt = torch.as_tensor(x_train, dtype=torch.float32)
    yt = torch.as_tensor((y_train - y_mean) / y_std, dtype=torch.float32)
    xv = torch.as_tensor(x_val, dtype=torch.float32)
    yv = torch.as_tensor((y_val - y_mean) / y_std, dtype=torch.float32)
    m = config.n_members
    bs = min(config.batch_size, len(xt))
    if config.column_weights is not None and len(config.column_weights) != y_train.shape[1]:
        raise InputError(f"column_weights has {len(config.column_weights)} entries; the "
                         f"network has {y_train.shape[1]} outputs (outputs = "
                         f"{config.outputs!r})")
    loss_of = _loss_function(
        config.loss, torch.as_tensor(y_std, dtype=torch.float32),
        None if config.column_weights is None
        else torch.as_tensor(config.column_weights, dtype=torch.float32),
        tail_fraction=config.tail_fraction, tail_weight=config.tail_weight)
    # fused: one kernel for all parameters instead of a loop over them (the same update,
    # repeatable; 5 x 128 in this loop: 0.87-0.91 of the time per step on two threads,
    # 0.90-1.09 on one; benchmarks/bench_training.py)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay,
                           fused=True)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=config.max_epochs * math.ceil(len(xt) / bs),
        eta_min=config.lr * config.lr_final_factor)
    loop = _Loop(best=np.full(m, np.inf), best_epoch=np.zeros(m, dtype=int),
                 best_params=[p.detach().clone() for p in model.parameters()])
    key = _state_key(x_train, y_train, x_val, y_val, config) if state_file else None
    if state_file is not None and state_file.is_file():
        state = _read_state(state_file)
        _check_state_key(state_file, state, key)
        loop = _restore(state, model, opt, sched, gen, config)
        if on_resume is not None:
            on_resume(loop.epoch)
    loop.segments.append([loop.epoch + 1, torch.get_num_threads()])
    t0 = time.perf_counter()

    def seconds() -> float:
        return loop.seconds_before + time.perf_counter() - t0

    def snapshot() -> dict:
        return _snapshot(key, loop, model, opt, sched, gen, seconds())

    last = snapshot() if state_file is not None else None
    written = time.perf_counter()
    try:
        while loop.stopped_by is None and loop.epoch < config.max_epochs:
            loop.epoch += 1
            train_loss = _train_epoch(model, opt, sched, loss_of, xt, yt, gen, m, bs)
            with torch.no_grad():
                vl = loss_of(model(xv), yv).numpy()
            _keep_best(loop, model, vl)
            loop.history["train_loss"].append(train_loss)
            loop.history["val_loss"].append(float(vl.mean()))
            if np.all(loop.epoch - loop.best_epoch >= config.patience):
                loop.stopped_by = "patience"
            elif config.max_seconds is not None and seconds() > config.max_seconds:
                loop.stopped_by = "max_seconds"
            elif loop.epoch == config.max_epochs:
                loop.stopped_by = "max_epochs"
            if state_file is not None:
                last = snapshot()
                if loop.stopped_by is not None or time.perf_counter() - written >= state_every_s:
                    _write_state(state_file, last)
                    written = time.perf_counter()
            if progress is not None:
                progress(loop.epoch, float(vl.mean()))
    except BaseException:  # Ctrl-C, SIGTERM or a failure: keep the last finished epoch
        if last is not None and last["epoch"] > 0:
            _write_state(state_file, last)
        raise
    with torch.no_grad():
        for bp, p in zip(loop.best_params, model.parameters(), strict=True):
            p.copy_(bp)
    model.eval()
    history = loop.history | {
        "epochs": loop.epoch, "stopped_by": loop.stopped_by or "max_epochs",
        "best_epoch": loop.best_epoch.tolist(), "best_val_loss": loop.best.tolist(),
        "seconds": seconds()}
    if len(loop.segments) > 1:   # a resumed training: when each run began, on how many threads
        history["runs"] = [{"from_epoch": int(a), "threads": int(b)} for a, b in loop.segments]
    return model, history


def train(df, config: TrainConfig | None = None, *, progress=None,
          state_file: str | Path | None = None, state_every_s: float = 60.0,
          on_resume: Callable[[int], None] | None = None) -> tuple[SurrogateModel, dict]:
    """Train on a training table (:func:`surrogate.dataset.load_dataset`); return the model
    and its metadata (test metrics included, computed once after training).

    ``state_file``, ``state_every_s``, ``on_resume``: keep (and resume from) the training
    loop's state there (:func:`fit`)."""
    config = config or TrainConfig()
    manifest = df.attrs.get("manifest", {})
    bounds = domain.bounds_from_json(manifest["design"]["bounds"]) if manifest else \
        domain.BOUNDS
    shape_idx, cont, y = arrays(df)
    if len(df) < 10:
        raise InputError(f"dataset has {len(df)} finished scenarios; at least 10 are needed")
    x = domain.features(shape_idx, cont, feature_set=config.features)
    logy = np.log(y)
    parts = split_frame(df, config)
    tr, va, te = parts["train"], parts["val"], parts["test"]
    ens, history = fit(x[tr], logy[tr], x[va], logy[va], config, bounds, progress,
                       state_file=state_file, state_every_s=state_every_s,
                       on_resume=on_resume)
    meta = {
        "soil": manifest.get("soil", "ducarne2017"),
        "vehicle": manifest.get("vehicle", domain.DEFAULT_VEHICLE),
        "bounds": domain.bounds_to_json(bounds),
        "inputs": {"features": ["onehot:" + s for s in domain.SHAPES]
                   + ["ln:" + c for c in domain.CONTINUOUS]
                   + ["physics:" + c for c in domain.PHYSICS_FEATURE_NAMES], "units": "SI"},
        "outputs": {"columns": list(domain.OUTPUT_COLUMNS), "transform": "ln(m/s)"},
        "dataset": {"hash": dataset_hash(df), "n_scenarios": int(len(df)),
                    "design": manifest.get("design"), "green_hash": manifest.get("green_hash"),
                    "code_version": manifest.get("code_version"),
                    "runner": manifest.get("runner")},
        "split": split_params(config) | {
            "method": "splitmix64(index, seed)",
            "n_train": int(len(tr)), "n_val": int(len(va)), "n_test": int(len(te))},
        "train_config": config.to_json(),
        **({"init_from": init_record(config)} if config.init_from is not None else {}),
        "history": {k: v for k, v in history.items() if k not in ("train_loss", "val_loss")},
        "versions": versions(),
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    meta = held_out_meta(ens, meta, shape_idx, cont, y, va, te,
                         spread_factor=config.spread_factor,
                         spread_quantile=config.spread_quantile, level=config.interval_level)
    return SurrogateModel(ens, meta), meta


def held_out_meta(ens: Ensemble, meta: dict, shape_idx, cont, y, va, te, *,
                  spread_factor: float, spread_quantile: float, level: float,
                  correction=None) -> dict:
    """What a checkpoint's metadata says about its held-out scenarios, computed with the
    prediction path (``SurrogateModel.predict_arrays``, with the residual ``correction``
    if given: :mod:`surrogate.correct`) on the validation rows ``va`` and the test rows
    ``te``: the spread threshold of ``in_domain`` (``spread_factor`` x the
    ``spread_quantile`` of the validation scenarios' largest spread), the calibrated
    interval (validation) and the test metrics. Returns a copy of ``meta`` with them, and
    without an accuracy gate (``surrogate gate`` sets one again on the new figures)."""
    from surrogate.predict import INTERVAL_SCALES

    meta = copy.deepcopy(meta)
    # an accuracy gate (surrogate gate) was set on the predictions these figures replace
    meta.pop("gate", None)
    # the interval's scale: with a correction, the spread and the neighbours' dispersion
    scale = INTERVAL_SCALES[0] if correction is None else INTERVAL_SCALES[1]
    # the threshold only sets in_domain; values and spreads do not depend on it
    val = SurrogateModel(ens, meta | {"spread_threshold": math.inf, "interval": {"scale": scale}},
                         correction=correction).predict_arrays(shape_idx[va], cont[va])
    meta["spread_threshold"] = float(spread_factor * np.quantile(val.spread.max(axis=1),
                                                                 spread_quantile))
    meta["interval"] = interval_from_prediction(val, y[va], level, scale)
    if len(te):
        pred = SurrogateModel(ens, meta, correction=correction).predict_arrays(
            shape_idx[te], cont[te])
        summary = error_summary(y[te], pred.value_m_s)
        meta["metrics"] = {"test": {k: summary[k] for k in ("n_scenarios", "worst_median",
                                                             "worst_p95", "overall_median")}
                           | {"per_output": {"median": summary["median"],
                                             "p95": summary["p95"]}}
                           | {"interval": interval_summary(y[te], pred.value_m_s,
                                                           pred.half_width_ln)}}
    else:
        meta["metrics"] = {"test": None}
    return meta


def interval_calibration(model: SurrogateModel, shape_idx, cont, y, level: float) -> dict:
    """The calibrated interval of a model (``meta["interval"]``): per output, the
    split-conformal factor (:func:`surrogate.metrics.conformal_factor`) on the model's
    interval scale (its ``interval_scale``: the ensemble spread, or that and the
    correction's neighbour dispersion) at the given scenarios, which must be ones the
    network never trained on (the validation split). value x exp(+-factor x scale) then
    holds the full solver's value with probability ``level`` for a scenario drawn like
    them."""
    return interval_from_prediction(model.predict_arrays(shape_idx, cont), y, level,
                                    model.interval_scale)


def interval_from_prediction(pred, y, level: float, scale: str = "spread") -> dict:
    """:func:`interval_calibration` from the model's prediction ``pred``
    (``SurrogateModel.predict_arrays``, whose ``scale`` is the interval scale named
    ``scale``: ``surrogate.predict.INTERVAL_SCALES``) of the scenarios whose full-solver
    values are ``y`` (n, 184, m/s)."""
    err = np.abs(np.log(pred.value_m_s / y))
    what = pred.spread if pred.scale is None else pred.scale
    factor = conformal_factor(err, what, level)
    doc = {"level": float(level), "calibrated_on": "validation", "n_scenarios": int(len(y)),
           "scale": scale, "factor": [float(f) for f in factor]}
    if not np.all(np.isfinite(factor)):
        doc["factor"] = None   # no interval rather than an infinite one
        doc["note"] = (f"{len(y)} validation scenarios are too few for a {100 * level:g} % "
                       f"interval (at least {math.ceil(level / (1 - level))} are needed)")
    elif len(y) and not np.all(np.any(np.asarray(what) > 0, axis=0)):
        # a scale that is zero on every validation scenario (one member, no correction):
        # any factor times it is a zero-width interval, so none rather than a false one
        doc["factor"] = None
        doc["note"] = (f"the interval's scale ({scale}) is zero for some outputs on every "
                       "validation scenario (a single member without a correction has no "
                       "spread)")
    return doc


def calibrate_dir(model_dir: str | Path, data: str | Path, level: float = 0.95, *,
                  echo=print) -> dict:
    """``surrogate calibrate``: recompute, with the weights unchanged and the prediction
    path of this code, what the checkpoint's metadata says about its held-out scenarios
    (:func:`held_out_meta`): the spread threshold and the calibrated interval from the
    validation split of its training set, the test metrics (the interval's coverage
    among them) from its test split; rewrite ``meta.json`` in place (atomically).
    Returns the new meta."""
    from surrogate.predict import load_model

    check_range("level", level, 0.0, 1.0, "(-)", lo_open=True, hi_open=True)
    model = load_model(model_dir)
    if getattr(model, "experts", None):
        raise InputError(f"model = {str(model_dir)!r} is an ensemble per hump shape: calibrate "
                         "each shape's checkpoint (surrogate calibrate), then run surrogate "
                         "experts again")
    df = load_dataset(data)
    meta = copy.deepcopy(model.meta)
    if meta["dataset"]["hash"] != dataset_hash(df):
        raise InputError(f"data = {str(data)!r} is not the training set of {str(model_dir)!r} "
                         "(dataset hash differs); calibrate on the set the model was trained on")
    lab = split_labels(df, meta["split"])
    va, te = np.flatnonzero(lab == 1), np.flatnonzero(lab == 2)
    shape_idx, cont, y = arrays(df)
    defaults = TrainConfig()
    tc = meta.get("train_config", {})
    old_threshold = meta.get("spread_threshold")
    meta = held_out_meta(model.ensemble, meta, shape_idx, cont, y, va, te,
                         spread_factor=tc.get("spread_factor", defaults.spread_factor),
                         spread_quantile=tc.get("spread_quantile", defaults.spread_quantile),
                         level=level, correction=model.correction)
    path = Path(model.path) / META_FILE
    write_json(path, meta)
    test = meta["metrics"]["test"]
    if echo is not None and old_threshold != meta["spread_threshold"]:
        echo(f"{path}: spread threshold {old_threshold} -> {meta['spread_threshold']}")
    if echo is not None and test:
        echo(f"{path}: test split ({test['n_scenarios']} scenarios): worst median "
             f"{100 * test['worst_median']:.2f} %, worst p95 {100 * test['worst_p95']:.2f} %, "
             f"overall median {100 * test['overall_median']:.2f} %")
    if echo is not None and meta["interval"]["factor"] is None:
        echo(f"{path}: {meta['interval']['note']}; no calibrated interval stored")
    elif echo is not None:
        f = np.asarray(meta["interval"]["factor"])
        cov = (meta.get("metrics", {}).get("test") or {}).get("interval")
        echo(f"{path}: {100 * level:g} % interval = value x exp(+-factor x ensemble spread), "
             f"factor {f.min():.2f}-{f.max():.2f} (median {np.median(f):.2f}) from "
             f"{len(va)} validation scenarios"
             + (f"; test-split coverage {100 * cov['coverage']:.1f} % overall, "
                f"{100 * cov['worst_coverage']:.1f} % in the worst column" if cov else ""))
    return meta


def epoch_bar(max_epochs: int) -> Callable[[int, float], None]:
    """A tqdm bar over the epochs as the ``progress(epoch, val_loss)`` callback of
    :func:`train` (call its ``close()`` when done). The bar is drawn at the first finished
    epoch, so that an error before training (a bad path) is not printed under it; a resumed
    training's bar starts at its first epoch."""
    from tqdm.auto import tqdm

    bars = []

    def update(epoch: int, val_loss: float) -> None:
        if not bars:
            bars.append(tqdm(total=max_epochs, initial=epoch - 1, unit="epoch",
                             desc="training"))
        bars[0].update(epoch - bars[0].n)
        bars[0].set_postfix(val_loss=f"{val_loss:.2e}", refresh=False)

    def close() -> None:
        if bars:
            bars[0].close()

    update.close = close
    return update


def train_dir(data: str | Path, out: str | Path, config: TrainConfig | None = None, *,
              progress=None, weights_format: str = "auto",
              column_weights_from: str | Path | None = None, restart: bool = False,
              on_resume: Callable[[int], None] | None = None) -> Path:
    """``surrogate train``: load the set in ``data``, train, write the checkpoint to ``out``.

    The training resumes from :func:`training_state_path` of ``out`` when a state of the
    same configuration and rows is there (``restart``: delete it and start from epoch 1);
    the state is deleted once the checkpoint is written. ``on_resume(epoch)``: called when
    a state is accepted (:func:`fit`).

    ``column_weights_from``: a model directory (or registered soil id) whose validation
    errors give the loss's weights per output (:func:`validation_column_weights`)."""
    config = config or TrainConfig()
    state_file = training_state_path(out)
    if restart:
        state_file.unlink(missing_ok=True)
    df = load_dataset(data)
    source = None
    if column_weights_from is not None:
        weighing = load_model(column_weights_from)
        weighing.correction = None   # the network's own errors: what the loss weighs
        weights, source = validation_column_weights(weighing, df, config)
        source["model"] = str(column_weights_from)
        cols = domain.NETWORK_OUTPUTS[config.outputs]   # those the network learns
        config = replace(config, column_weights=tuple(np.asarray(weights)[cols]))
    model, meta = train(df, config, progress=progress, state_file=state_file,
                        on_resume=on_resume)
    meta = copy.deepcopy(meta)
    meta["dataset"]["path"] = str(Path(data))
    if source is not None:
        meta["column_weights_source"] = source
    saved = save_checkpoint(model.ensemble, out, meta, weights_format=weights_format)
    state_file.unlink(missing_ok=True)
    return saved
