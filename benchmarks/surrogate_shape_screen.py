"""Screen: does a loss, a feature set, a regulariser, the data or the width lower the p95
of one hump shape's network?

Run: python benchmarks/surrogate_shape_screen.py [--shape half-sine] [--epochs 150]
         [--runs l1,tail-1,kinks,...] [--threads 1] [--init-seed S] [--out FILE.json]

One member of the registered recipe per run (5 x 128, SiLU, "modal" features, "components"
outputs, a head per component on a 3-layer trunk, seed 0: the registered split), trained on
one hump shape's rows (``TrainConfig.shape``), the cosine schedule run to ``--epochs``. The
registered loss, "l1" (mean |ln error|), trains for the median: a row whose error is large
pulls no harder than one whose error is small, and the registered members fit their own
training rows' tail only to 6.6-7.7 % (``benchmarks/surrogate_split_errors.py``), against
the 5 % target. "l1-tail" adds ``tail_weight`` times, for each output, the mean of the
largest ``tail_fraction`` of a minibatch's |ln errors|. "kinks" trains on the
"modal-kinks" features: the modal phase features of the lags between the kinks the shape
has (for a half-sine or a Watts hump: its two ends), the others 0
(``surrogate.domain.kink_modal_features``). "body" sets the wheel-hop modes' phase
features to 0, "physics" drops the modal phase features; "wd-1e-4" is Adam's weight
decay; "jitter-2" trains each epoch on the rows' features at freshly jittered inputs (the
targets unjittered); "half-rows" and "quarter-rows" train on every 2nd or 4th row for 2 or
4 times the epochs (equal optimiser steps); "wide" is 5 x 256; "speed-amp" and
"speed-amp-2" multiply the modal phase features by v / v_max and by its square (the
ringing a kink leaves grows with the speed; docs/surrogate.md "Session 28"); "maxout-k"
takes each output as the largest of k; "phasor" and "phasor-wh" multiply each output by
an interference factor |1 + sum_k c_k p_k| of the modal phasors p_k of the shape's lags
(all four modes, or the two wheel-hop ones) with complex c_k from the head
(docs/surrogate.md "Session 30"); "hop-soil-T" damps the wheel-hop modes' phase features
over the wheelbase lags by exp(-tau / T s) instead of the modes' own damping, and
"hop-bank" adds their phases over b / v at five frequencies around each mode's
(docs/surrogate.md "Session 31"); "speed-lo" and "speed-hi" train on the shape's rows
slower or faster than the domain's geometric middle speed (26.5 km/h), and those within a
factor 1.15 of it on the other side, for as many optimiser steps as "l1" (docs/surrogate.md
"Session 32"): experts per speed band. Each run
prints the shape's median, worst median, worst p95 and cells at both targets on its
training rows (every second) and its test rows, the network alone (no residual
correction), and the same on the test rows slower and faster than 26.5 km/h; with both
"speed-lo" and "speed-hi" it also scores the two as one model (each answering its band's
test rows).

The runs (name: what differs from the registered recipe):
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from _common import (  # benchmarks/ sibling module
    load_modal_set,
    member_scores,
    member_screen_config,
)

import surrogate.config as config_module
import surrogate.train as train_module
from surrogate import domain
from surrogate.dataset import write_json
from surrogate.train import fit, split_frame


def _tail(weight: float, fraction: float) -> dict:
    return {"loss": "l1-tail", "tail_weight": weight, "tail_fraction": fraction}


# the runs of docs/surrogate.md, "Session 27" and "Session 28"
RUNS = {"l1": {}, "tail-0.5": _tail(0.5, 0.1), "tail-1": _tail(1.0, 0.1),
        "tail-2": _tail(2.0, 0.1), "kinks": {"features": "modal-kinks"},
        "body": {"drop_wheel_hop": True}, "physics": {"features": "physics"},
        "wd-1e-4": {"weight_decay": 1e-4}, "jitter-2": {"jitter": 0.02},
        "half-rows": {"train_fraction": 0.5}, "quarter-rows": {"train_fraction": 0.25},
        "wide": {"hidden": (256,) * 5}, "speed-amp": {"speed_power": 1.0},
        "speed-amp-2": {"speed_power": 2.0}, "maxout-2": {"maxout": 2},
        "maxout-4": {"maxout": 4}, "phasor": {"phasor": "all"},
        "phasor-wh": {"phasor": "wheel-hop"}, "hop-soil-0.3": {"hop_soil_s": 0.3},
        "hop-soil-1": {"hop_soil_s": 1.0}, "hop-bank": {"hop_bank": (0.94, 0.97, 1.0, 1.03, 1.06)},
        "speed-lo": {"speed_band": "lo"}, "speed-hi": {"speed_band": "hi"}}
BAND_OVERLAP = 1.15  # a band's training rows reach this factor past the split speed


def split_speed_m_s() -> float:
    """The geometric middle of the domain's speeds (26.5 km/h): half the log range each."""
    lo, hi = domain.BOUNDS["speed_m_s"]
    return float(np.sqrt(lo * hi))


def band_rows(rows: np.ndarray, speed: np.ndarray, band: str, overlap: float = 1.0):
    """The ``rows`` whose speed is in ``band`` ("lo": below the split, "hi": at or above),
    the band widened by the factor ``overlap`` past the split."""
    v0 = split_speed_m_s()
    keep = speed[rows] < v0 * overlap if band == "lo" else speed[rows] >= v0 / overlap
    return rows[keep]


def jittered_epoch(train_epoch, s_tr: np.ndarray, c_tr: np.ndarray, sigma: float,
                   feature_set: str, seed: int):
    """``train_epoch`` (``surrogate.train._train_epoch``) on the training rows' features
    recomputed, each epoch afresh, at inputs jittered by a factor exp(sigma N(0, 1)) in
    hump length, speed and tyre factor (the inputs that set the modal phases); the targets
    stay those of the unjittered rows. ``s_tr``, ``c_tr``: the training rows' shape index
    and continuous inputs, in the order of the features fit() is given."""
    import torch

    rng = np.random.default_rng(seed)
    cols = [domain.CONTINUOUS.index(k) for k in ("length_m", "speed_m_s", "tyre_factor")]

    def epoch(model, opt, sched, loss_of, xt, yt, gen, m, bs):
        c = c_tr.copy()
        c[:, cols] *= np.exp(sigma * rng.standard_normal((len(c), len(cols))))
        x = torch.from_numpy(domain.features(s_tr, c, np.float32, feature_set))
        return train_epoch(model, opt, sched, loss_of, x, yt, gen, m, bs)
    return epoch


def drop_wheel_hop(x: np.ndarray) -> np.ndarray:
    """``x`` with the modal phase features of the two wheel-hop modes (the 3rd and 4th of
    ``surrogate.domain.N_MODES``, 15-17 Hz at tyre x 2.2) set to 0: at slow speeds their
    phase moves by about 20 rad between neighbouring training hump lengths."""
    x = x.copy()
    modal = x[:, domain.N_FEATURES:].reshape(len(x), 2, domain.N_MODES, -1)
    modal[:, :, 2:] = 0
    return x


def hop_soil_phases(x: np.ndarray, c: np.ndarray, persistence_s: float) -> np.ndarray:
    """``x`` with the modal phase features of the two wheel-hop modes over the lags that
    hold the wheelbase (b, |b-a|, b+a, ...) damped by exp(-tau / persistence_s) instead of
    the mode's own exp(-sigma tau): the two axles' wheel-hop bursts reach a receiver 20 m
    off as wave trains that the soil has spread out, so they interfere with the phase
    omega b / v long after the vehicle's ringing has died (a speed sweep of a flat-top at
    50-65 km/h: 92 % of the ln PPV x's wiggle is one sinusoid of phase 2 pi 22.6 Hz b / v,
    the wheel-hop mode at that tyre factor, whose own damping leaves it 0.014 of its size)."""
    x = x.copy()
    modal = x[:, domain.N_FEATURES:].reshape(len(x), 2, domain.N_MODES, -1)
    modes = domain._modes_at(np.log(c[:, domain.CONTINUOUS.index("tyre_factor")]))
    tau = (domain._lags_m(c[:, domain.CONTINUOUS.index("length_m")])
           / c[:, domain.CONTINUOUS.index("speed_m_s"), None])
    wb = [j for j, name in enumerate(domain.LAG_NAMES) if "b" in name]
    amp = np.exp(-tau[:, wb] / persistence_s)
    for k in (2, 3):
        phase = modes[:, 0, k, None] * tau[:, wb]
        modal[:, 0, k, wb] = (amp * np.cos(phase)).astype(x.dtype)
        modal[:, 1, k, wb] = (amp * np.sin(phase)).astype(x.dtype)
    return x


def hop_bank(c: np.ndarray, detunings, persistence_s: float = 0.3) -> np.ndarray:
    """(n, 2 x 2 x len(detunings)) more columns: (cos, sin)(r omega_k b / v) exp(-(b / v) /
    persistence_s) for the two wheel-hop modes k and each detuning r, so that the network
    can form the phase of a burst whose frequency at the receiver is a little off the
    mode's (22.6 against 21.9 Hz in the flat-top sweep of docs/surrogate.md "Session 31")."""
    modes = domain._modes_at(np.log(c[:, domain.CONTINUOUS.index("tyre_factor")]))
    tau = domain._WHEELBASE_M / c[:, domain.CONTINUOUS.index("speed_m_s")]
    amp = np.exp(-tau / persistence_s)
    cols = []
    for k in (2, 3):
        for r in detunings:
            phase = r * modes[:, 0, k] * tau
            cols += [amp * np.cos(phase), amp * np.sin(phase)]
    return np.column_stack(cols).astype(np.float32)


def speed_amplitude(x: np.ndarray, c: np.ndarray, power: float) -> np.ndarray:
    """``x`` with the modal phase features times (v / v_max)^power: the ringing a kink
    leaves has an amplitude proportional to the step in vertical velocity, slope change
    times v, so a slow crossing rings less than its unscaled features say."""
    x = x.copy()
    v = c[:, domain.CONTINUOUS.index("speed_m_s")]
    v_max = domain.BOUNDS["speed_m_s"][1]
    x[:, domain.N_FEATURES:] *= ((v / v_max) ** power)[:, None].astype(x.dtype)
    return x


def _widen_last_head(ens, factor: int):
    """Give the heads' output layers of ``ens`` (an Ensemble with heads) ``factor`` outputs
    per column, each (members, heads, in, out x factor) initialised as nn.Linear does;
    returns the new weight and bias tensors, viewed as (..., out, factor), for the caller
    to adjust before they become the parameters."""
    import math

    import torch
    from torch import nn

    if not ens.head_weights:
        raise ValueError("this run needs heads (heads='component')")
    m, g, a, b = ens.head_weights[-1].shape
    w = torch.empty(m, g, a, b * factor)
    for i in range(m):
        for h in range(g):
            nn.init.kaiming_uniform_(w[i, h].T, a=math.sqrt(5))
    bound = 1 / math.sqrt(a)
    bias = torch.empty(m, g, 1, b * factor).uniform_(-bound, bound)
    return w.view(m, g, a, b, factor), bias.view(m, g, 1, b, factor)


def _set_last_head(ens, w, bias) -> None:
    from torch import nn

    ens.head_weights[-1] = nn.Parameter(w.flatten(-2).contiguous())
    ens.head_biases[-1] = nn.Parameter(bias.flatten(-2).contiguous())


def _raw_heads(ens, x):
    """The trunk and the heads of ``ens`` on raw features ``x``: the heads' last layers'
    outputs, (members, heads, n, their width), without reordering."""
    import torch

    h = ens.scale_inputs(x)
    if h.dim() == 2:
        h = h.unsqueeze(0).expand(ens.config.n_members, -1, -1)
    for w, b in zip(ens.weights, ens.biases, strict=True):
        h = ens.act(torch.baddbmm(b, h, w))
    m, n, width = h.shape
    g = ens.head_weights[0].shape[1]
    h = h.unsqueeze(1).expand(m, g, n, width).reshape(m * g, n, width)
    last = len(ens.head_weights) - 1
    for i, (w, b) in enumerate(zip(ens.head_weights, ens.head_biases, strict=True)):
        h = torch.baddbmm(b.reshape(m * g, *b.shape[-2:]), h, w.reshape(m * g, *w.shape[-2:]))
        if i < last:
            h = ens.act(h)
    return h.view(m, g, n, -1)


def _in_order(ens, h):
    """(members, heads, n, per head) -> (members, n, outputs) in the network's order."""
    m, g, n, _ = h.shape
    return h.permute(0, 2, 1, 3).reshape(m, n, -1)[..., ens.order]


def maxout_ensemble(k: int):
    """An :class:`surrogate.model.Ensemble` (with heads) whose heads' output layers have
    ``k`` outputs per column, of which each column takes the largest: a maxout output
    layer. An indicator is a peak over time, the largest of the peaks each axle's entry
    and exit leave; where the largest passes from one event to another, the solver's
    curves have cusps (docs/surrogate.md, "Session 28"), which the largest of ``k``
    smooth functions represents and one smooth function does not."""
    from surrogate.model import Ensemble

    class MaxoutEnsemble(Ensemble):
        def __init__(self, config) -> None:
            super().__init__(config)
            _set_last_head(self, *_widen_last_head(self, k))

        def forward(self, x):
            h = _raw_heads(self, x)
            return _in_order(self, h.unflatten(-1, (-1, k)).amax(-1))

    return MaxoutEnsemble


def phasor_ensemble(shape: str, modes: str):
    """An :class:`surrogate.model.Ensemble` (with heads) whose every output is a smooth
    part times an interference factor: ln y = base + ln |1 + sum_k c_k p_k|, where p_k are
    the modal phase features exp(-s tau) exp(i w tau) of the lags between the kinks the
    shape has (``modes``: "all" four modes, or the two "wheel-hop" ones) and the complex
    c_k are further outputs of the head, smooth functions of the inputs. The fringes along
    the hump length (docs/surrogate.md, "Session 28") are the ringing of one kink meeting
    that of the next, |A_2 + A_1 exp(-s tau) exp(i w tau)|: a product of a smooth
    amplitude ratio and a known phasor, which a plain MLP of the phasors must learn as a
    product and the factor states outright (docs/surrogate.md, "Session 30": it does not
    help)."""
    import torch

    from surrogate.model import Ensemble

    lags = [domain.LAG_NAMES.index(lag) for lag in domain.SHAPE_LAGS[shape]]
    mode_ix = list(range(domain.N_MODES)) if modes == "all" else [2, 3]
    k = len(lags) * len(mode_ix)

    class PhasorEnsemble(Ensemble):
        def __init__(self, config) -> None:
            super().__init__(config)
            w, bias = _widen_last_head(self, 1 + 2 * k)
            w[..., 1:] *= 0.1                  # the factor starts near 1
            bias[..., 1:] = 0
            _set_last_head(self, w, bias)

        def forward(self, x):
            modal = x[..., domain.N_FEATURES:].unflatten(-1, (2, domain.N_MODES, -1))
            p = modal[..., mode_ix, :][..., lags].flatten(-2)        # (.., n, 2, k)
            if p.dim() == 3:
                p = p.unsqueeze(0).expand(self.config.n_members, *p.shape)
            h = _raw_heads(self, x).unflatten(-1, (-1, 1 + 2 * k))
            base, cr, ci = h[..., 0], h[..., 1:1 + k], h[..., 1 + k:]
            pc, ps = p[:, None, :, None, 0], p[:, None, :, None, 1]  # (m, 1, n, 1, k)
            re = 1 + (cr * pc - ci * ps).sum(-1)
            im = (cr * ps + ci * pc).sum(-1)
            ln_factor = 0.5 * torch.log(re * re + im * im + 1e-2)
            std = self.y_std[torch.as_tensor(np.stack(self.config.groups))]  # (g, out)
            return _in_order(self, base + ln_factor / std[None, :, None, :])

    return PhasorEnsemble


def pooled_scores(experts: dict, y: np.ndarray, te: np.ndarray, speed: np.ndarray) -> dict:
    """Median, worst median, worst p95 (and its cell) and cells at the 5 % p95 target of
    the band experts {"lo": (ensemble, features), "hi": ...} as one model on the test
    rows ``te``: each row answered by its band's expert (each member's "max" its largest
    component, as predict does)."""
    import torch

    from surrogate.metrics import relative_error

    errs = []
    for band, (ens, x) in experts.items():
        rows = band_rows(te, speed, band)
        with torch.no_grad():
            logs = ens.log_outputs(torch.as_tensor(x[rows], dtype=torch.float32)).numpy()
        pred = domain.complete_outputs(logs).mean(0)
        errs.append(relative_error(y[rows], np.exp(pred.astype(np.float64))))
    err = np.vstack(errs)
    p95, med = np.quantile(err, 0.95, axis=0), np.median(err, axis=0)
    return {"n": int(len(err)), "median": float(np.median(err)),
            "worst_median": float(med.max()), "worst_p95": float(p95.max()),
            "worst_p95_cell": domain.OUTPUT_COLUMNS[int(p95.argmax())],
            "cells_p95": int((p95 <= 0.05).sum())}


__doc__ += "".join(f"    {k}: {v or 'none (the registered recipe)'}\n" for k, v in RUNS.items())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--shape", choices=domain.SHAPES, default="half-sine")
    p.add_argument("--epochs", type=int, default=150)
    p.add_argument("--runs", default="l1,tail-1", help=f"comma-separated: {', '.join(RUNS)}")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--init-seed", type=int, default=None,
                   help="seed of the initial weights and batch order (default: 0, the "
                   "split's); another one measures the screen's scatter")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    runs = args.runs.split(",")
    bad = [r for r in runs if r not in RUNS]
    if bad:
        p.error(f"--runs: {bad[0]!r} is not known; allowed: {', '.join(RUNS)}")
    df, s, c, y, logy, x_modal = load_modal_set(args.data)
    speed = c[:, domain.CONTINUOUS.index("speed_m_s")]
    experts: dict = {}
    xs = {"modal": x_modal}
    base = dataclasses.replace(member_screen_config(args.epochs, args.threads),
                               shape=args.shape, heads="component", trunk_layers=3,
                               init_seed=args.init_seed)
    parts = split_frame(df, base)
    tr, va, te = parts["train"], parts["val"], parts["test"]
    out = {"shape": args.shape, "epochs": args.epochs, "init_seed": args.init_seed,
           "n_train": int(len(tr)), "n_test": int(len(te)), "runs": {}}
    for name in runs:
        changes = dict(RUNS[name])
        drop = changes.pop("drop_wheel_hop", False)
        power = changes.pop("speed_power", 0.0)
        hop_soil = changes.pop("hop_soil_s", None)
        bank = changes.pop("hop_bank", None)
        if bank:   # a feature set of its own: the modal one and the bank's columns
            key = f"modal+bank{len(bank)}"
            extra = hop_bank(c, bank)
            domain.FEATURE_SETS[key] = domain.FEATURE_SETS["modal"] + extra.shape[1]
            config_module.FEATURE_SETS = (*config_module.FEATURE_SETS, key)
            xs[key] = np.hstack([x_modal, extra])
            changes["features"] = key
        jitter = changes.pop("jitter", 0.0)
        maxout = changes.pop("maxout", 0)
        phasor = changes.pop("phasor", None)
        band = changes.pop("speed_band", None)
        fraction = changes.pop("train_fraction", 1.0)
        rows, val = tr[::round(1 / fraction)], va
        if band:   # a band's rows, and as many optimiser steps as all of them get
            rows = band_rows(tr, speed, band, BAND_OVERLAP)
            val = band_rows(va, speed, band, BAND_OVERLAP)
            fraction = len(rows) / len(tr)
        if fraction < 1:   # fewer rows, for 1 / fraction times the epochs (equal steps)
            changes |= {"max_epochs": round(args.epochs / fraction),
                        "patience": round(args.epochs / fraction)}
        cfg = dataclasses.replace(base, **changes)
        if cfg.features not in xs:
            xs[cfg.features] = domain.features(s, c, feature_set=cfg.features)
        x = drop_wheel_hop(xs[cfg.features]) if drop else xs[cfg.features]
        if power:
            x = speed_amplitude(x, c, power)
        if hop_soil:
            x = hop_soil_phases(x, c, hop_soil)
        t0 = time.perf_counter()
        saved, saved_ensemble = train_module._train_epoch, train_module.Ensemble
        if jitter:
            train_module._train_epoch = jittered_epoch(saved, s[rows], c[rows], jitter,
                                                       cfg.features, 0)
        if maxout:
            train_module.Ensemble = maxout_ensemble(maxout)
        if phasor:
            train_module.Ensemble = phasor_ensemble(args.shape, phasor)
        try:
            ens, _ = fit(x[rows], logy[rows], x[val], logy[val], cfg)
        finally:
            train_module._train_epoch, train_module.Ensemble = saved, saved_ensemble
        res = {"changes": RUNS[name], "n_train": int(len(rows)),
               "seconds": time.perf_counter() - t0,
               "train": member_scores(ens, x, y, rows[::2]),
               "test": member_scores(ens, x, y, te)}
        for b in ("lo", "hi"):
            res[f"test_{b}"] = member_scores(ens, x, y, band_rows(te, speed, b))
        if band:
            experts[band] = (ens, x)
        out["runs"][name] = res
        for part in ("train", "test", "test_lo", "test_hi"):
            r = res[part]
            print(f"{name:>10} {part:>5}: median {100 * r['median']:.3f} %, worst median "
                  f"{100 * r['worst_median']:.2f} %, worst p95 {100 * r['worst_p95']:.2f} % "
                  f"({r['worst_p95_cell']}), cells at 1.5 % median {r['cells_median']}/184, "
                  f"at 5 % p95 {r['cells_p95']}/184  [{res['seconds']:.0f} s]", flush=True)
        if args.out:
            write_json(Path(args.out), out)
    if len(experts) == 2:   # the two bands as one model, each answering its own rows
        both = pooled_scores(experts, y, te, speed)
        out["speed_experts_test"] = both
        print(f"speed-lo + speed-hi as one model, test: median {100 * both['median']:.3f} %,"
              f" worst median {100 * both['worst_median']:.2f} %, worst p95"
              f" {100 * both['worst_p95']:.2f} % ({both['worst_p95_cell']}), cells at the"
              f" 5 % p95 target {both['cells_p95']}/184", flush=True)
        if args.out:
            write_json(Path(args.out), out)
    if not args.out:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
