"""``surrogate retrain --soil FILE``: a new site end to end, one resumable command.

Stages, each a function of a :class:`RetrainContext`, each leaving a marker
``<work>/stages/<stage>.done`` (JSON) when it has finished, so that re-running the same
command skips the finished stages and resumes the interrupted one:

1. ``soil``      validate the soil file (``highfi.soil.load_soil``), keep a copy
2. ``green``     compute its Green's functions into ``data/green/<soil id>/green.npz``
                 (``highfi.green.compute_green_function`` + ``save_green``), in
                 ``data/green/.<soil id>.partial/`` first, renamed into place when complete;
                 kept if a Green's function of exactly this soil and spec is already stored
3. ``dataset``   the training set in ``<work>/dataset`` (itself resumable shard by shard)
4. ``train``     the ensemble in ``<work>/model`` (an interrupted training goes on from
                 its last saved epoch: ``surrogate.train.training_state_path``). With a
                 ``base`` model (``--base``, by default the registered ``ducarne2017``),
                 its networks are fine-tuned on the new set instead of trained from
                 fresh weights: for an ensemble per shape, each shape's checkpoint in
                 ``<work>/shapes/<shape>`` (a finished one is kept), then the ensemble per
                 shape (``surrogate.experts``). Then its accuracy gate
                 (``surrogate.gate``: which predictions the app answers from the
                 surrogate, the rest from the full solver)
5. ``evaluate``  test-split errors and baselines in ``<work>/evaluation``
6. ``register``  copy model + evaluation to ``data/models/<soil id>/`` atomically (a
                 temporary directory renamed into place), where ``load_model(soil id)``
                 and the app find it

The parameters of a run (soil file hash, n, seed, training configuration) are kept in
``<work>/retrain.json``. Resuming with other training settings only (``--hidden``,
``--loss``, ...) runs the stages train, evaluate and register again and keeps the Green's
functions and the training set. A larger ``--n`` grows the training set (the Sobol design's
first scenarios are the ones already run, so its finished shards are kept: a last, partial
shard is run again; ``surrogate.dataset.generate``) and runs the stages after it again.
Any other difference is refused (use ``--restart`` or another ``--work`` directory). A
finished model whose training set has changed since (``surrogate dataset`` re-run on
``<work>/dataset``, which upgrades an older format) is trained, evaluated and registered
again. A training set made by another code version is
moved aside to ``<work>/dataset.v<version>`` and made again, then trained on.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path

from highfi.errors import InputError
from surrogate.config import TrainConfig
from surrogate.dataset import write_json
from surrogate.model import replace_dir, staged_dir
from surrogate.paths import data_dir, green_dir, models_dir

STAGES = ("soil", "green", "dataset", "train", "evaluate", "register")
TRAINING_STAGES = ("train", "evaluate", "register")  # what the training settings decide


@dataclass
class RetrainContext:
    """What the stages share. ``soil`` is filled by the soil stage."""

    soil_file: Path
    work: Path
    n: int = 4000
    seed: int = 0
    jobs: int = 2
    backend: str = "loky"
    scheduler: object = None
    config: TrainConfig = field(default_factory=TrainConfig)
    runner: object = None              # None: highfi.pipeline.run with this soil
    progress: bool = True
    echo: Callable[[str], None] = print
    soil: object = None
    x_by_reciprocity: bool = True      # x component of the Green's functions (highfi.green)
    base: Path | None = None           # a model of another soil to fine-tune (None: train
    #                                    from fresh weights with ``config``); ``config``
    #                                    then gives the fine-tuning's epochs, lr, batch
    #                                    size and threads (surrogate.config.finetune_config)

    @property
    def soil_id(self) -> str:
        return self.soil.id

    @property
    def dataset_dir(self) -> Path:
        return self.work / "dataset"

    @property
    def model_dir(self) -> Path:
        return self.work / "model"

    @property
    def evaluation_dir(self) -> Path:
        return self.work / "evaluation"


# ----------------------------------------------------------------------------- stages

def stage_soil(ctx: RetrainContext) -> dict:
    from highfi.soil import load_soil

    ctx.soil = load_soil(ctx.soil_file)
    shutil.copyfile(ctx.soil_file, ctx.work / "soil.toml")
    return {"soil": ctx.soil.id, "layers": len(ctx.soil.layers)}


def _compute_green(soil, out_dir: Path, progress: bool, *, x_by_reciprocity: bool = True
                   ) -> None:
    """The Green's functions of ``soil`` (production spec, element size by the soil's
    rule: :func:`highfi.green.production_green`) into ``out_dir/green.npz``
    (+ manifest.json), the file ``highfi.pipeline.run`` reads for this soil id."""
    from highfi.green import compute_green_function, save_green

    bar = None
    cb = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(unit="step", desc="Green's functions")

        def cb(n, total):
            bar.total = total
            bar.update(n - bar.n)
    try:
        gf = compute_green_function(soil, _green_spec(soil, x_by_reciprocity), progress=cb)
    finally:
        if bar is not None:
            bar.close()
    save_green(gf, out_dir / "green.npz")


def _green_spec(soil, x_by_reciprocity: bool = True):
    """The spec the retrain computes: production, element size by the soil's rule."""
    from highfi.green import production_green

    return replace(production_green(soil), x_by_reciprocity=x_by_reciprocity)


def _stored_green_matches(path: Path, soil, x_by_reciprocity: bool = True) -> bool:
    """A Green's function already stored for exactly this soil (e.g. by ``highfi green``)
    and computed with exactly the spec the retrain would use: one made before a change of
    the production spec (the absorbing margins, say) is computed again."""
    if not path.is_file():
        return False
    try:
        from highfi.green import green_soil, load_green
        from highfi.soil import to_toml

        gf = load_green(path)
        return (to_toml(green_soil(gf)) == to_toml(soil)
                and gf.computed_with(_green_spec(soil, x_by_reciprocity)))
    except Exception:  # noqa: BLE001 - unreadable or other soil: compute it again
        return False


def stage_green(ctx: RetrainContext) -> dict:
    from surrogate.dataset import default_green_hash

    final = green_dir(ctx.soil_id)
    if _stored_green_matches(final / "green.npz", ctx.soil, ctx.x_by_reciprocity):
        ctx.echo(f"    Green's functions of {ctx.soil_id!r} already stored in {final}; kept")
    else:
        partial = final.parent / f".{ctx.soil_id}.partial"
        partial.mkdir(parents=True, exist_ok=True)
        _compute_green(ctx.soil, partial, ctx.progress,
                       x_by_reciprocity=ctx.x_by_reciprocity)
        replace_dir(partial, final)
    return {"green_dir": str(final), "green_hash": default_green_hash(ctx.soil_id)}


def stage_dataset(ctx: RetrainContext) -> dict:
    from surrogate.dataset import default_green_hash, generate, load_dataset

    generate(ctx.dataset_dir, soil=ctx.soil, n=ctx.n, seed=ctx.seed, jobs=ctx.jobs,
             backend=ctx.backend, scheduler=ctx.scheduler, runner=ctx.runner,
             progress=ctx.progress, green_hash=lambda: default_green_hash(ctx.soil_id))
    return {"dataset_dir": str(ctx.dataset_dir), "n": len(load_dataset(ctx.dataset_dir))}


def stage_train(ctx: RetrainContext) -> dict:
    from surrogate.gate import gate_dir
    from surrogate.train import TrainingStateMismatch, epoch_bar, train_dir

    def resuming(done: int) -> None:
        ctx.echo(f"resuming the training from the end of epoch {done}")

    def train_one(out: Path, config: TrainConfig) -> None:
        bar = epoch_bar(config.max_epochs) if ctx.progress else None   # one per training
        try:
            try:
                train_dir(ctx.dataset_dir, out, config, progress=bar, on_resume=resuming)
            except TrainingStateMismatch as exc:  # e.g. the set was made again in between
                ctx.echo(f"the interrupted training in {exc.path} belongs to another "
                         f"training ({'; '.join(exc.reasons)}): training from epoch 1")
                train_dir(ctx.dataset_dir, out, config, progress=bar, restart=True)
        finally:
            if bar is not None:
                bar.close()

    if ctx.base is None:
        train_one(ctx.model_dir, ctx.config)
    else:
        _fine_tune(ctx, train_one)
    # which predictions the app answers from the surrogate (surrogate.gate)
    gate = gate_dir(ctx.model_dir, ctx.dataset_dir, echo=ctx.echo)
    meta = json.loads((ctx.model_dir / "meta.json").read_text())
    return {"model_dir": str(ctx.model_dir), "test": {k: meta["metrics"]["test"][k]
                                                      for k in ("worst_median", "worst_p95")},
            "gate_answered_fraction": (gate.get("test") or gate["validation"])[
                "answered_fraction"]}


def base_configs(base: Path, template: TrainConfig) -> dict[str | None, TrainConfig]:
    """The fine-tuning configurations of a base model (a checkpoint directory): {None:
    config} for a model of all shapes, {shape: config} for an ensemble per shape (each
    shape's checkpoint continued), each from :func:`surrogate.config.finetune_config` with
    the epochs, lr, batch size, threads, split seed and wall-time cap of ``template``."""
    from surrogate.config import finetune_config
    from surrogate.experts import KEY, _safe_subdir
    from surrogate.model import read_meta

    meta = read_meta(base, experts=True)
    dirs = ({None: base} if KEY not in meta else
            {s: _safe_subdir(base, name) for s, name in meta[KEY]["models"].items()})
    out = {}
    for shape, d in dirs.items():
        m = read_meta(d)
        if "train_config" not in m:
            raise InputError(f"--base {str(base)!r}: {d / 'meta.json'} records no "
                             "train_config, so its training cannot be continued")
        out[shape] = replace(
            finetune_config(m["train_config"], str(d), epochs=template.max_epochs,
                            lr=template.lr, batch_size=template.batch_size,
                            threads=template.threads, seed=template.seed),
            max_seconds=template.max_seconds)
    return out


def _fine_tune(ctx: RetrainContext, train_one) -> None:
    """The train stage with a base model: each of its checkpoints continued on the new
    set; an ensemble per shape is put together from the shapes' (a shape's checkpoint of
    the same configuration and training set, left by an interrupted run, is kept)."""
    from surrogate.dataset import dataset_hash, load_dataset
    from surrogate.experts import experts_dir
    from surrogate.train import init_record

    configs = base_configs(ctx.base, ctx.config)
    if list(configs) == [None]:
        train_one(ctx.model_dir, configs[None])
        return
    digest = dataset_hash(load_dataset(ctx.dataset_dir))
    dirs = []
    for shape, config in configs.items():
        out = ctx.work / "shapes" / shape
        try:
            meta = json.loads((out / "meta.json").read_text(encoding="utf-8"))
            done = (meta["train_config"] == config.to_json()
                    and meta["init_from"] == init_record(config)
                    and meta["dataset"]["hash"] == digest)
        except (OSError, ValueError, KeyError, TypeError):
            done = False
        if done:
            ctx.echo(f"{shape}: fine-tuned before, kept ({out})")
        else:
            ctx.echo(f"{shape}: fine-tuning {config.init_from} ({config.n_members} members, "
                     f"{config.max_epochs} epochs)")
            train_one(out, config)
        dirs.append(out)
    experts_dir(dirs, ctx.dataset_dir, ctx.model_dir, echo=ctx.echo)
    shutil.rmtree(ctx.work / "shapes")   # copied into the model: not kept twice


def stage_evaluate(ctx: RetrainContext) -> dict:
    from surrogate.evaluate import evaluate

    doc = evaluate(ctx.model_dir, ctx.dataset_dir, ctx.evaluation_dir, echo=ctx.echo)
    return {"summary": doc["summary"], "served": doc["served"]}


def stage_register(ctx: RetrainContext) -> dict:
    from surrogate.predict import load_model

    load_model(ctx.model_dir)  # register only a model that loads (an ensemble per shape too)
    target = models_dir() / ctx.soil_id
    with staged_dir(target) as tmp:
        for f in ctx.model_dir.iterdir():
            if f.is_dir():   # a shape's checkpoint of an ensemble per shape
                shutil.copytree(f, tmp / f.name)
            else:
                shutil.copy2(f, tmp / f.name)
        if ctx.evaluation_dir.is_dir():
            shutil.copytree(ctx.evaluation_dir, tmp / "evaluation")
        shutil.copyfile(ctx.work / "soil.toml", tmp / "soil.toml")
    return {"registered": str(target)}


STAGE_FUNCTIONS = {"soil": "stage_soil", "green": "stage_green", "dataset": "stage_dataset",
                   "train": "stage_train", "evaluate": "stage_evaluate",
                   "register": "stage_register"}


# ------------------------------------------------------------------------ orchestration

def _file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _model_is_stale(ctx: RetrainContext) -> bool:
    """The trained model in the work directory was trained on other numbers than its
    training set now holds (the set was upgraded or redone with ``surrogate dataset``), or
    it is gone."""
    from surrogate.dataset import dataset_hash, load_dataset

    try:
        meta = json.loads((ctx.model_dir / "meta.json").read_text(encoding="utf-8"))
        return meta["dataset"]["hash"] != dataset_hash(load_dataset(ctx.dataset_dir))
    except (OSError, ValueError, KeyError, TypeError):
        return True


def _set_aside_older_dataset(ctx: RetrainContext) -> None:
    """A training set in the work directory that this code cannot resume, made by a code
    version whose numbers differ from this one's or with another runner (the vehicle
    integrator, the default of which changed in 0.4.0): move it to ``dataset.v<version>``
    (nothing is deleted) and forget the dataset stage and those after it, so they run
    again. A set of a version with the same numbers and the same runner is resumed."""
    import highfi
    from surrogate.dataset import (
        NOT_REUSABLE,
        HighfiRunner,
        read_manifest,
        results_unchanged_since,
        runner_name,
    )

    try:
        old = read_manifest(ctx.dataset_dir)
    except InputError:  # no set yet, or not one: the dataset stage deals with it
        return
    made_by = old.get("code_version")
    runner = runner_name(ctx.runner if ctx.runner is not None else HighfiRunner())
    if made_by is None or made_by == highfi.__version__ or (
            results_unchanged_since(made_by) and old.get("runner") == runner):
        return
    aside = ctx.work / f"dataset.v{made_by}"
    k = 1
    while aside.exists():
        k += 1
        aside = ctx.work / f"dataset.v{made_by}-{k}"
    ctx.dataset_dir.rename(aside)
    if results_unchanged_since(made_by):  # the same numbers, but another runner
        why = f"with the runner {old.get('runner')}, this run uses {runner}"
    else:
        why = NOT_REUSABLE.get(made_by, "its results may differ from this version's")
    ctx.echo(f"the training set in {ctx.dataset_dir} was made by code version {made_by} "
             f"({why}); moved to {aside.name}, and the stages dataset, "
             f"{', '.join(TRAINING_STAGES)} run again with {highfi.__version__}")
    for stage in ("dataset", *TRAINING_STAGES):
        marker_path(ctx.work, stage).unlink(missing_ok=True)


def marker_path(work: Path, stage: str) -> Path:
    return work / "stages" / f"{stage}.done"


def _rerun_training_stages(work: Path) -> None:
    """Forget the finished training stages and an interrupted training's state (which
    belongs to the old settings or the old set)."""
    from surrogate.train import training_state_path

    for stage in TRAINING_STAGES:
        marker_path(work, stage).unlink(missing_ok=True)
    training_state_path(work / "model").unlink(missing_ok=True)
    shutil.rmtree(work / "shapes", ignore_errors=True)   # shapes fine-tuned before


def retrain(soil_file: str | Path, *, work: str | Path | None = None, n: int = 4000,
            seed: int = 0, jobs: int = 2, backend: str = "loky", scheduler=None,
            config: TrainConfig | None = None, runner=None, progress: bool = True,
            restart: bool = False, echo: Callable[[str], None] = print,
            x_by_reciprocity: bool = True, base: str | Path | None = None) -> Path:
    """Run (or resume) every stage for the soil in ``soil_file``; return the registered
    model directory ``data/models/<soil id>/``. ``x_by_reciprocity=False`` makes the
    Green's functions in one run instead of two (the x component then only approximate:
    docs/ground.md section 10). ``base``: a model (soil id or directory) whose networks
    are fine-tuned on the new set instead of trained from fresh weights (``config`` gives
    the fine-tuning's epochs, lr, batch size and threads; :func:`base_configs`)."""
    import sys

    from highfi.soil import load_soil
    from surrogate.model import read_meta, resolve_model_path

    config = config or TrainConfig()
    soil_file = Path(soil_file)
    soil = load_soil(soil_file)  # bad files fail here, before anything is written
    work = Path(work) if work is not None else data_dir() / "retrain" / soil.id
    if restart and work.exists():
        shutil.rmtree(work)
    (work / "stages").mkdir(parents=True, exist_ok=True)
    base_record = None
    if base is not None:
        given = str(base)
        try:
            base = resolve_model_path(base)
            base_soil = read_meta(base, experts=True).get("soil")
        except InputError as exc:
            raise InputError(f"--base {given}: {exc}; give --base none to train from fresh "
                             "weights") from None
        if base_soil == soil.id:
            raise InputError(f"--base {str(base)!r} is a model of soil {soil.id!r} itself, "
                             "which this run would register over; give another soil's "
                             "model, or --base none to train from fresh weights")
        starts = base_configs(base, config)   # a base that cannot be continued fails here
        # (the base as given: a soil id stays the same in another clone)
        base_record = {"base": given, "soil": base_soil, "weights_sha256": {
            str(shape): read_meta(c.init_from)["weights"]["sha256"]
            for shape, c in starts.items()}}
    params = {"soil_id": soil.id, "soil_sha256": _file_sha256(soil_file), "n": int(n),
              "x_by_reciprocity": bool(x_by_reciprocity),
              "seed": int(seed), "train_config": config.to_json() | {"base": base_record}}
    ppath = work / "retrain.json"
    if ppath.exists():
        old = json.loads(ppath.read_text())
        diff = sorted(k for k in params if old.get(k) != params[k])
        grow = "n" in diff and isinstance(old.get("n"), int) and n > old["n"]
        if diff and not set(diff) <= {"train_config"} | ({"n"} if grow else set()):
            smaller = ("n" in diff and not grow and isinstance(old.get("n"), int))
            raise InputError(
                f"retrain: {str(work)!r} holds a run with other parameters "
                f"({', '.join(diff)} differ)"
                + (f"; --n {n} is smaller than its {old['n']} scenarios (a set is only "
                   "grown, never cut)" if smaller else "")
                + "; use --restart or another --work directory")
        if grow:   # a Sobol set grows: its first old["n"] scenarios are kept, bit for bit
            echo(f"--n {n}: the training set grows from {old['n']} to {n} scenarios (its "
                 "finished shards are kept; a last, partial one is run again); the stages "
                 f"dataset, {', '.join(TRAINING_STAGES)} run again")
            marker_path(work, "dataset").unlink(missing_ok=True)
            _rerun_training_stages(work)
            write_json(ppath, params)
        elif diff:  # new hyperparameters: the Green's functions and the set stay valid
            changed = sorted(k for k in set(old["train_config"]) | set(params["train_config"])
                             if old["train_config"].get(k) != params["train_config"].get(k))
            echo(f"training settings changed ({', '.join(changed)}): the stages "
                 f"{', '.join(TRAINING_STAGES)} run again, the Green's functions and the "
                 "training set are kept")
            _rerun_training_stages(work)
            write_json(ppath, params)
    else:
        write_json(ppath, params)
    ctx = RetrainContext(soil_file=soil_file, work=work, n=n, seed=seed, jobs=jobs,
                         backend=backend, scheduler=scheduler, config=config, runner=runner,
                         progress=progress, echo=echo, x_by_reciprocity=x_by_reciprocity,
                         base=base)
    _set_aside_older_dataset(ctx)
    module = sys.modules[__name__]
    for i, stage in enumerate(STAGES, start=1):
        marker = marker_path(work, stage)
        if stage == "train" and marker.exists() and _model_is_stale(ctx):
            if (ctx.model_dir / "meta.json").is_file():
                echo("the training set changed since the model was trained (dataset hash): "
                     f"the stages {', '.join(TRAINING_STAGES)} run again")
            else:   # (a clone: the work directory's copy of the model is not shipped)
                echo(f"the trained model is not in {ctx.model_dir}: the stages "
                     f"{', '.join(TRAINING_STAGES)} run again")
            _rerun_training_stages(work)
        if stage != "soil" and marker.exists():
            echo(f"[{i}/{len(STAGES)}] {stage}: done before, skipped")
            continue
        echo(f"[{i}/{len(STAGES)}] {stage} ...")
        t0 = datetime.now(UTC)
        info = getattr(module, STAGE_FUNCTIONS[stage])(ctx)
        doc = {"stage": stage, "started_utc": t0.isoformat(timespec="seconds"),
               "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
               "info": info}
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        tmp.replace(marker)
    target = models_dir() / soil.id
    echo(f"registered the surrogate of soil {soil.id!r} in {target}")
    return target
