"""Benchmark: surrogate prediction, one scenario and batched (DESIGN.md section 7).

Run: python benchmarks/bench_surrogate.py [--model SOIL_ID_OR_DIR] [--repeat N] [--batch N]
                                         [--threads T] [--hidden 256,256,256,256]
                                         [--members M] [--features physics|modal]
                                         [--heads component] [--trunk-layers K]
                                         [--against SOIL_ID_OR_DIR]

Prints the median wall time of ``model.predict([scenario])`` (all 23 distances, PPV and
KB_F,max, x/y/z/max, domain check and uncertainty, Result objects built) and the
throughput of ``model.predict(list of N scenarios)`` and of the array path
``model.predict_arrays`` (no Result objects). For one scenario it also alternates, call by
call, the default pass (the network in numpy up to ``surrogate.predict.NUMPY_ROWS`` rows)
with the network in torch, and prints their ratio. Targets: <= 1 ms for one scenario,
>= 20,000 scenarios/s batched. Without a registered model it times an untrained ensemble
of the default architecture (the cost does not depend on the weights); ``--hidden`` (and
``--members``) time an untrained ensemble of another architecture, to see what a wider
or deeper one would cost before training it, ``--features`` one of another input
feature set (with the default widths unless ``--hidden`` is given), ``--heads component``
(and ``--trunk-layers``) one with a head each for x, y and z on a shared trunk. For a
checkpoint with a residual correction (``surrogate correct``) it also alternates batched
calls with and without it, and times one scenario's lookup (of an ensemble per shape,
``surrogate experts``: every shape's correction on or off together). ``--against`` alternates, call
by call, one scenario and the batch with another checkpoint (each as served, its correction
included) and prints the ratios: what replacing one registered model by another costs,
measured in one run on a noisy host.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from _common import median_time  # benchmarks/ sibling module

from highfi.scenario import Scenario
from surrogate import domain
from surrogate.cli import hidden_widths
from surrogate.config import FEATURE_SETS, NETWORK_HEADS, TrainConfig
from surrogate.dataset import design


def untrained(config: TrainConfig):
    from surrogate.model import Ensemble
    from surrogate.predict import SurrogateModel

    torch.manual_seed(0)
    meta = {"soil": "ducarne2017", "bounds": domain.bounds_to_json(domain.BOUNDS),
            "spread_threshold": 1.0}
    return SurrogateModel(Ensemble(config.model_config), meta)


def get_model(spec: str | None):
    from surrogate.predict import load_model

    if spec is not None:
        return load_model(spec), spec
    try:
        return load_model("ducarne2017"), "ducarne2017 (registered)"
    except ValueError:
        return untrained(TrainConfig()), "untrained ensemble, default architecture"


def alternate(calls: dict, repeat: int) -> dict[str, float]:
    """Median times (s) of each named call, the calls alternated one by one (after one
    untimed call each): their ratios hold on a noisy host, the times alone do not."""
    for call in calls.values():
        call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeat):
        for name, call in calls.items():
            t0 = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def alternated(model, scenarios, repeat: int) -> tuple[float, float]:
    """Median times (s) of ``model.predict(scenarios)`` with the default NUMPY_ROWS and with
    NUMPY_ROWS = 0 (every pass in torch), alternated call by call."""
    import surrogate.predict as predict_module

    default = predict_module.NUMPY_ROWS

    def with_rows(rows: int):
        def call() -> None:
            predict_module.NUMPY_ROWS = rows
            try:
                model.predict(scenarios)
            finally:
                predict_module.NUMPY_ROWS = default
        return call

    t = alternate({"numpy": with_rows(default), "torch": with_rows(0)}, repeat)
    return t["numpy"], t["torch"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="soil id or checkpoint directory")
    p.add_argument("--repeat", type=int, default=200)
    p.add_argument("--batch", type=int, default=20_000)
    p.add_argument("--threads", type=int, default=None, help="process torch threads")
    p.add_argument("--hidden", type=hidden_widths, default=None,
                   help="time an untrained ensemble of these layer widths instead")
    p.add_argument("--members", type=int, default=None,
                   help=f"members of the --hidden ensemble ({TrainConfig().n_members})")
    p.add_argument("--features", choices=FEATURE_SETS, default=None,
                   help="time an untrained ensemble of this input feature set instead")
    p.add_argument("--heads", choices=NETWORK_HEADS, default=None,
                   help="time an untrained ensemble with these heads (x, y, z outputs only)")
    p.add_argument("--trunk-layers", type=int, default=None,
                   help="hidden layers the --heads share (all but the last two)")
    p.add_argument("--against", default=None, metavar="SOIL_ID_OR_DIR",
                   help="another checkpoint, alternated call by call with the model")
    args = p.parse_args()
    if args.members is not None and not args.hidden:
        p.error("--members applies to the --hidden ensemble; give --hidden too")
    untrained_spec = args.hidden or args.features or args.heads
    if args.model is not None and untrained_spec:
        p.error("--model times a trained checkpoint; --hidden, --features and --heads an "
                "untrained ensemble: give one or the other")
    if args.threads:
        torch.set_num_threads(args.threads)
    if untrained_spec:
        d = TrainConfig()
        heads = args.heads or d.heads
        cfg = TrainConfig(hidden=args.hidden or d.hidden, n_members=args.members or d.n_members,
                          features=args.features or d.features, heads=heads,
                          trunk_layers=args.trunk_layers,
                          outputs="components" if heads != "none" else d.outputs)
        model, what = untrained(cfg), "untrained"
    else:
        model, what = get_model(args.model)
    cfg = model.ensemble.config
    print(f"model: {what}; {cfg.n_members} members x hidden {list(cfg.hidden)}, "
          f"features {cfg.features!r} ({cfg.n_features}), heads {cfg.heads!r}"
          f"{'' if cfg.trunk_layers is None else f' on {cfg.trunk_layers} shared layers'}; "
          f"prediction threads {model.threads} (process: {torch.get_num_threads()})")
    one = [Scenario.from_dict({"shape": "flat-top", "height_mm": 54, "length_m": 1.7,
                               "speed_kmh": 30})]
    t1 = median_time(lambda: model.predict(one), args.repeat)
    print(f"single scenario, predict([s]):       {1e3 * t1:8.3f} ms   (target <= 1 ms)")
    # the same call with the network in torch (as for more than NUMPY_ROWS rows), the two
    # alternated call by call: their ratio holds on a noisy host, the times alone do not
    t_np, t_torch = alternated(model, one, args.repeat)
    print(f"  alternated: network in numpy {1e3 * t_np:.3f} ms, in torch "
          f"{1e3 * t_torch:.3f} ms (ratio {t_np / t_torch:.2f})")
    many = design(args.batch, seed=1)
    shape_idx, cont = domain.scenario_inputs(many)
    reps = max(3, args.repeat // 40)
    tb = median_time(lambda: model.predict(many), reps)
    ta = median_time(lambda: model.predict_arrays(shape_idx, cont), reps)
    print(f"batch of {args.batch}, predict(list):   {args.batch / tb:10.0f} scenarios/s "
          f"({1e3 * tb:.0f} ms; target >= 20,000/s)")
    print(f"batch of {args.batch}, predict_arrays:  {args.batch / ta:10.0f} scenarios/s "
          f"({1e3 * ta:.0f} ms)")
    # an ensemble per shape (surrogate experts) serves each shape with a model of its own
    subs = list(getattr(model, "experts", {}).values()) or [model]
    if any(m.correction is not None for m in subs):
        # what the residual correction (surrogate/correct.py) costs: the same calls with and
        # without it, alternated
        # (its lookup in a thread beside the network's passes, the default, or after them)
        corrs = [m.correction for m in subs]
        variants = {"with (lookup beside the passes)": (True, True),
                    "with (lookup after them)": (True, False), "without": (False, True)}
        times = {name: [] for name in variants}
        try:
            for _ in range(reps):
                for name, (use, background) in variants.items():
                    for m, c in zip(subs, corrs, strict=True):
                        m.correction = c if use else None
                        m.background_correction = background
                    times[name].append(median_time(lambda: model.predict(many), 1))
        finally:
            for m, c in zip(subs, corrs, strict=True):
                m.correction, m.background_correction = c, True
        base = statistics.median(times["without"])
        corr = next(c for c in corrs if c is not None)
        print(f"  residual correction (k = {corr.config.k}), predict(list) alternated:")
        for name, ts in times.items():
            t = statistics.median(ts)
            print(f"    {name:32s} {args.batch / t:8.0f} scenarios/s (time x {t / base:.2f})")
        s1, c1 = domain.scenario_inputs(one)
        if subs[0].correction is not None:   # the flat-top scenario's (first shape's) lookup
            t_one = median_time(lambda: subs[0].correction(s1, c1), args.repeat)
            print(f"  one scenario's lookup: {1e3 * t_one:.3f} ms")
    if args.against is not None:
        from surrogate.predict import load_model

        other = load_model(args.against)
        ocfg = other.ensemble.config
        print(f"against {args.against}: {ocfg.n_members} members x hidden {list(ocfg.hidden)}, "
              f"heads {ocfg.heads!r}, correction {other.correction is not None}; "
              "alternated call by call:")
        pair = {"model": model, "against": other}
        for label, scen, n in (("single scenario", one, args.repeat),
                               (f"batch of {args.batch}", many, reps)):
            t = alternate({name: (lambda m=m, scen=scen: m.predict(scen))
                           for name, m in pair.items()}, n)
            rate = (f"{1e3 * t['model']:.3f} ms against {1e3 * t['against']:.3f} ms"
                    if len(scen) == 1 else
                    f"{len(scen) / t['model']:.0f} against {len(scen) / t['against']:.0f} "
                    "scenarios/s")
            print(f"  {label:22s} {rate} (time x {t['model'] / t['against']:.2f})")


if __name__ == "__main__":
    main()
