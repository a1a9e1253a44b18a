"""Command line: ``surrogate dataset | train | predict | evaluate | calibrate | pool |
correct | experts | retrain``.

Units people use at this edge (mm, km/h, mm/s). Bad input exits with status 2 and a
one-line message naming the parameter, its value, the allowed range and the unit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from highfi.cli import Parser, run_command
from highfi.cli_run import soil_id
from highfi.errors import InputError, check_range

RUNNERS = ("highfi", "highfi-foh", "highfi-dop853", "toy")


def hidden_widths(text: str) -> tuple[int, ...]:
    """The argparse type of ``--hidden``: "128,128,128" -> (128, 128, 128)."""
    try:
        h = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--hidden = {text!r}: expected comma-separated "
                                         "layer widths, e.g. 128,128,128") from None
    if not h or min(h) < 1:
        raise argparse.ArgumentTypeError(f"--hidden = {text!r}: widths must be >= 1")
    return h


def _runner(name: str):
    if name == "toy":
        from surrogate.toy import ToyRunner

        return ToyRunner()
    if name in ("highfi-foh", "highfi-dop853"):
        from surrogate.dataset import HighfiRunner

        return HighfiRunner(integrator=name.removeprefix("highfi-"))
    return None  # the full solver with the default integrator (foh from 0.4.0)


def _add_generation(p) -> None:
    p.add_argument("--n", type=int, default=4000,
                   help="number of scenarios (4000); a larger n on an existing Sobol set "
                        "keeps its scenarios and adds the next ones of the sequence")
    p.add_argument("--seed", type=int, default=0, help="design seed (0)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    p.add_argument("--backend", choices=("loky", "dask"), default="loky",
                   help="loky: local processes; dask: a distributed cluster (joblib backend)")
    p.add_argument("--scheduler", default=None,
                   help="dask scheduler address, e.g. tcp://10.0.0.5:8786 (default: a local"
                        " cluster of --jobs workers)")
    p.add_argument("--runner", choices=RUNNERS, default="highfi",
                   help="highfi: the full solver with its default vehicle integrator (foh "
                        "from 0.4.0, the default); highfi-foh: the same, named; "
                        "highfi-dop853: the full solver with DOP853, the default up to 0.3.0 "
                        "(about 3 times slower; a set of its own); toy: the synthetic test model")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_training(p) -> None:
    from surrogate.config import (
        FEATURE_SETS,
        FINETUNE_BATCH_SIZE,
        FINETUNE_EPOCHS,
        FINETUNE_LR,
        LOSSES,
        NETWORK_HEADS,
        NETWORK_OUTPUTS,
        TrainConfig,
    )

    d = TrainConfig()
    p.add_argument("--hidden", type=hidden_widths, default=d.hidden,
                   help=f"hidden layer widths ({','.join(map(str, d.hidden))})")
    p.add_argument("--members", type=int, default=d.n_members,
                   help=f"ensemble size ({d.n_members})")
    p.add_argument("--epochs", type=int, default=None,
                   help=f"maximum epochs ({d.max_epochs}; retrain with --base: "
                   f"{FINETUNE_EPOCHS})")
    p.add_argument("--patience", type=int, default=d.patience,
                   help=f"early-stopping patience in epochs ({d.patience})")
    p.add_argument("--loss", choices=LOSSES, default=d.loss,
                   help=f"training loss on the ln indicators ({d.loss}: mean absolute error, "
                   "aims at the median; mse: mean squared standardised error; l1-tail: "
                   "l1 plus --tail-weight x the mean of each output's largest "
                   "--tail-fraction of a minibatch's errors, aims at the p95 too)")
    p.add_argument("--tail-fraction", type=float, default=None,
                   help=f"l1-tail only: the share of a minibatch's rows in each output's "
                   f"tail term ({d.tail_fraction:g})")
    p.add_argument("--tail-weight", type=float, default=None,
                   help=f"l1-tail only: the weight of the tail term ({d.tail_weight:g})")
    p.add_argument("--features", choices=FEATURE_SETS, default=d.features,
                   help=f"input features ({d.features}; modal: with the modal phase features "
                   "of the truck, which paid on 131,072 scenarios and over-fitted on 4,000; "
                   "modal-kinks: those of the lags between the kinks a row's shape has, the "
                   "others 0)")
    p.add_argument("--outputs", choices=NETWORK_OUTPUTS, default=d.outputs,
                   help=f"what the network predicts ({d.outputs}: all 184 outputs; "
                   "components: the 138 x, y, z ones, and no 'max' of its own; the "
                   "prediction's 'max' is the largest component either way)")
    p.add_argument("--heads", choices=NETWORK_HEADS, default=d.heads,
                   help=f"heads of their own ({d.heads}; component: the first --trunk-layers "
                   "hidden layers shared, the others and the output layer one head each for "
                   "x, y and z; needs --outputs components)")
    p.add_argument("--trunk-layers", type=int, default=None,
                   help="hidden layers shared by the heads (default: all but the last two)")
    p.add_argument("--batch-size", type=int, default=None,
                   help=f"minibatch size ({d.batch_size}; retrain with --base: "
                   f"{FINETUNE_BATCH_SIZE})")
    p.add_argument("--lr", type=float, default=None,
                   help=f"Adam learning rate ({d.lr:g}; retrain with --base: {FINETUNE_LR:g})")
    p.add_argument("--train-seed", type=int, default=d.seed,
                   help=f"seed of the split and of the initialisation ({d.seed})")
    p.add_argument("--init-seed", type=int, default=None,
                   help="seed of the initial weights and batch order only (default: "
                   "--train-seed): other members on the same split, to pool with "
                   "surrogate pool")
    p.add_argument("--threads", type=int, default=d.threads,
                   help=f"torch threads while training ({d.threads})")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="wall-time cap of the training (default: none)")


def _train_config(args, *, fine_tuning: bool = False):
    """The TrainConfig of the training flags; ``fine_tuning`` (retrain --base): the
    epochs, lr and batch size not given are the fine-tuning's defaults."""
    from surrogate.config import (
        FINETUNE_BATCH_SIZE,
        FINETUNE_EPOCHS,
        FINETUNE_LR,
        TrainConfig,
    )

    d = TrainConfig()

    def given(value, default, fine_tuning_default):   # a flag left out: its default
        if value is not None:
            return value
        return fine_tuning_default if fine_tuning else default

    epochs = given(args.epochs, d.max_epochs, FINETUNE_EPOCHS)
    lr = given(args.lr, d.lr, FINETUNE_LR)
    batch_size = given(args.batch_size, d.batch_size, FINETUNE_BATCH_SIZE)
    check_range("--members", args.members, 1, 100, "(-)")
    check_range("--epochs", epochs, 1, 1e7, "epochs")
    check_range("--patience", args.patience, 1, 1e7, "epochs")
    check_range("--batch-size", batch_size, 1, 1e6, "rows")
    check_range("--lr", lr, 0, 1, "(-)", lo_open=True)
    check_range("--threads", args.threads, 1, 256, "threads")
    tail = {}
    for flag, key, value, (lo, hi, lo_open) in (
            ("--tail-fraction", "tail_fraction", args.tail_fraction, (0, 1, True)),
            ("--tail-weight", "tail_weight", args.tail_weight, (0, 1e3, False))):
        if value is None:
            tail[key] = getattr(d, key)
            continue
        if args.loss != "l1-tail":
            raise InputError(f"{flag} = {value:g} is given with --loss {args.loss}; it is "
                             "used by --loss l1-tail only")
        tail[key] = check_range(flag, value, lo, hi, "(-)", lo_open=lo_open)
    return TrainConfig(hidden=args.hidden, n_members=args.members, max_epochs=epochs,
                       patience=args.patience, batch_size=batch_size, lr=lr,
                       loss=args.loss, **tail, features=args.features,
                       outputs=args.outputs,
                       heads=args.heads, trunk_layers=args.trunk_layers,
                       seed=args.train_seed, init_seed=args.init_seed, threads=args.threads,
                       shape=getattr(args, "shape", None),
                       max_seconds=None if args.max_minutes is None else 60 * check_range(
                           "--max-minutes", args.max_minutes, 0, 1e6, "min", lo_open=True))


# ------------------------------------------------------------------------- commands

def cmd_dataset(args) -> int:
    from surrogate.dataset import generate, load_dataset

    out = generate(args.out, soil=args.soil, n=args.n, seed=args.seed, jobs=args.jobs,
                   backend=args.backend, scheduler=args.scheduler, runner=_runner(args.runner),
                   progress=not args.quiet, shard_size=args.shard_size, method=args.method,
                   reuse=args.reuse)
    df = load_dataset(out)
    print(f"wrote {len(df)} scenarios to {out}", file=sys.stderr)
    reused = df.attrs["manifest"].get("reused")
    if args.reuse is not None and reused:
        print(f"copied {reused['n_copied']} rows of {reused['from']} (code version "
              f"{reused['from_code_version']}), ran {reused['n_run_again']} again: "
              f"{reused['rule']}", file=sys.stderr)
    return 0


def cmd_train(args) -> int:
    from surrogate.train import epoch_bar, state_epoch, train_dir, training_state_path

    if args.init_from is None:
        config = _train_config(args)
    else:
        config = _fine_tuning_config(args)
    state = training_state_path(args.out)

    def resuming(done: int) -> None:   # once the state's settings and rows are checked
        print(f"resuming the training from the end of epoch {done} ({state}; --restart to "
              "start from epoch 1)", file=sys.stderr)

    bar = None if args.quiet else epoch_bar(config.max_epochs)
    try:
        out = train_dir(args.data, args.out, config, weights_format=args.weights_format,
                        progress=bar, column_weights_from=args.column_weights_from,
                        restart=args.restart, on_resume=resuming)
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
            bar = None
        done = state_epoch(state)
        if done is not None:
            print(f"training state kept at the end of epoch {done} in {state}; run the "
                  "same command again to go on", file=sys.stderr)
        raise
    finally:
        if bar is not None:
            bar.close()
    meta = json.loads((Path(out) / "meta.json").read_text())
    t = meta["metrics"]["test"]
    if t:
        print(f"test split ({t['n_scenarios']} scenarios): median relative error "
              f"{100 * t['overall_median']:.2f} %, worst median {100 * t['worst_median']:.2f} "
              f"%, worst p95 {100 * t['worst_p95']:.2f} % (target 1.5 % / 5 %)",
              file=sys.stderr)
    h = meta["history"]
    print(f"wrote {out} ({h['epochs']} epochs, stopped by {h['stopped_by']}, "
          f"{h['seconds']:.0f} s)", file=sys.stderr)
    return 0


SCENARIO_FLAGS = ("shape", "height_mm", "length_m", "profile_csv", "speed_kmh", "tyre_factor",
                  "vehicle", "contact")


def cmd_predict(args) -> int:
    from highfi.cli_loads import hump_from_args
    from highfi.scenario import Scenario
    from surrogate.predict import interval_suffix

    if args.scenarios_csv is not None:
        return _predict_many(args)
    many = [f for f, on in (("--out", args.out is not None), ("--jobs", args.jobs != 1),
                            ("--surrogate-only", args.surrogate_only),
                            ("--full-solver-only", args.full_solver_only)) if on]
    if many:
        raise InputError(f"{many[0]} goes with --scenarios-csv (many scenarios); for one "
                         "scenario, --json prints its result document (and `highfi run` "
                         "gives the full solver's)")

    speed_kmh = check_range("--speed-kmh", args.speed_kmh, 1.8, 144.0, "km/h")
    tyre = check_range("--tyre-factor", args.tyre_factor, 0.1, 20.0, "(-)")
    model = _model(args, soil_id(args.soil or DEFAULT_SOIL))
    scenario = Scenario(hump_from_args(args), speed_kmh / 3.6, tyre, vehicle=args.vehicle,
                        soil=model.soil, contact=args.contact)
    results, pred = model.predict_with_arrays([scenario])
    result = results[0]
    if not result.in_domain:
        why = "; ".join(model.domain_report(scenario)) or "outside the domain of validity"
        print(f"surrogate predict: warning: {why}; use the full solver (highfi run) for this "
              "scenario", file=sys.stderr)
    elif not model.answered(pred)[0]:   # outside the model's accuracy gate (surrogate gate)
        print(f"surrogate predict: note: the {model.gate.score} "
              f"{float(model.gate.score_of(pred)[0]):.3g} is above the accuracy gate's "
              f"{model.gate.threshold:.3g}: here the surrogate may miss its accuracy target "
              f"(median {100 * model.gate.median:g} %, p95 {100 * model.gate.p95:g} % per "
              "cell); the full solver (highfi run) gives the reference", file=sys.stderr)
    doc = result.to_dict()
    if args.json:
        print(json.dumps(doc))
        return 0
    print(f"surrogate of soil {model.soil}: {json.dumps(doc['scenario'])}")
    unc = doc["uncertainty"]
    pct = interval_suffix(model.interval_level)
    ppv_iv, kbf_iv = unc.get(f"ppv_rel_{pct}"), unc.get(f"kbf_max_rel_{pct}")
    head = f"{'d [m]':>6} {'PPV max [mm/s]':>15} {'KB_F,max [mm/s]':>16}"
    if ppv_iv is None:   # a checkpoint without a calibrated interval: the raw spread
        print(head + f" {'spread':>7}")
        for i, d in enumerate(doc["distances_m"]):
            print(f"{d:6.0f} {doc['ppv_mm_s']['max'][i]:15.4g} "
                  f"{doc['kbf_max_mm_s']['max'][i]:16.4g} {unc['ppv_rel'][i]:7.3f}")
    else:
        print(head + f" {'PPV ' + pct + ' % interval':>20} {'KB_F,max ' + pct + ' % interval':>24}")
        for i, d in enumerate(doc["distances_m"]):
            p, k = doc["ppv_mm_s"]["max"][i], doc["kbf_max_mm_s"]["max"][i]
            a, b = math.exp(ppv_iv[i]), math.exp(kbf_iv[i])
            print(f"{d:6.0f} {p:15.4g} {k:16.4g} {f'{p / a:.4g}-{p * a:.4g}':>20} "
                  f"{f'{k / b:.4g}-{k * b:.4g}':>24}")
    print(f"in_domain: {str(doc['in_domain']).lower()}")
    return 0


DEFAULT_SOIL = "ducarne2017"


def _model(args, soil: str, how: str = "--soil"):
    """``--model``, or the registered surrogate of ``soil`` (named by ``how``);
    :class:`InputError` naming it and the registered soils if there is none."""
    from surrogate.paths import models_dir
    from surrogate.predict import load_model

    if args.model is not None:
        model = load_model(args.model)
        if args.soil is not None and soil_id(args.soil) != model.soil:
            raise InputError(f"--soil = {args.soil!r}, but --model {str(args.model)!r} is the "
                             f"surrogate of soil {model.soil!r}; give one of them")
        return model
    if not (models_dir() / soil).is_dir():
        have = sorted(p.name for p in models_dir().glob("*") if p.is_dir()) \
            if models_dir().is_dir() else []
        raise InputError(f"{how}: soil {soil!r} has no registered surrogate (expected "
                         f"{models_dir() / soil}); registered: {', '.join(have) or 'none'}. "
                         "Make one with `surrogate retrain --soil site.toml`, or run the full "
                         "solver (`highfi run --soil ...`)")
    return load_model(soil)


def _list_soil(args, text: str, path, model=None) -> tuple[str, str]:
    """The one soil a list of scenarios is answered for: ``model``'s (that of --model),
    ``--soil``, or the one its soil column names (default ducarne2017), and where it comes
    from. :class:`InputError` for a list whose soil column names another soil (at its
    first such line) or several."""
    from surrogate.serve import csv_soils

    column = csv_soils(text) or []
    if model is not None:
        soil, how = model.soil, "--model's soil"
    elif args.soil is not None:
        soil, how = soil_id(args.soil), "--soil"
    else:
        named = sorted({v for _, v in column if v})
        if len(named) > 1:
            raise InputError(f"{path}: its soil column names {', '.join(named)}; one soil "
                             "per list (split the file)")
        soil, how = ((named[0], f"{path}: its soil column") if named
                     else (DEFAULT_SOIL, "the default soil"))
    for line, v in column:
        if v and v != soil:
            fix = ("a list of that soil needs that soil's model" if model is not None
                   else f"give --soil {v} for a list of that soil")
            raise InputError(f"{path}, line {line}: soil = {v!r} in its soil column, but "
                             f"the list is answered for soil {soil!r} ({how}); one soil per "
                             f"list ({fix})")
    return soil, how


def _predict_many(args) -> int:
    """``surrogate predict --scenarios-csv FILE``: every row, answered as the app answers
    (surrogate.serve), written to --out (.csv: one row per scenario and distance; .json: a
    list of result documents) or, without --out, printed as CSV."""
    import time

    import numpy as np

    from surrogate.serve import (
        fill_from_full_solver,
        read_text_file,
        results_table,
        scenarios_from_csv_text,
        serve,
    )

    given = [f"--{k.replace('_', '-')}" for k in SCENARIO_FLAGS
             if getattr(args, k) != args.scenario_defaults[k]]
    if given:
        raise InputError(f"{', '.join(given)}: the scenarios come from --scenarios-csv; put "
                         "these values in its columns instead")
    out = args.out
    if out is not None and out.suffix not in (".csv", ".json"):
        raise InputError(f"--out = {str(out)!r}: allowed suffixes .csv (a table) and .json "
                         "(result documents)")
    if out is not None and not out.parent.is_dir():
        raise InputError(f"--out = {str(out)!r}: the directory {str(out.parent)!r} does not "
                         "exist")
    if args.surrogate_only and args.full_solver_only:
        raise InputError("--surrogate-only and --full-solver-only: give one of them")
    if args.full_solver_only and args.model is not None:
        raise InputError("--full-solver-only uses no surrogate: leave out --model (the soil "
                         "is --soil)")
    text = read_text_file(args.scenarios_csv, "--scenarios-csv")
    model = _model(args, "") if args.model is not None else None   # loaded once
    soil, how = _list_soil(args, text, args.scenarios_csv, model)
    if model is None and not args.full_solver_only:
        model = _model(args, soil, how)
    scenarios = scenarios_from_csv_text(text, soil, name=str(args.scenarios_csv))
    checkpoint = None if out is None else out.with_name(out.name + ".partial.jsonl")
    t0 = time.perf_counter()
    if model is None:
        results = serve(None, scenarios, checkpoint=checkpoint, jobs=args.jobs, progress=True)
        answered = None
    else:
        results, pred = model.predict_with_arrays(scenarios)
        answered = model.answered(pred)
    if model is not None and not args.surrogate_only:
        try:   # the prediction above decides: the list is not predicted again
            results = fill_from_full_solver(results, scenarios, np.flatnonzero(~answered),
                                            soil, checkpoint=checkpoint, jobs=args.jobs)
        except InputError as exc:
            raise InputError(f"{exc}; or give --surrogate-only to answer every row from the "
                             "surrogate") from None
    n_full = sum(r.source != "surrogate" for r in results)
    table = results_table(results, answered)
    if out is None:
        table.to_csv(sys.stdout, index=False)
    elif out.suffix == ".csv":
        _write_text(out, table.to_csv(index=False))
    else:
        _write_text(out, json.dumps([r.to_dict() for r in results], indent=1) + "\n")
    if checkpoint is not None:
        checkpoint.unlink(missing_ok=True)
    n = len(scenarios)
    what = ("" if args.surrogate_only else f", {n_full} by the full solver" + (
        "" if model is None else " (outside the surrogate's domain or accuracy gate)"))
    print(f"surrogate predict: {n} scenario{'s' * (n != 1)} of soil {soil}: {n - n_full} "
          f"answered by the surrogate{what}, in {time.perf_counter() - t0:.1f} s"
          + ("" if out is None else f"; written to {out}"), file=sys.stderr)
    if args.surrogate_only and not answered.all():
        print(f"surrogate predict: note: for {int((~answered).sum())} of them the surrogate "
              "may miss its accuracy target (column answered = False); without "
              "--surrogate-only the full solver answers those", file=sys.stderr)
    return 0


def _write_text(path: Path, text: str) -> None:
    from surrogate.dataset import _atomic_write_bytes

    _atomic_write_bytes(path, lambda p: p.write_text(text, encoding="utf-8"))


def cmd_evaluate(args) -> int:
    from surrogate.evaluate import evaluate

    baselines = ("knn",) if args.no_gp else ("knn", "gp")
    evaluate(args.model, args.data, args.out, baselines=baselines,
             gp_max_train=args.gp_max_train)
    return 0


def cmd_calibrate(args) -> int:
    from surrogate.train import calibrate_dir

    calibrate_dir(args.model, args.data, args.level)
    return 0


def cmd_gate(args) -> int:
    from surrogate.gate import gate_dir

    gate_dir(args.model, args.data, median_pct=args.median_pct, p95_pct=args.p95_pct)
    return 0


def cmd_pool(args) -> int:
    from surrogate.pool import pool_dir

    pool_dir(args.models, args.data, args.out)
    return 0


def cmd_experts(args) -> int:
    from surrogate.experts import experts_dir

    experts_dir(args.models, args.data, args.out)
    return 0


def cmd_correct(args) -> int:
    from surrogate.correct import CorrectionConfig, correct_dir

    given = {}
    if args.k is not None:
        given["k"] = args.k
    if args.scales is not None:
        try:
            given["scales"] = tuple(float(v) for v in args.scales.split(","))
        except ValueError:
            raise InputError(f"--scales = {args.scales!r}: give four numbers separated by "
                             "commas (height, length, speed, tyre factor)") from None
    correct_dir(args.model, args.data, args.out, CorrectionConfig(**given),
                remove=args.remove)
    return 0


# the training flags a fine-tuning takes from its base model (retrain --base, train
# --init-from)
_ARCHITECTURE_FLAGS = {"hidden": "--hidden", "n_members": "--members",
                       "features": "--features", "outputs": "--outputs", "heads": "--heads",
                       "trunk_layers": "--trunk-layers", "loss": "--loss",
                       "tail_fraction": "--tail-fraction", "tail_weight": "--tail-weight",
                       "patience": "--patience", "init_seed": "--init-seed"}


def _refuse_architecture_flags(config, how: str, way_out: str) -> None:
    """Refuse training flags a fine-tuning (``how``) does not use: they differ from the
    defaults in ``config``, the TrainConfig of the flags."""
    from surrogate.config import TrainConfig

    d = TrainConfig()
    given = [flag for key, flag in _ARCHITECTURE_FLAGS.items()
             if getattr(config, key) != getattr(d, key)]
    if given:
        raise InputError(f"{', '.join(given)}: not used by {how}, which fine-tunes the base "
                         "model's networks with their own architecture and loss and keeps "
                         f"each member's best epoch of --epochs; {way_out}")


def _fine_tuning_config(args):
    """``surrogate train --init-from CKPT``: the TrainConfig that continues CKPT on --data
    (surrogate.config.finetune_config, with the flags' epochs, lr, batch size, threads,
    split seed and time cap)."""
    from dataclasses import replace

    from surrogate.config import finetune_config
    from surrogate.model import read_meta

    flags = _train_config(args, fine_tuning=True)
    _refuse_architecture_flags(flags, f"train --init-from {args.init_from}",
                               "leave out --init-from to train from fresh weights with these")
    meta = read_meta(args.init_from)   # one checkpoint (of an ensemble per shape, a shape's)
    if "train_config" not in meta:
        raise InputError(f"--init-from {str(args.init_from)!r} records no train_config, so "
                         "its training cannot be continued")
    shape = meta["train_config"].get("shape")
    if args.shape is not None and args.shape != shape:
        raise InputError(f"--shape {args.shape}: --init-from {str(args.init_from)!r} was "
                         f"trained on {shape or 'all shapes'}, and its training goes on there")
    config = finetune_config(meta["train_config"], str(args.init_from), epochs=flags.max_epochs,
                             lr=flags.lr, batch_size=flags.batch_size, threads=flags.threads,
                             seed=flags.seed)
    return replace(config, max_seconds=flags.max_seconds)


def cmd_retrain(args) -> int:
    from surrogate.retrain import retrain

    base = None if args.base.lower() == "none" else args.base
    config = _train_config(args, fine_tuning=base is not None)
    if base is not None:
        _refuse_architecture_flags(config, f"retrain --base {base}",
                                   "give --base none to train from fresh weights with these")
    retrain(args.soil, work=args.work, n=args.n, seed=args.seed, jobs=args.jobs,
            backend=args.backend, scheduler=args.scheduler, config=config,
            runner=_runner(args.runner), progress=not args.quiet, restart=args.restart,
            echo=lambda s: print(s, file=sys.stderr),
            x_by_reciprocity=not args.x_by_translation, base=base)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="surrogate", description="Instant surrogate of the full solver: "
                     "training sets, training, prediction, evaluation, retraining.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    p = sub.add_parser("dataset", help="generate (or resume) a training set")
    p.add_argument("--soil", default="ducarne2017", help="soil id or soil TOML file")
    p.add_argument("--out", type=Path, required=True, help="dataset directory")
    p.add_argument("--shard-size", type=int, default=50, help="scenarios per shard (50)")
    p.add_argument("--method", choices=("sobol", "lhs"), default="sobol",
                   help="design of experiments (sobol)")
    p.add_argument("--reuse", type=Path, default=None, metavar="OLD_DIR",
                   help="a set of the same design made by an older code version: copy its "
                        "rows that the code changes since have not touched, run the others")
    _add_generation(p)
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("train", help="train the ensemble on a training set")
    p.add_argument("--data", type=Path, required=True, help="dataset directory")
    p.add_argument("--out", type=Path, required=True, help="checkpoint directory")
    p.add_argument("--weights-format", choices=("auto", "safetensors", "torch"),
                   default="auto", help="model.safetensors or weights.pt (auto: safetensors "
                   "when installed)")
    p.add_argument("--column-weights-from", metavar="MODEL", default=None,
                   help="weigh each output's error in the loss by this model's (directory "
                   "or soil id) median error on the validation scenarios; the model must "
                   "have the same split (default: equal weights)")
    p.add_argument("--restart", action="store_true",
                   help="discard an interrupted training's state (.<out>.training-state.pt "
                   "beside --out) and train from epoch 1; without it the same command goes "
                   "on from the last saved epoch")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--shape", choices=("flat-top", "half-sine", "watts"), default=None,
                   help="train on the scenarios of this hump shape only (their split as in "
                   "the whole set): the members of one shape, for surrogate experts "
                   "(default: all shapes)")
    p.add_argument("--init-from", type=Path, default=None, metavar="CKPT",
                   help="fine-tune this checkpoint (a model of another soil; for an "
                   "ensemble per shape, one shape's sub-directory) on --data: its "
                   "architecture, loss and shape are kept, --epochs, --lr and --batch-size "
                   "default to the fine-tuning's (default: fresh weights)")
    _add_training(p)
    p.set_defaults(func=cmd_train)

    from highfi.cli_loads import add_scenario_arguments

    p = sub.add_parser("predict", help="indicators of one scenario (or of a CSV file of "
                       "them) from the surrogate")
    add_scenario_arguments(p)
    scenario_defaults = {k: p.get_default(k) for k in SCENARIO_FLAGS}
    p.add_argument("--soil", default=None,
                   help="soil id or soil TOML file whose registered surrogate answers "
                   f"(default: {DEFAULT_SOIL}; with --scenarios-csv, the one soil its soil "
                   "column names, if it has one)")
    p.add_argument("--model", type=Path, default=None,
                   help="checkpoint directory (default: data/models/<soil>/)")
    p.add_argument("--json", action="store_true", help="print the result document (JSON)")
    many = p.add_argument_group("many scenarios")
    many.add_argument("--scenarios-csv", type=Path, default=None, metavar="FILE",
                      help="a CSV file of scenarios, one per row: columns shape, height_mm, "
                      "length_m, speed_kmh, tyre_factor (optional: vehicle, soil, contact); "
                      "each is answered as the app answers it: by the surrogate, or by the "
                      "full solver where the surrogate's domain or accuracy gate says so")
    many.add_argument("--out", type=Path, default=None, metavar="FILE.csv|FILE.json",
                      help="with --scenarios-csv: write here (.csv: one row per scenario "
                      "and distance, in mm/s; .json: a list of result documents; default: "
                      "CSV to stdout). Full-solver results are kept in FILE.partial.jsonl as "
                      "they come, so an interrupted run, repeated, resumes")
    many.add_argument("--jobs", type=int, default=1,
                      help="with --scenarios-csv: full-solver runs side by side (1; 2 on "
                      "this 2-core machine halves their time)")
    many.add_argument("--surrogate-only", action="store_true",
                      help="with --scenarios-csv: the surrogate answers every row (column "
                      "answered says where its accuracy gate would have sent it to the full "
                      "solver)")
    many.add_argument("--full-solver-only", action="store_true",
                      help="with --scenarios-csv: the full solver answers every row (the "
                      "reference; no surrogate needed, the soil's Green's functions are)")
    p.set_defaults(func=cmd_predict, scenario_defaults=scenario_defaults)

    p = sub.add_parser("evaluate", help="test-split accuracy against baselines")
    p.add_argument("--model", type=Path, required=True, help="checkpoint directory")
    p.add_argument("--data", type=Path, required=True, help="dataset directory")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--no-gp", action="store_true", help="skip the Gaussian-process baseline")
    p.add_argument("--gp-max-train", type=int, default=500,
                   help="training subsample of the Gaussian process (500)")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("calibrate", help="a checkpoint's held-out figures again, weights "
                       "unchanged: spread threshold and calibrated interval from its "
                       "validation split, test metrics from its test split (surrogate train "
                       "does this itself)")
    p.add_argument("--model", type=Path, required=True, help="checkpoint directory")
    p.add_argument("--data", type=Path, required=True, help="its training set")
    p.add_argument("--level", type=float, default=0.95,
                   help="probability that the interval holds the full solver's value (0.95)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("gate", help="set the accuracy gate: which predictions the app "
                       "answers from the surrogate (its calibrated interval narrow enough "
                       "that, over the validation split, what is served meets the targets "
                       "in every cell) and which from the full solver; scored on the test "
                       "split (surrogate retrain does this itself)")
    p.add_argument("--model", required=True,
                   help="checkpoint directory or soil id (an ensemble per shape too)")
    p.add_argument("--data", type=Path, required=True, help="its training set")
    p.add_argument("--median-pct", type=float, default=1.5,
                   help="target median relative error per cell, %% (1.5)")
    p.add_argument("--p95-pct", type=float, default=5.0,
                   help="target 95th-percentile relative error per cell, %% (5)")
    p.set_defaults(func=cmd_gate)

    p = sub.add_parser("pool", help="one checkpoint of the members of several ensembles "
                       "trained on the same set and split (same features, widths and heads): "
                       "held-out figures computed again for the pooled ensemble")
    p.add_argument("models", type=Path, nargs="+", metavar="MODEL",
                   help="checkpoint directories (at least two; the first's output scaling "
                   "and training settings are kept)")
    p.add_argument("--data", type=Path, required=True, help="their training set")
    p.add_argument("--out", type=Path, required=True,
                   help="checkpoint directory (written atomically; may be one of MODEL)")
    p.set_defaults(func=cmd_pool)

    p = sub.add_parser("correct", help="add to a checkpoint the residual correction from "
                       "its nearest training scenarios (surrogate/correct.py); held-out "
                       "figures computed again with it")
    p.add_argument("--model", type=Path, required=True, help="checkpoint directory")
    p.add_argument("--data", type=Path, required=True, help="its training set")
    p.add_argument("--out", type=Path, default=None,
                   help="checkpoint directory to write (default: --model, in place; "
                   "written atomically)")
    p.add_argument("--k", type=int, default=None,
                   help="nearest training scenarios per estimate (6)")
    p.add_argument("--scales", default=None, metavar="H,L,V,T",
                   help="weights of height, length, speed and tyre factor (scaled log "
                   "axes) in the distance (0.35,1.4,1.4,0.7)")
    p.add_argument("--remove", action="store_true",
                   help="write the checkpoint without a correction instead")
    p.set_defaults(func=cmd_correct)

    p = sub.add_parser("experts", help="one model of an ensemble per hump shape: each "
                       "scenario predicted by its own shape's checkpoint (surrogate train "
                       "--shape S, each corrected or not); test figures of all shapes")
    p.add_argument("models", type=Path, nargs="+", metavar="MODEL",
                   help="checkpoint directories, one per hump shape (any order)")
    p.add_argument("--data", type=Path, required=True, help="their training set")
    p.add_argument("--out", type=Path, required=True,
                   help="directory to write (atomically): meta.json and a copy of each "
                   "checkpoint in <shape>/")
    p.set_defaults(func=cmd_experts)

    p = sub.add_parser("retrain", help="new soil end to end: Green's functions, training "
                       "set, training, evaluation, registration (resumable)")
    p.add_argument("--soil", type=Path, required=True, help="soil TOML file")
    p.add_argument("--work", type=Path, default=None,
                   help="work directory (default: data/retrain/<soil id>/)")
    p.add_argument("--restart", action="store_true", help="discard a previous run's work")
    p.add_argument("--x-by-translation", action="store_true",
                   help="Green's functions in one FE run instead of two (faster; the x "
                        "component is then translated from one source and only "
                        "approximate, docs/ground.md section 10)")
    p.add_argument("--base", default="ducarne2017", metavar="MODEL",
                   help="a model of another soil (soil id or checkpoint directory) whose "
                   "networks are fine-tuned on the new set (ducarne2017; its architecture "
                   "is kept, --epochs, --lr, --batch-size, --threads and --max-minutes "
                   "apply); none: train from fresh weights with the training flags")
    _add_generation(p)
    _add_training(p)
    p.set_defaults(func=cmd_retrain)
    return parser


def main(argv: list[str] | None = None) -> int:
    return run_command("surrogate", build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
