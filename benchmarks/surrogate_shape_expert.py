"""Screen: one member trained on one hump shape only against one trained on all three,
both scored on that shape's test scenarios.

Run: python benchmarks/surrogate_shape_expert.py [--shape flat-top|half-sine|watts]
                                                [--epochs 300] [--threads 2] [--out FILE]

The registered recipe (5 x 128, SiLU, L1, "modal" features, "components" outputs), one
member, seed 0 (the registered split). The shape's member trains for three times the
epochs on about a third of the rows: the same number of optimiser steps, about the same
time (8-13 min each here on 2 threads). Were such experts better, an ensemble per shape
would cost no prediction time (a scenario goes through its shape's members only), only
the weights of three ensembles and three trainings.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

from _common import load_modal_set, member_scores, member_screen_config  # sibling module

from surrogate import domain
from surrogate.dataset import write_json
from surrogate.train import fit, split_frame


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/datasets/ducarne2017")
    p.add_argument("--shape", choices=domain.SHAPES, default="flat-top")
    p.add_argument("--epochs", type=int, default=300, help="the all-shape member's (300)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    shape = domain.SHAPES.index(args.shape)
    df, s, c, y, logy, x = load_modal_set(args.data)
    base = member_screen_config(args.epochs, args.threads)
    parts = split_frame(df, base)
    te = parts["test"][s[parts["test"]] == shape]
    out = {"shape": args.shape, "n_test": int(len(te))}
    for name, only, epochs in (("shape only", True, 3 * args.epochs),
                               ("all shapes", False, args.epochs)):
        tr, va = parts["train"], parts["val"]
        if only:
            tr, va = tr[s[tr] == shape], va[s[va] == shape]
        cfg = dataclasses.replace(base, max_epochs=epochs, patience=epochs)
        t0 = time.perf_counter()
        ens, _ = fit(x[tr], logy[tr], x[va], logy[va], cfg)
        out[name] = {"n_train": int(len(tr)), "epochs": epochs,
                     "seconds": time.perf_counter() - t0,
                     "train": member_scores(ens, x, y, tr[s[tr] == shape][::2]),
                     "test": member_scores(ens, x, y, te)}
        t = out[name]["test"]
        print(f"{name:10s} ({len(tr)} rows, {epochs} epochs): {args.shape} test median "
              f"{100 * t['median']:.2f} %, worst median {100 * t['worst_median']:.2f} %, "
              f"worst p95 {100 * t['worst_p95']:.1f} %, median cell p95 "
              f"{100 * t['cell_p95_min_median_max'][1]:.1f} %", flush=True)
        if args.out:
            write_json(Path(args.out), out)
    if not args.out:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
