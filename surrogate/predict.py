"""Instant prediction: ``load_model(soil id or path).predict(list of Scenario) -> list of Result``.

The ensemble's prediction is the geometric mean of its members (the mean of their log
indicators; each member's "max" component is the largest of its x, y and z, as in the
full solver: ``domain.complete_outputs``, whether the network predicts "max" columns of
its own, which are then not read, or only x, y and z); its spread, the standard
deviation of the members' ln values, is a relative uncertainty (0.02 = about 2 %). A
checkpoint with a residual correction (``surrogate correct``, :mod:`surrogate.correct`)
adds to that ln mean the network's residuals at the nearest training scenarios, and
each "max" is then the largest corrected component; the spread stays the members'.
``in_domain`` is True only when the continuous inputs are inside the training box, the
vehicle and tyre contact are the ones trained on, and the largest spread over all 184
outputs is below the threshold stored in the checkpoint (``spread_threshold``, set from
the validation split at training time). Outside it the caller should fall back to the full solver
(``highfi.run``).

The spread of five members is not itself a calibrated error bar (on the ducarne2017 test
split, +-2 spreads held the full solver's value in 73-77 % of cases). Checkpoints carry a
split-conformal factor per output (``meta["interval"]``, from the validation split):
value x exp(+-factor x scale) is the calibrated interval (95 % by default), given as
``Prediction.half_width_ln`` and in ``Result.uncertainty`` as ``ppv_rel_95`` /
``kbf_max_rel_95`` (its ln half-width for the "max" component per distance; the suffix is
the level in per cent). The scale (``meta["interval"]["scale"]``, :data:`INTERVAL_SCALES`)
is the spread, or for a corrected checkpoint calibrated since session 25 the spread and
the dispersion of the neighbours' residuals in quadrature (``correct.interval_scale``).

The hot path avoids pandas and builds one batch for one forward pass (torch.inference_mode).
"""

from __future__ import annotations

import contextlib
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from highfi.errors import InputError
from highfi.road import FLAT_TOP_PLATEAU_FRACTION
from highfi.scenario import Result, Scenario
from surrogate import correct, domain
from surrogate.gate import KEY as GATE_KEY
from surrogate.gate import SCORES as GATE_SCORES
from surrogate.gate import Gate
from surrogate.model import (
    EXPERTS_KEY,
    Ensemble,
    load_checkpoint,
    read_meta,
    refusal,
    resolve_model_path,
)

N_D = len(domain.DISTANCES)
CHUNK_ROWS = 512       # rows per forward pass in batched prediction
FEATURE_ROWS = 16_384  # rows whose input features are computed at once (numpy) before
#                        their forward passes (torch only, no numpy call in between)
NUMPY_ROWS = 4         # up to this many rows, the network's pass in numpy (FoldedEnsemble.
#                        forward_numpy: faster than torch for up to 4 rows, slower from 8)
#: What the calibrated interval's factors multiply (``meta["interval"]["scale"]``; a
#: checkpoint calibrated before session 25 has no key: "spread"): the members' spread, or
#: the spread and the correction's neighbour dispersion in quadrature (needs the correction)
INTERVAL_SCALES = ("spread", "spread and neighbours")
N_C = len(domain.OUT_COMPONENTS)
N_I = len(domain.INDICATORS)
# the layout _torch_mean_spread relies on: 184 = indicator x (x, y, z, max) x distance,
# and the network's 138 = indicator x (x, y, z) x distance
_LAYOUT = np.arange(domain.N_OUTPUTS).reshape(N_I, N_C, N_D)
assert np.array_equal(_LAYOUT[:, :N_C - 1].ravel(), domain.COMPONENT_J)
assert np.array_equal(_LAYOUT[:, N_C - 1].ravel(), domain.MAX_J)


@dataclass(frozen=True)
class Prediction:
    """Batched prediction as arrays. ``value_m_s`` (n, 184) geometric ensemble mean (m/s),
    ``spread`` (n, 184) std of ln over the members (-), ``in_box`` / ``in_domain`` (n,),
    ``half_width_ln`` (n, 184) ln half-width of the calibrated interval (None for a
    checkpoint without calibration), ``scale`` (n, 184) what the interval's factors
    multiply (:data:`INTERVAL_SCALES`; the spread itself unless the model's interval scale
    is "spread and neighbours")."""

    value_m_s: np.ndarray
    spread: np.ndarray
    in_box: np.ndarray
    in_domain: np.ndarray
    half_width_ln: np.ndarray | None = None
    scale: np.ndarray | None = None


@contextlib.contextmanager
def _torch_threads(n: int | None):
    """Run with ``n`` torch threads (None: as set), restoring the setting afterwards."""
    old = torch.get_num_threads()
    if n is None or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def interval_suffix(level: float | None) -> str:
    """"95" for a 95 % interval: the suffix of its ``Result.uncertainty`` keys."""
    return "" if level is None else f"{100 * level:g}".replace(".", "_")


def _mean_spread(logs: np.ndarray, mean: np.ndarray, spread: np.ndarray) -> None:
    """The members' mean and standard deviation of ``logs`` (members, n, 184), written
    to ``mean`` and ``spread`` (n, 184); ``logs`` is overwritten. Summed member by
    member in place (numpy: half the time of torch's mean for one scenario, and
    torch.std_mean over dim 0 is ~10x slower)."""
    inv_members = np.float32(1 / len(logs))
    np.add.reduce(logs, axis=0, out=mean)
    mean *= inv_members
    logs -= mean
    logs *= logs
    np.add.reduce(logs, axis=0, out=spread)
    spread *= inv_members
    np.sqrt(spread, out=spread)


def _torch_mean_spread(logs: torch.Tensor, mean: torch.Tensor, spread: torch.Tensor) -> None:
    """:func:`_mean_spread` of the folded network's output ``logs`` (members, k, 138), in
    torch: each member's "max" the largest of its x, y and z (as
    :func:`surrogate.domain.complete_outputs`), then the members' mean and standard
    deviation written to ``mean`` and ``spread`` (k, 184). Kept in torch so that a
    batch's forward passes run without numpy calls in between: on 20,000 scenarios,
    ``predict_arrays`` of 10 members went from 30,200 to 32,500 per s on the quiet 2-core
    machine and from 16,700 to 27,200 per s while another process kept a core busy
    (5 members: 59,100 to 59,900 and 29,500 to 42,100), against blocks of 1,024 rows
    whose features and "max" were computed in numpy in between."""
    m, k = logs.shape[:2]
    comps = logs.view(m, k, N_I, N_C - 1, N_D)
    full = torch.empty(m, k, N_I, N_C, N_D)
    full[:, :, :, :N_C - 1] = comps
    torch.amax(comps, dim=3, out=full[:, :, :, N_C - 1])
    full = full.view(m, k, domain.N_OUTPUTS)
    torch.mean(full, 0, out=mean)
    full -= mean
    full.mul_(full)
    torch.mean(full, 0, out=spread)
    spread.sqrt_()


def input_arrays(shape_idx, cont) -> tuple[np.ndarray, np.ndarray]:
    """The inputs of ``predict_arrays`` as arrays (shape index (n,) int64, continuous SI
    (n, 4) float), or :class:`InputError` for arrays of other sizes or an unknown shape
    index."""
    shape_idx = np.atleast_1d(np.asarray(shape_idx, dtype=np.int64))
    cont = np.atleast_2d(np.asarray(cont, dtype=float))
    n = len(cont)
    if shape_idx.shape != (n,) or cont.shape[1] != len(domain.CONTINUOUS):
        raise InputError(f"shape_idx {shape_idx.shape} and cont {cont.shape} must be "
                         f"(n,) and (n, {len(domain.CONTINUOUS)})")
    if n and not (0 <= shape_idx.min() and shape_idx.max() < len(domain.SHAPES)):
        raise InputError(f"shape_idx = {shape_idx.min()}..{shape_idx.max()}: allowed "
                         f"values 0..{len(domain.SHAPES) - 1} ({', '.join(domain.SHAPES)})")
    return shape_idx, cont


_EXECUTOR: ThreadPoolExecutor | None = None


def _background() -> ThreadPoolExecutor:
    """The one worker thread of the residual correction's lookups (created on first use)."""
    global _EXECUTOR
    if _EXECUTOR is None:
        _EXECUTOR = ThreadPoolExecutor(max_workers=1, thread_name_prefix="surrogate-correction")
    return _EXECUTOR


class SurrogateModel:
    """A loaded checkpoint: the ensemble, its metadata and the domain it is valid in.

    ``threads`` (default 1): torch threads used by a prediction. These matrices are small;
    on a shared CPU more threads mostly wait for each other (measured on the 2-core
    machine: 40 ms for one scenario with 2 threads, 0.5 ms with 1). A batch of 20,000
    took 2.3 s on 2 threads against 0.6-0.8 s on 1 (1.1-1.5 s with numpy's OpenBLAS held
    to one thread): torch's OpenMP threads spin while the features' numpy work runs between
    its calls, although the network's pass alone is twice as fast on 2. None keeps
    torch's setting. Up to :data:`NUMPY_ROWS` rows the network runs in numpy instead
    (no torch call at all: one scenario takes about 0.85 of the torch path's time,
    alternated in ``benchmarks/bench_surrogate.py``).
    """

    threads: int | None = 1
    background_correction: bool = True   # the correction's lookup beside the network's passes

    def __init__(self, ensemble: Ensemble, meta: dict, path: Path | None = None,
                 correction: correct.Correction | None = None) -> None:
        self.ensemble = ensemble.eval()
        # the residual correction from the nearest training scenarios (surrogate.correct),
        # added to the ensemble's ln mean; None: the network alone
        self.correction = correction
        # what predict_arrays evaluates: a copy of the weights taken now (a model is not
        # trained further once loaded; log_members reads the module itself)
        self._net = ensemble.folded()
        self.meta = meta
        self.path = path
        self.soil: str = meta["soil"]
        self.vehicle: str = meta.get("vehicle", domain.DEFAULT_VEHICLE)
        self.bounds = domain.bounds_from_json(meta["bounds"])
        self.spread_threshold = float(meta.get("spread_threshold", np.inf))
        # a model of one hump shape (TrainConfig.shape): the others are outside its domain
        self.shape: str | None = (meta.get("split") or {}).get("shape")
        if self.shape is not None and self.shape not in domain.SHAPES:
            raise InputError(f"meta.json: split shape = {self.shape!r}; allowed values: "
                             f"{', '.join(domain.SHAPES)}")
        interval = meta.get("interval") or {}
        self.interval_level: float | None = interval.get("level")
        self.interval_factor: np.ndarray | None = (
            np.asarray(interval["factor"], dtype=np.float32) if interval.get("factor") else None)
        if self.interval_factor is None:
            self.interval_level = None
        self.interval_scale: str = interval.get("scale", INTERVAL_SCALES[0])
        if self.interval_scale not in INTERVAL_SCALES:
            raise InputError(f"meta.json: interval scale = {self.interval_scale!r}; this code "
                             f"knows {' and '.join(map(repr, INTERVAL_SCALES))}")
        if self.interval_scale != INTERVAL_SCALES[0] and correction is None:
            # the network of a corrected checkpoint without its correction: its factors
            # belong to another scale, so no interval rather than a wrong one
            self.interval_scale, self.interval_factor, self.interval_level = (
                INTERVAL_SCALES[0], None, None)
        # the accuracy gate (surrogate gate, surrogate.gate): which predictions to answer
        self.gate: Gate | None = gate_of(meta, self.interval_factor is not None)
        # a set of a code version whose numbers changed since on steep humps only: those
        # are outside this model's domain (surrogate.dataset.STEEP_HUMPS_CHANGED)
        from surrogate.dataset import steep_limit

        self.made_by = (meta.get("dataset") or {}).get("code_version")
        self.steep_limit: float | None = steep_limit(self.made_by)

    def answered(self, pred: Prediction) -> np.ndarray:
        """(n,) True where the surrogate should answer: in its domain and, for a model
        with an accuracy gate (``surrogate gate``), within it; elsewhere the full solver
        should (:mod:`surrogate.gate`)."""
        if self.gate is None:
            return np.asarray(pred.in_domain)
        return self.gate.answered(pred)

    def network_alone(self) -> SurrogateModel:
        """The same ensemble without the residual correction (and so without an interval
        calibrated on the correction's dispersion): what the network itself predicts."""
        return SurrogateModel(self.ensemble, without_gate(self.meta), self.path)

    @property
    def features(self) -> str:
        """The input feature set the ensemble was trained on (domain.FEATURE_SETS)."""
        return self.ensemble.config.features

    def __repr__(self) -> str:
        return (f"SurrogateModel(soil={self.soil!r}, members={self.ensemble.config.n_members},"
                f" path={str(self.path) if self.path else None!r})")

    # -- arrays ------------------------------------------------------------------------
    def log_members(self, shape_idx: np.ndarray, cont: np.ndarray) -> np.ndarray:
        """ln of the indicators (m/s) of every member, (members, n, 184); each member's
        "max" columns are the largest of its x, y and z (domain.complete_outputs)."""
        x = torch.from_numpy(domain.features(shape_idx, cont, np.float32, self.features))
        with torch.inference_mode():
            return domain.complete_outputs(self.ensemble.log_outputs(x).numpy())

    def predict_arrays(self, shape_idx, cont, *, vehicle_ok=None) -> Prediction:
        """Prediction for (shape index (n,), continuous SI inputs (n, 4)) as arrays."""
        shape_idx, cont = input_arrays(shape_idx, cont)
        n = len(cont)
        mean = np.empty((n, domain.N_OUTPUTS), dtype=np.float32)
        spread = np.empty((n, domain.N_OUTPUTS), dtype=np.float32)
        # the residual correction's lookup (numpy and scipy, which release the GIL) runs
        # in a thread of its own while torch runs the network's passes
        estimate = None
        # the neighbours' dispersion, when the interval is scaled by it
        dispersion = self.interval_scale != INTERVAL_SCALES[0]
        if self.correction is not None and n > NUMPY_ROWS and self.background_correction:
            estimate = _background().submit(self.correction, shape_idx, cont,
                                            dispersion=dispersion)
        if n <= NUMPY_ROWS:
            x = domain.features(shape_idx, cont, np.float32, self.features)
            _mean_spread(domain.complete_outputs(self._net.forward_numpy(x)), mean, spread)
        else:
            mean_t, spread_t = torch.from_numpy(mean), torch.from_numpy(spread)
            for a in range(0, n, FEATURE_ROWS):
                rows = slice(a, a + FEATURE_ROWS)
                x = torch.from_numpy(domain.features(shape_idx[rows], cont[rows], np.float32,
                                                     self.features))
                # blocks of rows small enough for the activations to stay in cache
                end = a + len(x)
                with torch.inference_mode(), _torch_threads(self.threads):
                    for b in range(a, end, CHUNK_ROWS):
                        block = slice(b, min(b + CHUNK_ROWS, end))
                        _torch_mean_spread(self._net(x[b - a:block.stop - a]), mean_t[block],
                                           spread_t[block])
        scale = spread
        if self.correction is not None:
            if estimate is not None:
                estimate = estimate.result()
            elif n:
                estimate = self.correction(shape_idx, cont, dispersion=dispersion)
            if estimate is not None:
                if dispersion:
                    estimate, disp = estimate
                    scale = correct.interval_scale(spread, disp)
                correct.add(mean, estimate)
        value = np.exp(mean, dtype=np.float64)
        in_box = domain.in_box(cont, self.bounds)
        ok = in_box & (spread.max(axis=1) <= self.spread_threshold)
        if self.shape is not None:
            ok &= shape_idx == domain.SHAPES.index(self.shape)
        if vehicle_ok is not None:
            ok &= vehicle_ok
        if self.steep_limit is not None:
            ok &= domain.max_slopes(shape_idx, cont) <= self.steep_limit
        half = None if self.interval_factor is None else scale * self.interval_factor
        return Prediction(value, spread, in_box, ok, half, scale)

    # -- scenarios ---------------------------------------------------------------------
    def _check_soil(self, scenarios) -> None:
        for i, s in enumerate(scenarios):
            if s.soil != self.soil:
                raise InputError(f"scenarios[{i}]: soil = {s.soil!r}, but this surrogate was "
                                 f"trained for soil {self.soil!r}; load the model of that soil "
                                 "(load_model(soil id))")

    def predict(self, scenarios) -> list[Result]:
        """One Result per scenario (source "surrogate", ``in_domain``,
        ``uncertainty = {"ppv_rel": spread of ln PPV "max" per distance}``, plus
        ``"ppv_rel_95"`` and ``"kbf_max_rel_95"``, the ln half-widths of the calibrated
        interval, for a calibrated checkpoint), from one forward pass over the whole list."""
        return self.predict_with_arrays(scenarios)[0]

    def predict_with_arrays(self, scenarios) -> tuple[list[Result], Prediction | None]:
        """:meth:`predict`'s results and the :class:`Prediction` of the same forward pass
        (every output's spread and half-width; None for an empty list)."""
        if isinstance(scenarios, Scenario):
            raise InputError("predict takes a list of Scenario (wrap a single one: [scenario])")
        scenarios = list(scenarios)
        if not scenarios:
            return [], None
        shape_idx, cont = domain.scenario_inputs(scenarios)
        self._check_soil(scenarios)
        trained = np.array([s.vehicle == self.vehicle and s.contact == "radial"
                            and _seed_plateau(s.hump) for s in scenarios])
        pred = self.predict_arrays(shape_idx, cont, vehicle_ok=trained)
        n = len(scenarios)
        val = pred.value_m_s.reshape(n, 2, N_C, N_D)
        ppv_rel = pred.spread.reshape(n, 2, N_C, N_D)[:, 0, N_C - 1]
        half = (None if pred.half_width_ln is None
                else pred.half_width_ln.reshape(n, 2, N_C, N_D)[:, :, N_C - 1])
        pct = interval_suffix(self.interval_level)
        dist = domain.DISTANCES
        comps = domain.OUT_COMPONENTS
        # rows of (n, 23) blocks, cut once per block (per-scenario indexing costs more)
        ppv = [dict(zip(comps, row, strict=True))
               for row in zip(*(val[:, 0, j] for j in range(N_C)), strict=True)]
        kbf = [dict(zip(comps, row, strict=True))
               for row in zip(*(val[:, 1, j] for j in range(N_C)), strict=True)]
        if half is None:
            unc = [{"ppv_rel": r} for r in ppv_rel]
        else:
            unc = [{"ppv_rel": r, f"ppv_rel_{pct}": hp, f"kbf_max_rel_{pct}": hk}
                   for r, hp, hk in zip(ppv_rel, half[:, 0], half[:, 1], strict=True)]
        in_domain = pred.in_domain.tolist()
        # positional: Result(scenario, distances_m, ppv_m_s, kbf_max_m_s, source, in_domain,
        # uncertainty), half the cost of keywords per object
        out = [Result(s, dist, p, k, "surrogate", ok, u)
               for s, p, k, ok, u in zip(scenarios, ppv, kbf, in_domain, unc, strict=True)]
        return out, pred

    def domain_report(self, scenario: Scenario) -> list[str]:
        """Why ``scenario`` is outside the domain of validity ([] if it is inside)."""
        shape_idx, cont = domain.scenario_inputs([scenario])
        why = domain.describe_outside(cont[0], self.bounds)
        if self.shape is not None and scenario.hump.shape != self.shape:
            why.append(f"shape = {scenario.hump.shape!r}; this model is of {self.shape!r} "
                       "humps only")
        if scenario.vehicle != self.vehicle:
            why.append(f"vehicle = {scenario.vehicle!r}; trained for {self.vehicle!r}")
        if scenario.contact != "radial":
            why.append(f"contact = {scenario.contact!r}; trained for 'radial'")
        if not _seed_plateau(scenario.hump):
            why.append(f"plateau = {scenario.hump.plateau:g} m; trained for the seed's "
                       f"plateau of {FLAT_TOP_PLATEAU_FRACTION:.3f} x the length")
        if self.steep_limit is not None:
            slope = float(domain.max_slopes(shape_idx, cont)[0])
            if slope > self.steep_limit:
                why.append(f"hump slope {slope:.2f} above {self.steep_limit:g}: this model was "
                           f"trained on the full solver of code version {self.made_by}, "
                           f"whose tyre contact on steep humps {highfi_version()} corrected")
        spread = self.predict_arrays(shape_idx, cont).spread.max()
        if spread > self.spread_threshold:
            why.append(f"ensemble spread {spread:.3g} above the threshold "
                       f"{self.spread_threshold:.3g}")
        return why


def _seed_plateau(hump) -> bool:
    """A flat-top's plateau is the seed's fraction of its length (what the training set
    varies; any other shape has none)."""
    return hump.shape != "flat-top" or hump.plateau_m is None or math.isclose(
        hump.plateau, hump.length_m * FLAT_TOP_PLATEAU_FRACTION, rel_tol=1e-9)


def highfi_version() -> str:
    import highfi

    return highfi.__version__


def gate_of(meta: dict, has_interval: bool) -> Gate | None:
    """The accuracy gate of a model's ``meta`` (None without one), or :class:`InputError`
    for one it cannot apply (one on the calibrated interval of a model without one)."""
    gate = Gate.from_meta(meta)
    if gate is not None and gate.score == GATE_SCORES[0] and not has_interval:
        raise InputError(f"meta.json: the gate compares the {GATE_SCORES[0]}, and this "
                         "model has no calibrated interval")
    return gate


def without_gate(meta: dict) -> dict:
    """``meta`` less its accuracy gate (set for the model's own predictions, it does not
    hold for another prediction path such as the network without its correction)."""
    return {k: v for k, v in meta.items() if k != GATE_KEY}


def load_model(soil_or_path: str | Path) -> SurrogateModel:
    """The surrogate of a soil id (``data/models/<soil id>/``, data dir overridable with
    ``$HUMPVIB_DATA_DIR``) or of a checkpoint directory. Raises :class:`InputError` (a
    ValueError) for anything that is not such a checkpoint, without executing it. An
    ensemble per hump shape (``surrogate experts``) gives a
    :class:`surrogate.experts.ExpertsModel`."""
    path = resolve_model_path(soil_or_path)
    meta = read_meta(path, experts=True)
    if EXPERTS_KEY in meta:
        from surrogate.experts import load_experts

        return load_experts(path, meta)
    ensemble, meta = load_checkpoint(path, meta)
    correction = load_correction(path, meta)
    try:   # SurrogateModel checks the interval's scale name
        model = SurrogateModel(ensemble, meta, path, correction)
    except InputError as exc:
        raise refusal(path, str(exc)) from None
    if model.interval_scale != (meta.get("interval") or {}).get("scale", INTERVAL_SCALES[0]):
        raise refusal(path, f"meta.json: the interval is calibrated on "
                            f"{meta['interval']['scale']!r}, which needs the residual "
                            "correction (surrogate correct), and there is none")
    return model


def load_correction(path: Path, meta: dict) -> correct.Correction | None:
    """The residual correction a checkpoint carries (``meta["correction"]``, written by
    ``surrogate correct``), or None; :class:`InputError` for a table that is missing,
    altered or not a table."""
    doc = meta.get("correction")
    if not doc:
        return None
    try:
        config = correct.config_from_meta(doc)
        if doc.get("file") != correct.RESIDUALS_FILE or not isinstance(doc.get("sha256"), str):
            raise InputError(f"meta.json: correction must name {correct.RESIDUALS_FILE} with "
                             "its sha256")
        table = correct.load_table(Path(path) / doc["file"], config, doc["sha256"])
    except InputError as exc:
        raise refusal(Path(path), str(exc)) from None
    return correct.Correction(table, domain.bounds_from_json(meta["bounds"]))
