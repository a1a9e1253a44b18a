"""``highfi run``: the full solver for one scenario (result document, CSV, plots)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from highfi.cli_loads import add_scenario_arguments, hump_from_args
from highfi.errors import check_range
from highfi.vehicle import DEFAULT_INTEGRATOR, INTEGRATORS


def scenario_from_args(args: argparse.Namespace):
    from highfi.scenario import Scenario

    speed_kmh = check_range("--speed-kmh", args.speed_kmh, 1.8, 144.0, "km/h")
    check_range("--tyre-factor", args.tyre_factor, 0.1, 20.0, "(-)")
    return Scenario(hump_from_args(args), speed_kmh / 3.6, args.tyre_factor, args.vehicle,
                    soil_id(args.soil), args.contact)


def soil_id(value: str) -> str:
    """A ``--soil`` value: a soil id, or a soil TOML file (its id)."""
    if str(value).endswith(".toml"):
        from highfi.soil import load_soil

        return load_soil(Path(value)).id
    return value


def _check_out_file(flag: str, path: str | None) -> None:
    """Refuse, before any work, an output file whose directory does not exist."""
    if path:
        parent = Path(path).parent
        if not parent.is_dir():
            from highfi.errors import InputError

            raise InputError(f"{flag} = {path!r}: the directory {str(parent)!r} does not exist")


def result_csv(result) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    comps = ("x", "y", "z", "max")
    w.writerow(["distance_m", *[f"ppv_{c}_mm_s" for c in comps],
                *[f"kbf_max_{c}_mm_s" for c in comps]])
    for i, d in enumerate(result.distances_m):
        w.writerow([f"{d:g}", *[f"{1e3 * result.ppv_m_s[c][i]:.6g}" for c in comps],
                    *[f"{1e3 * result.kbf_max_m_s[c][i]:.6g}" for c in comps]])
    return buf.getvalue()


def run_run(args: argparse.Namespace) -> int:
    from highfi.cli_ground import _tqdm_progress
    from highfi.pipeline import run
    from highfi.plots import plot_histories, plot_indicators

    scenario = scenario_from_args(args)
    for flag, path in (("--csv", args.csv), ("--plot", args.plot), ("--history-plot",
                       args.history_plot if args.history is not None else None)):
        _check_out_file(flag, path)
    hist = None if args.history is None else [args.history]
    progress = _tqdm_progress("direct FE run") if args.method == "direct" else None
    result = run(scenario, args.method, histories_at_m=hist, progress=progress,
                 spreading=args.spreading, integrator=args.integrator)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    if args.csv:
        Path(args.csv).write_text(result_csv(result))
        print(f"wrote {args.csv}", file=sys.stderr)
    if args.plot:
        s = scenario.to_dict()
        title = (f"{s['vehicle']}, {s['shape']} {s['height_mm']:g} mm x {s['length_m']:g} m,"
                 f" {s['speed_kmh']:g} km/h, tyre x{s['tyre_factor']:g}, soil {s['soil']}"
                 f" ({result.source})")
        plot_indicators(args.plot, [result], [result.source], title=title)
        print(f"wrote {args.plot}", file=sys.stderr)
    if hist is not None:
        h = result.histories
        plot_histories(args.history_plot, h.t_s, h.velocity_m_s[:, 0], float(h.distances_m[0]),
                       title=f"free-field velocity at {h.distances_m[0]:g} m ({result.source})")
        print(f"wrote {args.history_plot}", file=sys.stderr)
    if not (args.json or args.csv or args.plot):
        sys.stdout.write(result_csv(result))
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="full-solver PPV and KB_F,max versus distance",
                       description="Vehicle loads -> ground (Green's functions or direct FE)"
                       " -> 0.5 Hz high-pass -> PPV and KB_F,max at 2-24 m.")
    add_scenario_arguments(p)
    p.add_argument("--soil", default="ducarne2017",
                   help="soil id with stored Green's functions, or its soil TOML file "
                        "(default ducarne2017)")
    p.add_argument("--method", default="green", choices=("green", "direct"),
                   help="green (superposition, default) or direct (FE reference, slow)")
    p.add_argument("--spreading", default="cubic", choices=("cubic", "linear"),
                   help="how an axle load is spread on the path nodes: cubic (Keys' kernel, "
                        "from 0.3.0) or linear (the shape functions, 0.2.0 and earlier)")
    p.add_argument("--integrator", default=DEFAULT_INTEGRATOR, choices=INTEGRATORS,
                   help="the vehicle's time integrator: foh (exact for the piecewise-linear "
                        "model, default from 0.4.0) or dop853 (adaptive Runge-Kutta, the "
                        "default up to 0.3.0)")
    p.add_argument("--json", action="store_true", help="print the result document (JSON)")
    p.add_argument("--csv", default=None, help="write the indicators table (mm/s) to CSV")
    p.add_argument("--plot", default=None, help="PNG of PPV and KB_F,max versus distance")
    p.add_argument("--history", type=float, default=None, metavar="DIST",
                   help="velocity histories and spectra at this distance (m)")
    p.add_argument("--history-plot", default="history.png",
                   help="PNG file of --history (default history.png)")
    p.set_defaults(func=run_run)
    add_reproduce_parser(sub)


def run_reproduce(args: argparse.Namespace) -> int:
    from highfi.reproduce import reproduce, write_report

    notes = Path(args.notes).read_text() if args.notes and Path(args.notes).is_file() else ""
    if args.notes and args.doc and not notes:
        print(f"highfi reproduce: note: --notes {args.notes!r} not found here; the report "
              "will have no explanations of the differences (run at the repository's root, "
              "or give --notes)", file=sys.stderr)
    data = reproduce(args.out, args.soil,
                     progress=lambda name: print(f"  {name}", file=sys.stderr))
    if args.doc:
        write_report(data, args.out, args.doc, notes)
    for f in data["findings"]:
        mark = "agrees" if f["agrees"] else "DIFFERS"
        print(f"[{mark}] {f['seed']}: {f['measured']}")
    print(f"wrote figures and findings to {args.out}" + (f", report {args.doc}" if args.doc
                                                        else ""), file=sys.stderr)
    return 0


def add_reproduce_parser(sub) -> None:
    p = sub.add_parser("reproduce", help="regenerate the seed paper's figures and findings",
                       description="Figs. 8-14 of the seed and its findings as measured "
                       "ratios, with the full solver (Green's-function path).")
    p.add_argument("--out", default="docs/reproduction",
                   help="figure directory, relative to where it runs (default "
                        "docs/reproduction: run it at the repository's root to update the "
                        "shipped report)")
    p.add_argument("--doc", default="docs/reproduction.md",
                   help="markdown report ('' = none; default docs/reproduction.md)")
    p.add_argument("--notes", default="docs/reproduction_notes.md",
                   help="markdown appended after the table (explanations of differences; "
                        "default docs/reproduction_notes.md)")
    p.add_argument("--soil", default="ducarne2017", help="soil id with Green's functions")
    p.set_defaults(func=run_reproduce)
