"""Diagnostic: the residual correction (surrogate/correct.py) of a model, and the choice of
its neighbours and distance weights on the validation split.

Run: python benchmarks/surrogate_correction.py [--model SOIL_ID_OR_DIR] [--data DIR]
                                               [--rounds R] [--out FILE.json]

1. The network's residuals on the training split go into a table (as ``surrogate correct``
   builds it; an existing correction of the model is not used).
2. On the validation split: the network alone, then the correction with the default
   weights for k = 1 ... 32, then a coordinate search of the four weights of the scaled
   log inputs in the distance from equal ones (each in turn multiplied by 0.35 ... 2.8,
   the best overall median kept; ``--rounds`` passes, 2 by default) at the default k: how
   the defaults (surrogate.correct.DEFAULT_SCALES) were found.
3. On the test split, once: the network alone and the corrected prediction with the
   default settings and with the searched ones.

Each line gives the overall median, the worst column's median and p95 and the cells (of
184) at the 1.5 % median target. About 2 minutes for the registered model and set.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
from _common import scores_line, split_scores  # benchmarks/ sibling module

from surrogate import domain
from surrogate.correct import Correction, CorrectionConfig, add, residual_table
from surrogate.dataset import arrays, load_dataset
from surrogate.metrics import error_summary
from surrogate.model import load_checkpoint, resolve_model_path
from surrogate.predict import SurrogateModel
from surrogate.train import split_labels

FACTORS = (0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8)
K_VALUES = (1, 2, 4, 6, 8, 12, 16, 32)


def _line(name: str, sc: dict) -> str:
    return scores_line(name, sc, 42)


def _scores(y: np.ndarray, log_pred: np.ndarray) -> dict:
    return split_scores(error_summary(y, np.exp(log_pred)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="ducarne2017", help="soil id or checkpoint directory")
    p.add_argument("--data", default="data/datasets/ducarne2017",
                   help="the model's training set")
    p.add_argument("--rounds", type=int, default=2, help="passes of the weight search (2)")
    p.add_argument("--out", default=None, help="write the figures to this JSON file")
    args = p.parse_args()
    t0 = time.perf_counter()
    ens, meta = load_checkpoint(resolve_model_path(args.model))
    net = SurrogateModel(ens, meta)          # the network alone
    df = load_dataset(args.data)
    lab = split_labels(df, meta["split"])
    s, c, y = arrays(df)
    bounds = domain.bounds_from_json(meta["bounds"])
    rows = {name: np.flatnonzero(lab == k) for k, name in enumerate(("train", "val", "test"))}
    log = {name: np.log(net.predict_arrays(s[r], c[r]).value_m_s) for name, r in rows.items()}
    tr = rows["train"]
    print(f"model {args.model} ({ens.config.n_members} members), {len(tr)} training rows; "
          f"predicted in {time.perf_counter() - t0:.0f} s")

    def corrected(config: CorrectionConfig, split: str) -> tuple[dict, CorrectionConfig]:
        table = residual_table(log["train"], np.log(y[tr]), s[tr], c[tr], bounds, config)
        r = rows[split]
        pred = log[split].astype(np.float32)
        add(pred, Correction(table, bounds)(s[r], c[r]))
        return _scores(y[r], pred), table.config

    out: dict = {"model": str(args.model), "n_train": int(len(tr)), "validation": {}}
    val = out["validation"]
    val["network"] = _scores(y[rows["val"]], log["val"])
    print("validation split:")
    print(_line("network alone", val["network"]))
    default = CorrectionConfig()
    val["k"] = {}
    for k in K_VALUES:
        val["k"][k], _ = corrected(replace(default, k=k), "val")
        print(_line(f"k = {k}, default weights", val["k"][k]))
    best = np.ones(len(domain.CONTINUOUS))
    val["search"] = []
    for rnd in range(args.rounds):
        for dim, name in enumerate(domain.CONTINUOUS):
            tried = []
            for f in FACTORS:
                scales = best.copy()
                scales[dim] *= f
                sc, _ = corrected(replace(default, scales=tuple(scales)), "val")
                tried.append((sc["overall_median"], f, sc))
            _, f, sc = min(tried, key=lambda t: t[0])
            best[dim] *= f
            val["search"].append({"round": rnd, "input": name, "factor": f,
                                  "scales": best.tolist(), **sc})
            print(_line(f"round {rnd}, {name} x {f}: {np.round(best, 3).tolist()}", sc))
    out["searched_scales"] = best.tolist()
    out["test"] = {"network": _scores(y[rows["test"]], log["test"])}
    out["test"]["default"], cfg = corrected(default, "test")
    out["test"]["searched"], _ = corrected(replace(default, scales=tuple(best)), "test")
    out["step"] = cfg.step
    print(f"test split (step {cfg.step:.4g} ln):")
    print(_line("network alone", out["test"]["network"]))
    print(_line(f"default k = {default.k}, {list(default.scales)}", out["test"]["default"]))
    print(_line(f"searched {np.round(best, 3).tolist()}", out["test"]["searched"]))
    out["seconds"] = time.perf_counter() - t0
    print(f"{out['seconds']:.0f} s")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    main()
