"""Shared fixtures, each made once per test session: one small Green's function, and a
tiny surrogate trained on toy scenarios."""

import pytest


@pytest.fixture(scope="session")
def test_green():
    from highfi.green import TEST_GREEN, compute_green_function
    from highfi.soil import DUCARNE2017

    return compute_green_function(DUCARNE2017, TEST_GREEN)


@pytest.fixture(scope="session")
def green_data_dir(tmp_path_factory, test_green):
    """A data directory holding the small Green's function as ``ducarne2017``."""
    from highfi.green import save_green

    d = tmp_path_factory.mktemp("data")
    save_green(test_green, d / "green" / "ducarne2017" / "green.npz")
    return d


@pytest.fixture(scope="session")
def toy_checkpoint(tmp_path_factory):
    """400 toy scenarios (``surrogate.toy``, not the physics) and a tiny ensemble trained
    on them (2 members of 16 x 16, 40 epochs): (data directory, table, checkpoint
    directory). Read only: a test that writes a checkpoint copies it first."""
    from surrogate.dataset import generate, load_dataset
    from surrogate.model import save_checkpoint
    from surrogate.toy import ToyRunner
    from surrogate.train import TrainConfig, train

    root = tmp_path_factory.mktemp("toy-checkpoint")
    data = root / "data"
    generate(data, n=400, seed=0, runner=ToyRunner(), progress=False, jobs=1)
    df = load_dataset(data)
    model, meta = train(df, TrainConfig(hidden=(16, 16), n_members=2, max_epochs=40,
                                        patience=40, batch_size=32))
    return data, df, save_checkpoint(model.ensemble, root / "plain", meta)
