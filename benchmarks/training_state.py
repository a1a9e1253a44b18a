"""Benchmark: what keeping a resumable training state costs (surrogate.train, ``state_file``).

Run: python benchmarks/training_state.py [--data DIR] [--rows N] [--epochs E] [--repeat R]
                                        [--threads T]

Trains one registered training's architecture (5 x 128, 5 members, SiLU, L1) on the first ``--rows``
scenarios of a training set for ``--epochs`` epochs, ``--repeat`` times without a state
file and as often with one written after every epoch (``state_every_s=0``, the worst case;
``surrogate train`` writes at most once a minute), the two alternated, and prints the median
seconds per epoch of each, their ratio, and the state file's size. It also checks that the
two give the same weights bit for bit.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from surrogate.config import TrainConfig
from surrogate.dataset import load_dataset
from surrogate.train import train

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO / "data" / "datasets" / "ducarne2017")
    ap.add_argument("--rows", type=int, default=20000)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    df = load_dataset(args.data).iloc[:args.rows]
    cfg = TrainConfig(hidden=(128,) * 5, max_epochs=args.epochs, patience=args.epochs,
                      threads=args.threads)
    times = {"without state": [], "state every epoch": []}
    weights = {}
    with tempfile.TemporaryDirectory() as tmp:
        state = Path(tmp) / "state.pt"
        for _ in range(args.repeat):
            for name in times:
                state.unlink(missing_ok=True)
                kw = {"state_file": state, "state_every_s": 0.0} if "every" in name else {}
                t0 = time.perf_counter()
                model, meta = train(df, cfg, **kw)
                times[name].append((time.perf_counter() - t0) / meta["history"]["epochs"])
                weights[name] = model.ensemble.state_dict()
        size = state.stat().st_size
    a, b = (statistics.median(v) for v in times.values())
    same = all(torch.equal(weights["without state"][k], weights["state every epoch"][k])
               for k in weights["without state"])
    print(f"{len(df)} scenarios, {args.epochs} epochs, {args.repeat} alternated runs each, "
          f"{args.threads} thread(s)")
    print(f"  without state:      {a:.3f} s per epoch (median; the whole train() call "
          "divided by its epochs)")
    print(f"  state every epoch:  {b:.3f} s per epoch  ratio {b / a:.3f}")
    print(f"  state file {size / 1e6:.1f} MB; same weights bit for bit: {same}")


if __name__ == "__main__":
    main()
