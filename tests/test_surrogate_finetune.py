"""Fine-tuning a model of another soil on a new site's set (``TrainConfig.init_from``,
``surrogate retrain --base``): the training starts from the base's weights and output
scaling (checked with a learning rate too small to move them), learns the new site (its
validation error falls far below the base's), refuses a base it cannot continue, and the
retrain fine-tunes each shape of an ensemble per shape, resumes an interrupted shape and
records where it started from."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from highfi.errors import InputError
from surrogate import domain, load_model
from surrogate import retrain as rt
from surrogate.cli import main
from surrogate.config import finetune_config
from surrogate.dataset import arrays, generate, load_dataset
from surrogate.experts import ExpertsModel, experts_dir
from surrogate.metrics import relative_error
from surrogate.model import save_checkpoint
from surrogate.toy import ToyRunner
from surrogate.train import TrainConfig, split_frame, train, train_dir

torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
SITE = REPO / "data" / "soils" / "example_site.toml"
TINY = TrainConfig(hidden=(16, 16), n_members=2, max_epochs=30, patience=30, batch_size=32)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A base model of the "smooth" toy (soil ducarne2017): one tiny checkpoint per shape
    and their ensemble per shape; and a new site's set of the "wave" toy (other numbers)."""
    root = tmp_path_factory.mktemp("finetune")
    data = root / "base-data"
    generate(data, n=600, seed=0, runner=ToyRunner(), progress=False, jobs=1)
    df = load_dataset(data)
    dirs = []
    for shape in domain.SHAPES:
        model, meta = train(df, replace(TINY, shape=shape))
        dirs.append(save_checkpoint(model.ensemble, root / shape, meta))
    experts_dir(dirs, data, root / "experts", echo=None)
    site = root / "site-data"
    generate(site, n=300, seed=0, runner=ToyRunner("wave"), progress=False, jobs=1)
    return root, dirs, root / "experts", site


def _errors(model, df, rows) -> np.ndarray:
    s, c, y = arrays(df)
    return relative_error(y[rows], model.predict_arrays(s[rows], c[rows]).value_m_s)


def test_fine_tuning_starts_from_the_base_and_learns_the_new_site(base, tmp_path):
    root, dirs, _, site = base
    flat = dirs[0]
    df = load_dataset(site)
    base_meta = json.loads((flat / "meta.json").read_text())
    cfg = finetune_config(base_meta["train_config"], str(flat), epochs=1, lr=1e-12,
                          batch_size=32)
    assert cfg.hidden == TINY.hidden and cfg.shape == "flat-top" and cfg.max_epochs == 1
    still = load_model(train_dir(site, tmp_path / "still", cfg))
    start = load_model(flat)
    s, c, _ = arrays(df)
    rows = np.flatnonzero(s == 0)
    # a step of 1e-12 leaves the base's function: its weights and its output scaling
    np.testing.assert_allclose(still.predict_arrays(s[rows], c[rows]).value_m_s,
                               start.predict_arrays(s[rows], c[rows]).value_m_s, rtol=1e-5)
    assert still.meta["init_from"] == {
        "path": str(flat), "weights_sha256": base_meta["weights"]["sha256"],
        "soil": "ducarne2017", "dataset_hash": base_meta["dataset"]["hash"]}
    assert still.meta["train_config"]["init_from"] == str(flat)
    # the default fine-tuning learns the other toy: its validation rows' median error is
    # a fraction of the base's (which was trained on the other numbers)
    tuned = load_model(train_dir(site, tmp_path / "tuned", replace(cfg, max_epochs=60,
                                                                   patience=60, lr=1e-3)))
    va = split_frame(df, cfg)["val"]
    va = va[s[va] == 0]
    before, after = np.median(_errors(start, df, va)), np.median(_errors(tuned, df, va))
    assert after < 0.5 * before, (before, after)


def test_a_base_that_cannot_be_continued_is_refused(base, tmp_path):
    root, dirs, _, site = base
    flat = str(dirs[0])
    meta = json.loads((dirs[0] / "meta.json").read_text())
    ok = finetune_config(meta["train_config"], flat, epochs=1)
    for change, match in ((dict(hidden=(8, 8)), r"architecture differs .*hidden \(\(16, 16\) "
                                                r"against \(8, 8\)\)"),
                          (dict(n_members=3), r"n_members \(2 against 3\)"),
                          (dict(shape="watts"), "trained on the flat-top hump shape.*watts"),
                          (dict(shape=None), "flat-top hump shape.*for all shapes")):
        with pytest.raises(InputError, match=match):
            train_dir(site, tmp_path / "x", replace(ok, **change))
    with pytest.raises(InputError, match="not a checkpoint|meta.json is missing"):
        train_dir(site, tmp_path / "x", replace(ok, init_from=str(tmp_path)))
    assert not (tmp_path / "x").exists()


def test_retrain_fine_tunes_each_shape_resumes_and_registers(base, tmp_path, monkeypatch):
    root, dirs, experts, _ = base
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path / "data"))

    def fake_green(soil, out_dir, progress, **kwargs):
        (Path(out_dir) / "green.npz").write_bytes(b"stub")

    monkeypatch.setattr(rt, "_compute_green", fake_green)
    template = TrainConfig(max_epochs=4, batch_size=32, max_seconds=600.0)
    kw = dict(n=120, seed=1, jobs=1, config=template, runner=ToyRunner("wave"),
              progress=False, base=experts)
    # (the train stage imports train_dir when it runs)
    import surrogate.train as st

    trained = []
    real_train_dir = st.train_dir

    stopped = []

    def counting(data, out, config, **k):   # stop in the second shape's training, once
        trained.append(config.shape)
        if len(trained) == 2 and not stopped:
            stopped.append(config.shape)
            raise RuntimeError("interrupted in the half-sine's fine-tuning")
        return real_train_dir(data, out, config, **k)

    monkeypatch.setattr(st, "train_dir", counting)
    with pytest.raises(RuntimeError, match="interrupted"):
        rt.retrain(SITE, **kw, echo=lambda s: None)
    work = tmp_path / "data" / "retrain" / "example-site"
    assert (work / "shapes" / "flat-top" / "meta.json").is_file()
    log = []
    target = rt.retrain(SITE, **kw, echo=log.append)
    assert any("flat-top: fine-tuned before, kept" in s for s in log), log
    assert trained == ["flat-top", "half-sine", "half-sine", "watts"]
    assert not (work / "shapes").exists()   # copied into the model, not kept twice
    model = load_model("example-site")
    assert isinstance(model, ExpertsModel) and target == tmp_path / "data" / "models" / \
        "example-site"
    for shape, d in zip(domain.SHAPES, dirs, strict=True):
        m = model.experts[shape].meta
        assert m["init_from"]["weights_sha256"] == json.loads(
            (d / "meta.json").read_text())["weights"]["sha256"]
        assert m["soil"] == "example-site" and m["train_config"]["max_epochs"] == 4
        assert m["train_config"]["max_seconds"] == 600.0   # the template's cap goes on
        assert m["train_config"]["hidden"] == list(TINY.hidden)   # the base's architecture
    assert model.gate is not None
    params = json.loads((work / "retrain.json").read_text())
    assert params["train_config"]["base"]["base"] == str(experts)
    assert set(params["train_config"]["base"]["weights_sha256"]) == set(domain.SHAPES)
    # a base that is not there is refused, with the way out
    with pytest.raises(InputError, match="--base nowhere-soil: .*--base none"):
        rt.retrain(SITE, **(kw | {"base": "nowhere-soil"}), echo=lambda s: None)
    # another base is another training: every shape is fine-tuned again, none is kept
    shutil.copytree(experts, root / "experts-2", dirs_exist_ok=True)
    log, trained[:] = [], []
    rt.retrain(SITE, **(kw | {"base": root / "experts-2"}), echo=log.append)
    assert any("training settings changed (base)" in s for s in log), log
    assert trained == list(domain.SHAPES)
    assert not any("fine-tuned before" in s for s in log), log
    # a base of the soil being retrained is refused: the run would register over it
    with pytest.raises(InputError, match="model of soil 'example-site' itself"):
        rt.retrain(SITE, **(kw | {"base": target}), echo=lambda s: None)


def test_cli_retrain_base_refuses_architecture_flags(base, capsys):
    _, _, experts, _ = base
    assert main(["retrain", "--soil", str(SITE), "--base", str(experts), "--hidden", "8,8",
                 "--members", "2"]) == 2
    err = capsys.readouterr().err
    assert "--hidden, --members: not used by retrain --base" in err and "--base none" in err


def test_finetune_config_keeps_the_architecture_and_checks_its_settings(base):
    _, dirs, _, _ = base
    meta = json.loads((dirs[2] / "meta.json").read_text())
    cfg = finetune_config(meta["train_config"], str(dirs[2]))
    assert (cfg.hidden, cfg.n_members, cfg.shape) == (TINY.hidden, 2, "watts")
    assert (cfg.max_epochs, cfg.patience, cfg.lr, cfg.batch_size) == (300, 300, 1e-3, 64)
    with pytest.raises(InputError, match="epochs"):
        finetune_config(meta["train_config"], str(dirs[2]), epochs=0)
    with pytest.raises(InputError, match="lr"):
        finetune_config(meta["train_config"], str(dirs[2]), lr=-1)


def test_cli_train_init_from_fine_tunes_one_checkpoint(base, tmp_path, capsys):
    _, dirs, experts, site = base
    out = tmp_path / "tuned"
    flags = ["train", "--data", str(site), "--out", str(out), "--quiet"]
    assert main([*flags, "--init-from", str(dirs[1]), "--epochs", "2"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["init_from"]["path"] == str(dirs[1])
    assert meta["train_config"]["shape"] == "half-sine"          # the base's shape
    assert (meta["train_config"]["max_epochs"], meta["train_config"]["lr"],
            meta["train_config"]["batch_size"]) == (2, 1e-3, 64)  # the fine-tuning's lr, batch
    assert meta["train_config"]["hidden"] == list(TINY.hidden)
    capsys.readouterr()
    for extra, match in ((["--hidden", "8,8"], "--hidden: not used by train --init-from"),
                         (["--shape", "watts"], "--shape watts: .*trained on half-sine"),
                         ([], None)):
        init = str(experts) if match is None else str(dirs[1])
        assert main([*flags, "--init-from", init, "--epochs", "2", *extra]) == 2
        err = capsys.readouterr().err
        assert re.search(match or "ensemble per hump shape.*one of its shapes' sub-dir", err), err
