"""The network's residuals, corrected from the nearest training scenarios (``surrogate
correct``).

On its own training rows the registered ensemble is as wrong as on unseen ones (worst p95
11.2 % against 11.4 %, docs/surrogate.md "Session 23"): what it misses is structure finer
than an MLP of these inputs represents (the wheel's lift-off, the hump about as long as
the wheelbase), not noise, since the full solver's outputs are smooth to 0.1 %
(Diagnosis item 7). Such structure is local, and the training set samples it densely
(about 50,000 scenarios per hump shape in four continuous inputs). So the residual of the
ensemble's mean at a scenario, ln(full solver) - ln(network), is estimated from the
residuals of its nearest training scenarios of the same hump shape and added to the
network's ln prediction; the "max" component is then the largest corrected one, as in
the full solver.

- Distance: the continuous inputs on log axes scaled to [0, 1] over the domain's bounds,
  each multiplied by a weight (:data:`DEFAULT_SCALES`: the residuals vary over a shorter
  distance in hump length and speed than in height and tyre factor; fitted on the
  validation split of the ducarne2017 set, ``benchmarks/surrogate_correction.py``).
- Estimate: the inverse-distance-weighted mean of the ``k`` nearest residuals (``k`` = 6
  by default; a local linear fit on 16-48 neighbours did no better).
- The table: the residuals of the 138 x, y and z outputs on the training split only, in
  int8 steps of :data:`MIN_STEP` (0.008 in ln: at most 0.4 % rounding per residual, about
  0.1 % in the mean of six; clipped at +-1.016), or of a larger step if more than
  :data:`CLIP_FRACTION` of them would be clipped (a weaker network's residuals), with the
  scaled inputs in float16; stored as differences from one distance to the next (modulo
  256, lossless), which compress better: about 9.5 MB for the 149,075 training scenarios
  of ducarne2017, ``residuals.npz`` in the checkpoint directory, read with
  ``allow_pickle=False``, its SHA-256 in meta.json. On the validation split, steps of
  0.004 / 0.008 / 0.012 give medians of 0.958 / 0.962 / 0.967 % and worst p95 of
  9.56 / 9.58 / 9.59 % at 11.2 / 8.3 / 7.2 MB of residuals (exploratory, not in a script).
  Compressing the residuals further loses the gain: their 32 leading principal components
  hold 90 % of their energy, and give a median of 1.15 % instead of 1.01 % (x, y and z
  outputs, validation split; exploratory, not in a script).
- The ensemble's spread (``in_domain``, the calibrated interval) stays the network's; the
  interval's factors are calibrated again on the corrected validation errors, and the test
  metrics are the corrected prediction's (:func:`surrogate.train.held_out_meta`).

Validation and test rows never enter the table, so the held-out figures stay honest. A
scenario of the training set itself gets (nearly) its own residual back: the corrected
model nearly reproduces the rows it was built from, as a nearest-neighbour model does.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from highfi.errors import InputError, check_range
from surrogate import domain

RESIDUALS_FILE = "residuals.npz"
DEFAULT_K = 6
DEFAULT_SCALES = (0.35, 1.4, 1.4, 0.7)   # height, length, speed, tyre factor (domain.CONTINUOUS)
MIN_STEP = 0.008                         # ln residual per int8 step, at least
CLIP_FRACTION = 1e-4                     # at most this fraction of residuals clipped
EPS = 1e-6                               # added to the distances of the inverse weights
BLOCK_ROWS = 2048                        # rows whose neighbours' residuals are gathered at once
N_COMP = len(domain.COMPONENT_J)
assert len(DEFAULT_SCALES) == len(domain.CONTINUOUS)
# "max" = the largest of x, y, z: 184 = indicator x (x, y, z, max) x distance
_LAYOUT = np.arange(domain.N_OUTPUTS).reshape(len(domain.INDICATORS),
                                              len(domain.OUT_COMPONENTS), -1)
assert np.array_equal(_LAYOUT[:, :-1].ravel(), domain.COMPONENT_J)
assert np.array_equal(_LAYOUT[:, -1].ravel(), domain.MAX_J)


@dataclass(frozen=True)
class CorrectionConfig:
    """How residuals are looked up: ``k`` nearest training scenarios of the same shape,
    ``scales`` the weights of the scaled log inputs in the distance, ``step`` the ln
    quantum of the stored residuals (None: chosen from them, :func:`residual_table`)."""

    k: int = DEFAULT_K
    scales: tuple[float, ...] = DEFAULT_SCALES
    step: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.k, bool) or not isinstance(self.k, int | np.integer):
            raise InputError(f"k = {self.k!r} is not an integer; allowed range [1, 64]")
        check_range("k", self.k, 1, 64, "(scenarios)")
        scales = tuple(float(s) for s in self.scales)
        if len(scales) != len(domain.CONTINUOUS):
            raise InputError(f"scales = {self.scales!r}: give {len(domain.CONTINUOUS)} weights "
                             f"({', '.join(domain.CONTINUOUS)})")
        for name, s in zip(domain.CONTINUOUS, scales, strict=True):
            check_range(f"scales[{name}]", s, 0.0, 100.0, "(-)", lo_open=True)
        object.__setattr__(self, "scales", scales)
        if self.step is not None:
            check_range("step", self.step, 0.0, 0.1, "(ln)", lo_open=True)

    def to_json(self) -> dict:
        return {"k": int(self.k), "scales": list(self.scales),
                "step": None if self.step is None else float(self.step)}


def scaled_inputs(cont: np.ndarray, bounds: dict, scales) -> np.ndarray:
    """The continuous SI inputs (n, 4) on log axes, 0-1 over ``bounds`` (domain bounds as
    :func:`surrogate.domain.bounds_from_json` gives them), times ``scales``."""
    lo = np.log([bounds[k][0] for k in domain.CONTINUOUS])
    hi = np.log([bounds[k][1] for k in domain.CONTINUOUS])
    return (np.log(np.asarray(cont, dtype=np.float64)) - lo) / (hi - lo) * np.asarray(scales)


@dataclass(frozen=True)
class ResidualTable:
    """Residuals of a model's ln prediction at its training scenarios: ``u`` (n, 4) scaled
    inputs (float16, already times the config's scales), ``shape_idx`` (n,) int8, ``q``
    (n, 138) int8 residuals of the x, y and z outputs in units of ``config.step`` (set);
    ``n_clipped`` residuals were beyond +-127 steps when it was built."""

    u: np.ndarray
    shape_idx: np.ndarray
    q: np.ndarray
    config: CorrectionConfig
    n_clipped: int = 0

    def __post_init__(self) -> None:
        if self.config.step is None:
            raise InputError("residual table: its config must give the step")
        n = len(self.q)
        if (self.u.shape != (n, len(domain.CONTINUOUS)) or self.shape_idx.shape != (n,)
                or self.q.shape != (n, N_COMP)):
            raise InputError(f"residual table: u {self.u.shape}, shape_idx "
                             f"{self.shape_idx.shape}, q {self.q.shape} must be (n, "
                             f"{len(domain.CONTINUOUS)}), (n,), (n, {N_COMP})")
        if self.u.dtype != np.float16 or self.shape_idx.dtype != np.int8 or self.q.dtype != np.int8:
            raise InputError("residual table: u must be float16, shape_idx and q int8")
        if n and not (0 <= self.shape_idx.min() and self.shape_idx.max() < len(domain.SHAPES)):
            raise InputError(f"residual table: shape_idx outside 0..{len(domain.SHAPES) - 1}")
        if not np.all(np.isfinite(self.u)):
            raise InputError("residual table: u holds values that are not finite")

    def residuals(self) -> np.ndarray:
        """The stored residuals in ln, (n, 138) float32."""
        return self.q.astype(np.float32) * np.float32(self.config.step)


def residual_table(log_pred: np.ndarray, log_true: np.ndarray, shape_idx: np.ndarray,
                   cont: np.ndarray, bounds: dict,
                   config: CorrectionConfig | None = None) -> ResidualTable:
    """The table of residuals ``log_true - log_pred`` ((n, 184) or (n, 138) ln values of
    the training scenarios: the full solver's and the uncorrected model's), quantized to
    ``config.step`` (clipped at +-127 steps). Without a step in ``config``: the smallest
    step of at least :data:`MIN_STEP` that clips at most :data:`CLIP_FRACTION` of them."""
    config = config or CorrectionConfig()
    log_pred, log_true = np.asarray(log_pred), np.asarray(log_true)
    if log_pred.shape != log_true.shape or log_pred.ndim != 2:
        raise InputError(f"log_pred {log_pred.shape} and log_true {log_true.shape} must be the "
                         "same (n, outputs)")
    if log_pred.shape[1] == domain.N_OUTPUTS:
        log_pred, log_true = log_pred[:, domain.COMPONENT_J], log_true[:, domain.COMPONENT_J]
    if log_pred.shape[1] != N_COMP:
        raise InputError(f"log_pred has {log_pred.shape[1]} outputs; expected "
                         f"{domain.N_OUTPUTS} or {N_COMP}")
    res = np.asarray(log_true, dtype=np.float64) - log_pred
    if not np.all(np.isfinite(res)):
        raise InputError("residuals are not finite (a zero or negative indicator?)")
    if config.step is None:
        top = float(np.quantile(np.abs(res), 1 - CLIP_FRACTION)) if res.size else 0.0
        config = replace(config, step=max(MIN_STEP, top / 127))
    steps = np.rint(res / config.step)
    n_clipped = int(np.sum(np.abs(steps) > 127))
    q = np.clip(steps, -127, 127).astype(np.int8)
    u = scaled_inputs(cont, bounds, config.scales).astype(np.float16)
    return ResidualTable(u, np.asarray(shape_idx).astype(np.int8), q, config, n_clipped)


class Correction:
    """The residual estimate of a table at new scenarios: per hump shape a k-d tree of the
    training scenarios; :meth:`__call__` gives the ln corrections (n, 138) of the x, y and
    z outputs (inverse-distance-weighted mean of the ``k`` nearest residuals)."""

    def __init__(self, table: ResidualTable, bounds: dict) -> None:
        self.table = table
        self.config = table.config
        self.bounds = bounds
        # per shape: the tree of the scaled inputs and the residuals, kept in int8 steps
        self._trees: list[tuple[cKDTree, np.ndarray] | None] = []
        for s in range(len(domain.SHAPES)):
            rows = np.flatnonzero(table.shape_idx == s)
            if len(rows) < self.config.k:
                self._trees.append(None)   # too few rows of this shape: no correction
                continue
            self._trees.append((cKDTree(table.u[rows].astype(np.float64)), table.q[rows]))

    def __call__(self, shape_idx: np.ndarray, cont: np.ndarray, *,
                 dispersion: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """ln corrections (n, 138) at (shape index (n,), continuous SI inputs (n, 4)); an
        input outside the bounds is looked up at the nearest point of the box (such a
        scenario is not ``in_domain`` anyway). With ``dispersion``, also the weighted
        standard deviation (n, 138, ln) of those k residuals about their weighted mean:
        where the neighbours disagree, the estimate is less sure (:func:`interval_scale`)."""
        shape_idx = np.asarray(shape_idx)
        lo, hi = np.array([self.bounds[name] for name in domain.CONTINUOUS]).T
        u = scaled_inputs(np.clip(cont, lo, hi), self.bounds, self.config.scales)
        out = np.zeros((len(u), N_COMP), dtype=np.float32)
        disp = np.zeros((len(u), N_COMP), dtype=np.float32) if dispersion else None
        k, step = self.config.k, np.float32(self.config.step)
        for s, tree in enumerate(self._trees):
            if tree is None:
                continue
            q = np.flatnonzero(shape_idx == s)
            if not len(q):
                continue
            kd, steps = tree
            d, i = kd.query(u[q], k=k)
            d, i = d.reshape(len(q), k), i.reshape(len(q), k)
            w = 1.0 / (d + EPS)
            w /= w.sum(axis=1, keepdims=True)
            w = w.astype(np.float32)[:, None, :]
            for a in range(0, len(q), BLOCK_ROWS):   # (rows, 1, k) @ (rows, k, 138)
                b = slice(a, a + BLOCK_ROWS)
                near = steps[i[b]].astype(np.float32)             # in steps, |.| <= 127
                mean = np.matmul(w[b], near)[:, 0]
                out[q[b]] = mean * step
                if disp is not None:   # E[r^2] - E[r]^2, exact enough in steps of float32
                    np.square(near, out=near)
                    var = np.matmul(w[b], near)[:, 0] - np.square(mean)
                    disp[q[b]] = np.sqrt(np.maximum(var, 0.0)) * step
        return out if disp is None else (out, disp)


def interval_scale(spread: np.ndarray, dispersion: np.ndarray) -> np.ndarray:
    """The scale of a corrected prediction's calibrated interval (n, 184, ln): the members'
    ``spread`` (n, 184) and the neighbours' ``dispersion`` (n, 138, :meth:`Correction.__call__`)
    added in quadrature; a "max" column takes the largest dispersion of its components.
    On the ducarne2017 test split (three members with heads) it holds 95 % like the spread
    alone with a mean ln half-width 43 % smaller (``benchmarks/surrogate_interval.py``;
    docs/surrogate.md, "Session 25")."""
    n_i, n_c, n_d = _LAYOUT.shape
    d = np.empty_like(spread)
    block = d.reshape(len(d), n_i, n_c, n_d)
    block[:, :, :-1] = dispersion.reshape(len(d), n_i, n_c - 1, n_d)
    np.amax(block[:, :, :-1], axis=2, out=block[:, :, -1])
    return np.hypot(spread, d, out=d)


def add(mean: np.ndarray, estimate: np.ndarray) -> None:
    """Add the ln corrections ``estimate`` (n, 138) to the ln ensemble mean ``mean`` (n,
    184, float32) in place: the x, y and z columns get their estimated residuals, and each
    "max" column becomes the largest corrected component (as the full solver defines it)."""
    n_i, n_c, n_d = _LAYOUT.shape
    block = mean.reshape(len(mean), n_i, n_c, n_d)   # views: half the time of fancy indexing
    if not np.shares_memory(block, mean):            # written through the view
        raise ValueError("mean must be a C-contiguous (n, 184) array")
    block[:, :, :-1] += estimate.reshape(len(mean), n_i, n_c - 1, n_d)
    np.amax(block[:, :, :-1], axis=2, out=block[:, :, -1])


# ------------------------------------------------------------------------------ files

_BLOCKS = (len(domain.INDICATORS) * (len(domain.OUT_COMPONENTS) - 1), len(domain.DISTANCES))


def _delta(q: np.ndarray) -> np.ndarray:
    """int8 residual steps (n, 138) -> their differences along the distances within each
    indicator and component (int8, wrapping modulo 256, so :func:`_undelta` is exact)."""
    b = q.reshape(len(q), *_BLOCKS)
    d = b.copy()
    d[:, :, 1:] = b[:, :, 1:] - b[:, :, :-1]     # int8 arithmetic wraps
    return d.reshape(q.shape)


def _undelta(d: np.ndarray) -> np.ndarray:
    return np.cumsum(d.reshape(len(d), *_BLOCKS), axis=2, dtype=np.int8).reshape(d.shape)


def save_table(table: ResidualTable, path: str | Path) -> str:
    """Write ``table`` to ``path`` (npz, compressed; the residuals as differences along
    the distances); returns its SHA-256."""
    path = Path(path)
    with path.open("wb") as f:
        np.savez_compressed(f, u=np.ascontiguousarray(table.u),
                            shape_idx=np.ascontiguousarray(table.shape_idx),
                            dq=np.ascontiguousarray(_delta(table.q)))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_table(path: str | Path, config: CorrectionConfig, sha256: str) -> ResidualTable:
    """The table at ``path``, or :class:`InputError` if its SHA-256 is not ``sha256`` or
    it is not such a table. Read with ``allow_pickle=False``: nothing in it is executed."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path.name} is missing")
    blob = path.read_bytes()
    digest = hashlib.sha256(blob).hexdigest()
    if digest != sha256:
        raise InputError(f"{path.name} has SHA-256 {digest[:12]}..., meta.json records "
                         f"{sha256[:12]}... (truncated or replaced file)")
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            if sorted(z.files) != ["dq", "shape_idx", "u"]:
                raise InputError(f"{path.name} holds {sorted(z.files)}; expected dq, "
                                 "shape_idx, u")
            arrays = {k: z[k] for k in ("u", "shape_idx", "dq")}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path.name} is not a residual table ({exc})") from None
    dq = arrays["dq"]
    if dq.dtype != np.int8 or dq.ndim != 2 or dq.shape[1] != N_COMP:
        raise InputError(f"{path.name}: dq is {dq.dtype} {dq.shape}; expected int8 (n, {N_COMP})")
    return ResidualTable(arrays["u"], arrays["shape_idx"], _undelta(dq), config)


def config_from_meta(doc: dict) -> CorrectionConfig:
    """The :class:`CorrectionConfig` of a checkpoint's ``meta["correction"]``."""
    try:
        return CorrectionConfig(k=doc["k"], scales=tuple(doc["scales"]), step=doc["step"])
    except (KeyError, TypeError) as exc:
        raise InputError(f"meta.json: bad correction entry ({exc})") from None


# ------------------------------------------------------------------- the command

def _summary(doc: dict) -> dict:
    return {k: float(doc[k]) for k in ("overall_median", "worst_median", "worst_p95")}


def correct_dir(model_dir: str | Path, data: str | Path, out: str | Path | None = None,
                config: CorrectionConfig | None = None, *, remove: bool = False,
                echo=print) -> dict:
    """``surrogate correct``: build the residual table of the checkpoint ``model_dir``'s
    network on the training split of its training set ``data``, recompute the held-out
    metadata with the corrected prediction (:func:`surrogate.train.held_out_meta`), and
    write the checkpoint with ``residuals.npz`` and ``meta["correction"]`` to ``out``
    (default: in place), atomically. ``remove``: write it without a correction instead.
    The ``evaluation/`` directory, made for the previous prediction, is not carried over
    (run ``surrogate evaluate`` again). Returns the new meta."""
    import copy
    import shutil
    from datetime import UTC, datetime

    from surrogate.dataset import arrays, dataset_hash, load_dataset, write_json
    from surrogate.metrics import error_summary
    from surrogate.model import META_FILE, load_checkpoint, staged_dir, versions
    from surrogate.predict import SurrogateModel
    from surrogate.train import TrainConfig, held_out_meta, split_labels

    config = config or CorrectionConfig()
    src = Path(model_dir)
    dst = Path(out) if out is not None else src
    ens, meta = load_checkpoint(src)     # the network alone: an old table is not read
    df = load_dataset(data)
    if meta["dataset"]["hash"] != dataset_hash(df):
        raise InputError(f"data = {str(data)!r} is not the training set of {str(src)!r} "
                         "(dataset hash differs); give the set the model was trained on")
    meta = copy.deepcopy(meta)
    old = meta.pop("correction", None)
    # the network's own test figures: those of the metadata, or, for a checkpoint that is
    # corrected already, those its correction recorded
    before = (old or {}).get("test_before") if old else (meta.get("metrics") or {}).get("test")
    lab = split_labels(df, meta["split"])
    tr, va, te = (np.flatnonzero(lab == k) for k in range(3))
    shape_idx, cont, y = arrays(df)
    bounds = domain.bounds_from_json(meta["bounds"])
    correction, table = None, None
    if not remove:
        if not len(tr):
            raise InputError(f"data = {str(data)!r} has no training rows for the split of "
                             f"{str(src)!r}")
        base = SurrogateModel(ens, meta)
        log_pred = np.log(base.predict_arrays(shape_idx[tr], cont[tr]).value_m_s)
        table = residual_table(log_pred, np.log(y[tr]), shape_idx[tr], cont[tr], bounds,
                               config)
        correction = Correction(table, bounds)
        # does it help on rows it was not built from? (validation: the test split stays
        # for the figures)
        val_net = base.predict_arrays(shape_idx[va], cont[va]).value_m_s
        val_cor = SurrogateModel(ens, meta, correction=correction).predict_arrays(
            shape_idx[va], cont[va]).value_m_s
        validation = {name: _summary(error_summary(y[va], v))
                      for name, v in (("network", val_net), ("corrected", val_cor))}
    tc = TrainConfig().to_json() | meta.get("train_config", {})
    level = (meta.get("interval") or {}).get("level", tc["interval_level"])
    meta = held_out_meta(ens, meta, shape_idx, cont, y, va, te,
                         spread_factor=tc["spread_factor"],
                         spread_quantile=tc["spread_quantile"], level=level,
                         correction=correction)
    with staged_dir(dst) as tmp:
        for p in src.iterdir():   # the weights (and whatever else) as they are
            if p.name not in (META_FILE, RESIDUALS_FILE, "evaluation") and p.is_file():
                shutil.copy2(p, tmp / p.name)
        if table is not None:
            sha = save_table(table, tmp / RESIDUALS_FILE)
            meta["correction"] = table.config.to_json() | {
                "file": RESIDUALS_FILE, "sha256": sha, "n_rows": int(len(tr)),
                "rows": "train split", "clipped_residuals": table.n_clipped,
                "validation": validation,
                "test_before": _summary(before) if before else None,
                "made_by": "surrogate correct", "versions": versions(),
                "created_utc": datetime.now(UTC).isoformat(timespec="seconds")}
        write_json(tmp / META_FILE, meta)
    test = meta["metrics"]["test"]
    if echo is not None:
        what = ("without a correction" if remove else
                f"corrected from {len(tr)} training scenarios (k = {config.k})")
        echo(f"{dst}: {what}; run `surrogate evaluate` for its figures and plots")
        if table is not None:
            net, cor = validation["network"], validation["corrected"]
            echo(f"{dst}: validation split: overall median {100 * net['overall_median']:.2f}"
                 f" -> {100 * cor['overall_median']:.2f} %, worst median "
                 f"{100 * net['worst_median']:.2f} -> {100 * cor['worst_median']:.2f} %, "
                 f"worst p95 {100 * net['worst_p95']:.2f} -> {100 * cor['worst_p95']:.2f} %")
            if cor["overall_median"] >= net["overall_median"] or (
                    cor["worst_median"] > net["worst_median"]):
                echo(f"{dst}: warning: the correction does not help on the validation split "
                     "(too few training scenarios near each other?); `surrogate correct "
                     "--remove` takes it off")
            if table.n_clipped:
                echo(f"{dst}: {table.n_clipped} residuals clipped at "
                     f"+-{127 * table.config.step:.3f} (ln)")
        if test:
            echo(f"{dst}: test split ({test['n_scenarios']} scenarios): worst median "
                 f"{100 * test['worst_median']:.2f} %, worst p95 "
                 f"{100 * test['worst_p95']:.2f} %, overall median "
                 f"{100 * test['overall_median']:.2f} %"
                 + (f" (before: {100 * before['worst_median']:.2f} / "
                    f"{100 * before['worst_p95']:.2f} / {100 * before['overall_median']:.2f} %)"
                    if before else ""))
    return meta
