"""Benchmark: one vehicle crossing (5 s of output at dt = 5 ms), Volvo FL6 over each hump.

Run: python benchmarks/bench_vehicle.py [--repeat N]
Prints the median wall time of ``simulate`` (tyre effective profile included, nothing
cached between runs: the profile cache is cleared before each call), of its tyre
profiles, and of ``simulate`` without its one-BLAS-thread guard (highfi/blas.py: what it
cost at this process's default BLAS threads), the two ``simulate`` timed alternately.
Target (issue 2): well under 0.2 s.
"""

from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

from _common import median_time  # benchmarks/ sibling module
from threadpoolctl import threadpool_info

from highfi.road import Hump
from highfi.tyre import effective_profile
from highfi.vehicle import VOLVO_FL6, simulate


def profiles(hump: Hump, contact: str) -> None:
    effective_profile.cache_clear()
    for axle, p0 in zip(VOLVO_FL6.axles, VOLVO_FL6.static_axle_loads_n, strict=True):
        effective_profile(hump, axle.tyre_radius_m, p0 / axle.tyre_stiffness_n_m, contact)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=15)
    args = p.parse_args()
    blas = sorted({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})
    print(f"BLAS threads of this process: {blas}; simulate runs on one")
    print(f"{'case':<34} {'simulate [ms]':>14} {'tyre profiles [ms]':>19}"
          f" {'unguarded [ms]':>15} {'ratio':>6}")
    for shape, speed_kmh, contact in [("flat-top", 30, "radial"), ("half-sine", 30, "radial"),
                                      ("watts", 30, "radial"), ("watts", 60, "radial"),
                                      ("flat-top", 30, "point")]:
        hump = Hump.default(shape)
        sim = partial(simulate, VOLVO_FL6, hump, speed_kmh / 3.6, contact=contact)
        raw = partial(simulate.__wrapped__, VOLVO_FL6, hump, speed_kmh / 3.6, contact=contact)
        t_sim, t_raw = alternated(sim, raw, args.repeat)
        t_prof = median_time(partial(profiles, hump, contact), args.repeat)
        label = f"{shape} {speed_kmh} km/h {contact}"
        print(f"{label:<34} {1e3 * t_sim:14.1f} {1e3 * t_prof:19.1f} {1e3 * t_raw:15.1f}"
              f" {t_raw / t_sim:6.2f}")


def alternated(a, b, repeat: int) -> tuple[float, float]:
    """Median wall times (s) of ``a`` and ``b``, called in turn (the profile cache cleared
    before each), after one untimed call of each."""
    times: tuple[list, list] = ([], [])
    for i in range(repeat + 1):
        for fn, out in zip((a, b), times, strict=True):
            effective_profile.cache_clear()
            t0 = time.perf_counter()
            fn()
            if i:
                out.append(time.perf_counter() - t0)
    return statistics.median(times[0]), statistics.median(times[1])


if __name__ == "__main__":
    main()
