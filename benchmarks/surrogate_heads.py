"""Screen: one member with a shared trunk and a head per group of outputs, against the
plain network of the registered recipe.

Run: python benchmarks/surrogate_heads.py [--trunk-layers 3] [--grouping component|xy-z|distance]
                                         [--epochs 300] [--threads 2] [--out FILE]

The network: the registered recipe's five hidden layers of 128 (SiLU, L1, "modal" features,
"components" outputs, seed 0), of which the first ``--trunk-layers`` are shared and the
rest, with the output layer, belong to each group's own head: "component" x, y and z (46
outputs each), "xy-z" (92 and 46), "distance" 2-6, 7-15 and 16-24 m. It is trained by
``surrogate.train.fit`` with the ensemble class swapped for this script's subclass (a
screen written before the library had heads; ``surrogate train --outputs components
--heads component --trunk-layers 3`` is the same "component" architecture, its initial
weights drawn in another order).
Compare with ``python benchmarks/surrogate_loss.py --runs l1-deep-modal-components`` (the
same member without heads). Three heads on a trunk of three layers cost 1.67 times the
multiply-adds of the plain member; 15 min here on 2 threads.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from _common import load_modal_set, member_scores, member_screen_config  # sibling module
from torch import nn

import surrogate.train as st
from surrogate import domain
from surrogate.dataset import write_json
from surrogate.model import Ensemble

NETWORK_COLUMNS = [domain.OUTPUT_COLUMNS[j] for j in domain.COMPONENT_J]   # the 138


def _component(name: str) -> str:
    return name.rsplit("_", 2)[-2]


def _distance_m(name: str) -> int:
    return int(name[-3:-1])


GROUPINGS = {
    "component": _component,
    "xy-z": lambda n: "z" if _component(n) == "z" else "xy",
    "distance": lambda n: 0 if _distance_m(n) <= 6 else (1 if _distance_m(n) <= 15 else 2),
}


def groups_of(grouping: str) -> list[np.ndarray]:
    """The network's output positions of each head, in order of first appearance."""
    out: dict = {}
    for i, name in enumerate(NETWORK_COLUMNS):
        out.setdefault(GROUPINGS[grouping](name), []).append(i)
    return [np.array(v) for v in out.values()]


def heads_ensemble(trunk_layers: int, groups: list[np.ndarray]) -> type[Ensemble]:
    """An Ensemble subclass whose first ``trunk_layers`` layers are shared and whose other
    layers are one head per group (the default per-member init of the plain network)."""
    order = np.argsort(np.concatenate(groups))   # concatenated heads -> network order

    class HeadsEnsemble(Ensemble):
        def __init__(self, config) -> None:
            super().__init__(config)
            m = config.n_members
            sizes = (config.n_features, *config.hidden)
            if not 1 <= trunk_layers <= len(config.hidden):
                raise ValueError(f"trunk_layers = {trunk_layers}: allowed 1-{len(config.hidden)}")

            def layer(a: int, b: int) -> tuple[nn.Parameter, nn.Parameter]:
                w = torch.empty(m, a, b)
                for k in range(m):
                    nn.init.kaiming_uniform_(w[k].T, a=math.sqrt(5))
                bound = 1 / math.sqrt(a)
                return (nn.Parameter(w),
                        nn.Parameter(torch.empty(m, 1, b).uniform_(-bound, bound)))

            self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
            for a, b in zip(sizes[:trunk_layers], sizes[1:trunk_layers + 1], strict=True):
                w, bias = layer(a, b)
                self.weights.append(w)
                self.biases.append(bias)
            self.heads = nn.ModuleList()
            for g in groups:
                ws, bs = nn.ParameterList(), nn.ParameterList()
                widths = (*sizes[trunk_layers:], len(g))
                for a, b in zip(widths[:-1], widths[1:], strict=True):
                    w, bias = layer(a, b)
                    ws.append(w)
                    bs.append(bias)
                self.heads.append(nn.ModuleList([ws, bs]))
            self.register_buffer("order", torch.as_tensor(order))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            h = self.scale_inputs(x)
            if h.dim() == 2:
                h = h.unsqueeze(0).expand(self.config.n_members, -1, -1)
            for w, b in zip(self.weights, self.biases, strict=True):
                h = self.act(torch.baddbmm(b, h, w))
            outs = []
            for ws, bs in self.heads:
                g = h
                for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
                    g = torch.baddbmm(b, g, w)
                    if i < len(ws) - 1:
                        g = self.act(g)
                outs.append(g)
            return torch.cat(outs, dim=-1)[..., self.order]

    return HeadsEnsemble


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--trunk-layers", type=int, default=3)
    p.add_argument("--grouping", choices=GROUPINGS, default="component")
    p.add_argument("--epochs", type=int, default=300)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    groups = groups_of(args.grouping)
    st.Ensemble = heads_ensemble(args.trunk_layers, groups)   # what fit builds
    df, s, c, y, logy, x = load_modal_set(args.data)
    cfg = member_screen_config(args.epochs, args.threads)
    parts = st.split_frame(df, cfg)
    tr, va, te = parts["train"], parts["val"], parts["test"]
    t0 = time.perf_counter()
    ens, _ = st.fit(x[tr], logy[tr], x[va], logy[va], cfg)
    res = {"trunk_layers": args.trunk_layers, "grouping": args.grouping,
           "groups": [len(g) for g in groups], "epochs": args.epochs,
           "parameters": sum(q.numel() for q in ens.parameters()),
           "seconds": time.perf_counter() - t0, "train": member_scores(ens, x, y, tr[::4]),
           "val": member_scores(ens, x, y, va), "test": member_scores(ens, x, y, te)}
    t = res["test"]
    print(f"{args.grouping} heads on {args.trunk_layers} trunk layers: test median "
          f"{100 * t['median']:.3f} %, worst median {100 * t['worst_median']:.2f} %, worst "
          f"p95 {100 * t['worst_p95']:.2f} %, median cell p95 "
          f"{100 * t['cell_p95_min_median_max'][1]:.1f} % ({res['seconds']:.0f} s)")
    if args.out:
        write_json(Path(args.out), res)
    else:
        print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
