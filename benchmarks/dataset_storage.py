"""Benchmark: what a training set takes on disk and how long it takes to load.

Run: python benchmarks/dataset_storage.py DATASET_DIR [DATASET_DIR ...] [--repeat N]

For each set prints the scenarios it holds, the bytes on disk of its packs and of its
loose shards (per scenario), the total, and the median wall time of
``surrogate.dataset.load_dataset`` over ``--repeat`` calls (after one untimed call, so
the files are in the page cache). Format version 2 packs 80 finished shards into one file
and stores the outputs as float32 (surrogate/dataset.py); version 1 kept 50-row float64
shards; version 3 does not store the "max" columns (derived on load).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from _common import median_time  # benchmarks/ sibling module

from surrogate.dataset import MANIFEST, load_dataset


def storage(path: Path) -> dict:
    m = json.loads((path / MANIFEST).read_text(encoding="utf-8"))
    packs = m.get("packs", [])
    pack_rows = sum(p["stop"] - p["start"] for p in packs)
    pack_bytes = sum((path / p["file"]).stat().st_size for p in packs)
    loose = list(path.glob("shard-*.parquet"))
    loose_bytes = sum(f.stat().st_size for f in loose)
    total = sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    return {"format_version": m.get("format_version"), "n_design": m["design"]["n"],
            "packs": len(packs), "pack_rows": pack_rows, "pack_bytes": pack_bytes,
            "loose_shards": len(loose), "loose_bytes": loose_bytes, "total_bytes": total}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", nargs="+", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    for path in a.datasets:
        s = storage(path)
        n = len(load_dataset(path))  # the untimed first call: files into the page cache
        t = median_time(lambda p=path: load_dataset(p), a.repeat, warmup=False)
        loose_rows = n - s["pack_rows"]
        print(f"{path}: format {s['format_version']}, {n:,} scenarios (design n = "
              f"{s['n_design']:,})")
        if s["packs"]:
            print(f"  {s['packs']} packs, {s['pack_rows']:,} scenarios: "
                  f"{s['pack_bytes'] / 1e6:.1f} MB, {s['pack_bytes'] / s['pack_rows']:.0f} B "
                  "per scenario")
        if s["loose_shards"]:
            print(f"  {s['loose_shards']} loose shards, {loose_rows:,} scenarios: "
                  f"{s['loose_bytes'] / 1e6:.1f} MB, "
                  f"{s['loose_bytes'] / max(loose_rows, 1):.0f} B per scenario")
        print(f"  total on disk {s['total_bytes'] / 1e6:.1f} MB "
              f"({s['total_bytes'] / max(n, 1):.0f} B per scenario); load_dataset median "
              f"{t:.2f} s over {a.repeat}")


if __name__ == "__main__":
    main()
