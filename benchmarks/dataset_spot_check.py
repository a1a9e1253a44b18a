"""Run a sample of a training set's scenarios again and compare them with the stored rows.

    python benchmarks/dataset_spot_check.py DATA_DIR [--k 40] [--seed 0] [--json OUT]

Picks ``k`` scenario indices spread over the whole set (one at random in each of ``k``
equal slices of the index range, so every resumed piece and every pack is visited), runs
each through the full solver the set's manifest names (``highfi.pipeline.run`` or
``highfi.pipeline.run[integrator=foh]``, on the soil's shipped Green's functions) and
compares the 184 outputs, rounded to the set's stored dtype, with the stored row. A set is
deterministic, so on the machine that made it every row should come back bit for bit;
another BLAS or CPU may change the last bits. Exit status 1 if any row differs by more
than ``--tol`` (relative, default 0: bit for bit).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from surrogate.dataset import (
    HighfiRunner,
    default_green_hash,
    load_dataset,
    result_row,
    scenarios_from_arrays,
)
from surrogate.dataset import arrays as dataset_arrays

#: the runner name a set's manifest holds -> the integrator of the full solver that made it
RUNNERS = {HighfiRunner(integrator=i).name: i for i in ("dop853", "foh")}


def spot_check(data: str, k: int, seed: int) -> dict:
    df = load_dataset(data)
    m = df.attrs["manifest"]
    if m.get("runner") not in RUNNERS:
        sys.exit(f"runner {m.get('runner')!r} of {data} is not the full solver "
                 f"({', '.join(RUNNERS)})")
    soil = m["soil"]
    if m.get("green_hash") != default_green_hash(soil):
        sys.exit(f"{data} was made with other Green's functions than data/green/{soil}")
    runner = HighfiRunner(integrator=RUNNERS[m["runner"]])
    rng = np.random.default_rng(seed)
    edges = np.linspace(0, len(df), k + 1).astype(int)
    rows = sorted({int(rng.integers(a, b))
                   for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a})
    pick = df.iloc[rows]
    shape_idx, cont, stored = dataset_arrays(pick)
    scenarios = scenarios_from_arrays(shape_idx, cont, soil=soil, vehicle=m["vehicle"])
    dtype = np.dtype(m.get("output_dtype", "float64"))
    rel, equal = [], 0
    t0 = time.perf_counter()
    for i, s, want in zip(pick["scenario_index"], scenarios, stored, strict=True):
        got = result_row(runner(s), int(i)).astype(dtype).astype(np.float64)
        equal += bool(np.array_equal(got, want))
        rel.append(float(np.max(np.abs(got / want - 1.0))))
    return {"data": data, "runner": m["runner"], "n_rows": int(len(df)),
            "scenario_index": [int(i) for i in pick["scenario_index"]],
            "bit_for_bit": equal, "checked": len(rows), "max_rel_diff": max(rel),
            "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data")
    p.add_argument("--k", type=int, default=40, help="scenarios to run again (40)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pick (0)")
    p.add_argument("--tol", type=float, default=0.0,
                   help="largest relative difference accepted (0: bit for bit)")
    p.add_argument("--json", default=None, help="write the figures here too")
    args = p.parse_args(argv)
    doc = spot_check(args.data, args.k, args.seed)
    print(f"{doc['data']}: {doc['checked']} of {doc['n_rows']} scenarios run again with "
          f"{doc['runner']} in {doc['seconds']:.0f} s; {doc['bit_for_bit']} equal bit for "
          f"bit, largest relative difference {doc['max_rel_diff']:.2e}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
    return 0 if doc["max_rel_diff"] <= args.tol else 1


if __name__ == "__main__":
    sys.exit(main())
