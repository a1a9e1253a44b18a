"""``highfi loads``: axle loads of one vehicle crossing one hump, as CSV and a plot."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from highfi.errors import InputError, check_range
from highfi.road import DEFAULTS, Hump, check_watts_height_mm, load_profile
from highfi.tyre import CONTACT_MODELS
from highfi.vehicle import (
    DEFAULT_INTEGRATOR,
    INTEGRATORS,
    PRESETS,
    AxleLoads,
    get_vehicle,
    simulate,
)

CSV_COLUMNS = ("t_s", "x_front_m", "x_rear_m", "F_front_N", "F_rear_N")


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """The scenario flags shared by the commands, in the units people use."""
    g = p.add_argument_group("scenario")
    g.add_argument("--shape", default="flat-top", help="flat-top | half-sine | watts"
                   " (default flat-top); a tabulated profile with --profile-csv")
    g.add_argument("--height-mm", type=float, default=None,
                   help="hump height in mm (default: the seed's, 54 for flat-top, 100 otherwise)")
    g.add_argument("--length-m", type=float, default=None,
                   help="hump base length in m (default: 1.7 for flat-top, 3.6 otherwise)")
    g.add_argument("--profile-csv", type=Path, default=None,
                   help="tabulated profile, CSV with columns x_m, z_m (replaces --shape)")
    g.add_argument("--speed-kmh", type=float, default=30.0, help="vehicle speed in km/h (30)")
    g.add_argument("--tyre-factor", type=float, default=1.0,
                   help="tyre stiffness factor x Table 1 value (1)")
    g.add_argument("--vehicle", default="volvo-fl6", help=f"one of {', '.join(PRESETS)}")
    g.add_argument("--contact", default="radial", help="tyre contact: radial | point (radial)")


def hump_from_args(args: argparse.Namespace) -> Hump:
    if args.profile_csv is not None:
        given = [f for f, on in (("--shape", args.shape != "flat-top"),
                                 ("--height-mm", args.height_mm is not None),
                                 ("--length-m", args.length_m is not None)) if on]
        if given:
            raise InputError(f"{', '.join(given)} and --profile-csv: the tabulated profile is "
                             "the whole hump; give one or the other")
        return load_profile(args.profile_csv)
    if args.shape not in DEFAULTS:
        raise InputError(
            f"--shape = {args.shape!r} is not known; allowed values: {', '.join(DEFAULTS)}"
            " (or a tabulated profile with --profile-csv)"
        )
    h_default, l_default = DEFAULTS[args.shape]
    h_mm = h_default * 1e3 if args.height_mm is None else args.height_mm
    length = l_default if args.length_m is None else args.length_m
    h_mm = check_range("--height-mm", h_mm, 1.0, 500.0, "mm")
    length = check_range("--length-m", length, 0.2, 30.0, "m")
    check_watts_height_mm("--height-mm", args.shape, h_mm, length)
    return Hump(args.shape, h_mm / 1e3, length)


def loads_from_args(args: argparse.Namespace) -> tuple[Hump, AxleLoads]:
    if args.contact not in CONTACT_MODELS:
        allowed = ", ".join(CONTACT_MODELS)
        raise InputError(f"--contact = {args.contact!r} is not known; allowed values: {allowed}")
    speed_kmh = check_range("--speed-kmh", args.speed_kmh, 1.8, 144.0, "km/h")
    check_range("--tyre-factor", args.tyre_factor, 0.1, 20.0, "(-)")
    hump = hump_from_args(args)
    vehicle = get_vehicle(args.vehicle)
    loads = simulate(vehicle, hump, speed_kmh / 3.6, tyre_factor=args.tyre_factor,
                     contact=args.contact, duration_s=args.duration_s, dt_s=args.dt_s,
                     integrator=args.integrator)
    return hump, loads


def write_csv_atomic(path: Path, loads: AxleLoads) -> None:
    """Write the loads table; a file at ``path`` is either complete or absent."""
    table = np.column_stack([loads.t_s, loads.x_m[0], loads.x_m[1],
                             loads.force_n[0], loads.force_n[1]])
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            np.savetxt(fh, table, delimiter=",", header=",".join(CSV_COLUMNS), comments="",
                       fmt=["%.6f", "%.6f", "%.6f", "%.3f", "%.3f"])
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def plot_loads(path: Path, hump: Hump, loads: AxleLoads, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_f, ax_z) = plt.subplots(2, 1, sharex=True, figsize=(8, 6),
                                     gridspec_kw={"height_ratios": [2, 1]})
    colors = ("tab:blue", "tab:red")
    for i, name in enumerate(loads.axle_names):
        ax_f.plot(loads.t_s, loads.force_n[i] / 1e3, color=colors[i], label=f"{name} axle")
        ax_f.axhline(loads.force_n[i, 0] / 1e3, color=colors[i], lw=0.6, ls=":")
        ax_z.plot(loads.t_s, 1e3 * hump.z(loads.x_m[i]), color=colors[i], lw=0.8, ls="--",
                  label=f"road under {name} wheel")
        ax_z.plot(loads.t_s, 1e3 * loads.road_m[i], color=colors[i], lw=1.2,
                  label=f"effective profile ({name} tyre)")
    ax_f.set_ylabel("contact force per axle [kN]")
    ax_f.set_title(title)
    ax_f.legend(loc="upper right")
    ax_f.grid(alpha=0.3)
    ax_z.set_xlabel("time [s]")
    ax_z.set_ylabel("profile [mm]")
    ax_z.legend(loc="upper right", fontsize=7)
    ax_z.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_loads(args: argparse.Namespace) -> int:
    hump, loads = loads_from_args(args)
    if args.out is None and args.plot is None:
        np.savetxt(sys.stdout, np.column_stack([loads.t_s, *loads.x_m, *loads.force_n]),
                   delimiter=",", header=",".join(CSV_COLUMNS), comments="", fmt="%.6g")
    if args.out is not None:
        write_csv_atomic(args.out, loads)
        print(f"wrote {args.out} ({loads.t_s.size} rows)", file=sys.stderr)
    peak = loads.force_n.max(axis=1)
    static = loads.force_n[:, 0]
    for i, name in enumerate(loads.axle_names):
        print(f"{name:>5} axle: static {static[i] / 1e3:7.2f} kN, peak {peak[i] / 1e3:7.2f} kN"
              f" (x{peak[i] / static[i]:.2f}), min {loads.force_n[i].min() / 1e3:7.2f} kN",
              file=sys.stderr)
    if args.plot is not None:
        title = (f"{args.vehicle}, {hump.shape} {hump.height_m * 1e3:g} mm x {hump.length_m:g} m,"
                 f" {args.speed_kmh:g} km/h, tyre x{args.tyre_factor:g}, {args.contact} contact")
        plot_loads(args.plot, hump, loads, title)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("loads", help="axle loads of a vehicle crossing a hump (CSV, plot)",
                       description="Axle contact forces of one vehicle crossing one hump. CSV"
                       f" columns {', '.join(CSV_COLUMNS)}: per axle, both wheels together.")
    add_scenario_arguments(p)
    p.add_argument("--duration-s", type=float, default=5.0, help="record length in s (5)")
    p.add_argument("--dt-s", type=float, default=0.005, help="output time step in s (0.005)")
    p.add_argument("--integrator", default=DEFAULT_INTEGRATOR, choices=INTEGRATORS,
                   help=f"the vehicle's time integrator ({DEFAULT_INTEGRATOR}; dop853: the "
                        "default up to 0.3.0)")
    p.add_argument("--out", type=Path, default=None, help="CSV file (default: stdout)")
    p.add_argument("--plot", type=Path, default=None, help="PNG of forces and profile")
    p.set_defaults(func=run_loads)
