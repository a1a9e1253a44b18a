"""Training-set generation: design of experiments, shards, resume after kill -9, joblib
loky and dask backends equal to the local run, load_dataset errors.

The scenarios are run through ``surrogate.toy.ToyRunner`` (a cheap deterministic stand-in
for ``highfi.pipeline.run``, which does not exist yet); nothing here depends on which
runner produced the numbers, so the tests keep working with the real one.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import highfi
from highfi.errors import InputError
from surrogate import domain
from surrogate.dataset import (
    MANIFEST,
    dataset_hash,
    design,
    design_array,
    generate,
    load_dataset,
    read_manifest,
    shard_name,
)
from surrogate.toy import ToyRunner, toy_run

REPO = Path(__file__).resolve().parents[1]


def _unit(cont: np.ndarray) -> np.ndarray:
    """Continuous inputs back on the unit cube (the design is uniform in log)."""
    u = np.empty_like(cont)
    for j, name in enumerate(domain.CONTINUOUS):
        lo, hi = np.log(domain.BOUNDS[name])
        u[:, j] = (np.log(cont[:, j]) - lo) / (hi - lo)
    return u


# ------------------------------------------------------------------------------ design

def test_design_is_seeded_stratified_and_inside_the_box():
    n = 256
    s1, c1 = design_array(n, seed=3)
    s2, c2 = design_array(n, seed=3)
    s3, c3 = design_array(n, seed=4)
    assert np.array_equal(s1, s2) and np.array_equal(c1, c2)
    assert not np.array_equal(c1, c3)
    assert domain.in_box(c1).all()
    u = _unit(c1)
    # a scrambled Sobol set of 2^8 points has exactly one point in each 1/256 of every axis
    for j in range(u.shape[1]):
        assert np.array_equal(np.sort(np.floor(u[:, j] * n)), np.arange(n))
    # so the design reaches both ends of every range
    assert (u.min(axis=0) < 1 / n).all() and (u.max(axis=0) > 1 - 1 / n).all()
    # the three shapes in nearly equal numbers (the first coordinate cut in three)
    counts = np.bincount(s1, minlength=3)
    assert counts.sum() == n and counts.min() >= n // 3 - 1


def test_design_prefix_and_scenarios():
    a = design(100, seed=7, soil="my-site")
    b = design(200, seed=7, soil="my-site")
    assert a == b[:100]  # a larger Sobol design extends a smaller one
    assert {s.hump.shape for s in a} == set(domain.SHAPES)
    assert all(s.soil == "my-site" and s.vehicle == "volvo-fl6" for s in a)
    for s in a:
        assert 0.025 <= s.hump.height_m <= 0.2 and 1.0 <= s.hump.length_m <= 8.0
        assert 10 <= s.speed_kmh <= 70 + 1e-9 and 0.5 <= s.tyre_factor <= 5.0
        if s.hump.shape == "watts":
            assert s.hump.height_m < s.hump.length_m / 2


def test_lhs_design_is_stratified():
    n = 50
    _, c = design_array(n, seed=1, method="lhs")
    u = _unit(c)
    for j in range(u.shape[1]):
        assert np.array_equal(np.sort(np.floor(u[:, j] * n)), np.arange(n))


def test_bounds_validity_constraints():
    bad = dict(domain.BOUNDS, height_m=(0.025, 0.6))  # Watts with h >= L/2 at L = 1 m
    with pytest.raises(InputError, match="h >= L/2"):
        design_array(10, bounds=bad)
    with pytest.raises(InputError, match="method"):
        design_array(10, method="grid")


# ---------------------------------------------------------------------------- generate

def test_generate_writes_shards_and_manifest(tmp_path):
    out = generate(tmp_path / "ds", n=23, seed=2, runner=ToyRunner(), progress=False,
                   shard_size=5, green_hash=lambda: "abc123")
    files = sorted(p.name for p in out.iterdir())
    assert files == [MANIFEST] + [shard_name(k) for k in range(5)]
    # readable by everyone, as data files are (the temporary files are private)
    assert {p.stat().st_mode & 0o777 for p in out.iterdir()} == {0o644}
    m = json.loads((out / MANIFEST).read_text())
    assert m["soil"] == "ducarne2017" and m["green_hash"] == "abc123"
    assert m["code_version"] == highfi.__version__ and m["runner"] == "toy-smooth"
    assert m["design"]["n"] == 23 and m["design"]["seed"] == 2 and m["complete"] is True
    assert [(s["start"], s["stop"]) for s in m["shards"]] == [(0, 5), (5, 10), (10, 15),
                                                               (15, 20), (20, 23)]
    df = load_dataset(out)
    assert df.shape == (23, 1 + len(domain.INPUT_COLUMNS) + 184)
    assert list(df["scenario_index"]) == list(range(23))
    # rows are the runner's numbers for the design's scenarios, the outputs stored as
    # float32 (rounded to nearest) and the inputs exactly
    sc = design(23, seed=2)
    for i in (0, 11, 22):
        r = toy_run(sc[i])
        assert df.loc[i, "shape"] == sc[i].hump.shape
        assert df.loc[i, "speed_m_s"] == sc[i].speed_m_s
        assert df.loc[i, "ppv_z_08m"] == np.float32(r.ppv_m_s["z"][6])
        assert df.loc[i, "kbf_max_max_24m"] == np.float32(r.kbf_max_m_s["max"][22])
        assert df.loc[i, "ppv_z_08m"] != r.ppv_m_s["z"][6]  # so the rounding is seen


def test_generate_refuses_to_mix_datasets(tmp_path):
    generate(tmp_path, n=6, seed=0, runner=ToyRunner(), progress=False, shard_size=3)
    with pytest.raises(InputError, match="different dataset.*design"):
        generate(tmp_path, n=6, seed=1, runner=ToyRunner(), progress=False, shard_size=3)
    with pytest.raises(InputError, match="green_hash"):
        generate(tmp_path, n=6, seed=0, runner=ToyRunner(), progress=False, shard_size=3,
                 green_hash="other")


class CountingRunner(ToyRunner):
    """The smooth toy runner, keeping the scenarios it ran (in this process: jobs=1)."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list = []

    def __call__(self, scenario):
        self.calls.append(scenario)
        return super().__call__(scenario)


def test_a_larger_n_continues_a_sobol_set_and_equals_a_fresh_one(tmp_path):
    runner = CountingRunner()
    calls = runner.calls
    kw = dict(runner=runner, progress=False, shard_size=5, seed=3)
    generate(tmp_path / "grown", n=12, **kw)
    first = load_dataset(tmp_path / "grown")
    calls.clear()
    generate(tmp_path / "grown", n=23, **kw)
    # shards [0, 5) and [5, 10) are kept; the short [10, 12) is redone as [10, 15)
    assert len(calls) == 23 - 10
    grown = load_dataset(tmp_path / "grown")
    fresh = load_dataset(generate(tmp_path / "fresh", n=23, **kw))
    pd.testing.assert_frame_equal(grown, fresh)
    pd.testing.assert_frame_equal(grown.iloc[:12], first)
    assert json.loads((tmp_path / "grown" / MANIFEST).read_text())["design"]["n"] == 23
    # a smaller n, or a Latin hypercube (not a prefix of its longer runs), is refused
    with pytest.raises(InputError, match="different dataset.*design"):
        generate(tmp_path / "grown", n=20, **kw)
    generate(tmp_path / "lhs", n=6, method="lhs", **kw)
    with pytest.raises(InputError, match="different dataset.*design"):
        generate(tmp_path / "lhs", n=8, method="lhs", **kw)


def _other_host(monkeypatch, rel: float):
    """design_array as another host computes it: every third row's inputs off by ``rel``
    (one ulp is what numpy's exp rounds differently with AVX-512 and AVX2)."""
    import surrogate.dataset as ds

    real = ds.design_array

    def moved(*a, **k):
        s, c = real(*a, **k)
        c = c.copy()
        c[::3] *= 1 + rel
        return s, c

    monkeypatch.setattr(ds, "design_array", moved)


def test_a_set_begun_on_another_host_resumes_and_grows(tmp_path, monkeypatch):
    """The design computed again on a host whose exp rounds the last bit otherwise is the
    same design: a set begun elsewhere is resumed (its finished shards kept, its manifest's
    design hash that of the design it was begun with) and grown; a design that differs by
    more than DESIGN_RTOL is still refused."""
    runner = CountingRunner()
    calls = runner.calls
    kw = dict(runner=runner, progress=False, shard_size=5, seed=3)
    out = generate(tmp_path / "set", n=12, **kw)
    (out / shard_name(1)).unlink()                 # rows 5-9 lost: a kill, say
    before = json.loads((out / MANIFEST).read_text())
    kept = load_dataset(out)
    with monkeypatch.context() as mp:
        _other_host(mp, 2.2e-16)
        calls.clear()
        generate(out, n=12, **kw)
        assert len(calls) == 5                      # only the lost shard is run
        after = json.loads((out / MANIFEST).read_text())
        assert after["design"] == before["design"]
        resumed = load_dataset(out)
        pd.testing.assert_frame_equal(resumed.iloc[:5], kept.iloc[:5])
        fresh = load_dataset(generate(tmp_path / "fresh", n=12, **kw))
        pd.testing.assert_frame_equal(resumed, fresh, rtol=1e-13, check_exact=False)
        calls.clear()
        generate(out, n=23, **kw)                   # grown on the other host
        assert len(calls) == 23 - 10
    with monkeypatch.context() as mp:               # more than DESIGN_RTOL: another design
        _other_host(mp, 1e-9)
        with pytest.raises(InputError, match="different dataset.*design"):
            generate(out, n=23, **kw)
        with pytest.raises(InputError, match="different dataset.*design"):
            generate(out, n=30, **kw)


def test_progress_callback_counts_scenarios(tmp_path):
    calls = []
    generate(tmp_path, n=10, runner=ToyRunner(), shard_size=4,
             progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (0, 10) and calls[-1] == (10, 10)
    calls.clear()
    generate(tmp_path, n=10, runner=ToyRunner(), shard_size=4,
             progress=lambda done, total: calls.append((done, total)))
    assert calls == [(10, 10)]  # everything finished: nothing redone


class _FlakyRunner(ToyRunner):
    """Fails for tyre factors above 4 until ``fixed``: a solver bug that gets fixed."""

    fixed = False

    def __call__(self, scenario):
        if scenario.tyre_factor > 4 and not _FlakyRunner.fixed:
            raise ValueError("need at least one array to concatenate")
        return super().__call__(scenario)


def test_failed_scenarios_are_reported_and_retried(tmp_path):
    _FlakyRunner.fixed = False
    with pytest.warns(UserWarning, match=r"scenario\(s\) failed.*re-run the same command"):
        generate(tmp_path, n=40, runner=_FlakyRunner(), progress=False, shard_size=8)
    df = load_dataset(tmp_path)
    bad = sorted(df.attrs["failed"])
    assert bad and len(df) == 40 - len(bad)
    assert all(s.tyre_factor > 4 for i, s in enumerate(design(40)) if i in bad)
    assert set(df.attrs["failed"].values()) == {"ValueError: need at least one array to "
                                                "concatenate"}
    assert np.isfinite(df[list(domain.OUTPUT_COLUMNS)].to_numpy()).all()
    assert json.loads((tmp_path / MANIFEST).read_text())["complete"] is False
    _FlakyRunner.fixed = True
    generate(tmp_path, n=40, runner=_FlakyRunner(), progress=False, shard_size=8)
    healed = load_dataset(tmp_path)
    assert len(healed) == 40 and healed.attrs["failed"] == {}
    ref = generate(tmp_path / "ref", n=40, runner=ToyRunner(), progress=False, shard_size=8)
    pd.testing.assert_frame_equal(healed, load_dataset(ref), check_exact=True)


def test_load_dataset_errors(tmp_path):
    with pytest.raises(InputError, match="not a directory"):
        load_dataset(tmp_path / "missing")
    with pytest.raises(InputError, match="manifest.json is missing"):
        load_dataset(tmp_path)
    (tmp_path / MANIFEST).write_text("{not json")
    with pytest.raises(InputError, match="does not parse"):
        load_dataset(tmp_path)
    (tmp_path / MANIFEST).unlink()
    generate(tmp_path, n=6, runner=ToyRunner(), progress=False, shard_size=3)
    shard = tmp_path / shard_name(1)
    shard.write_bytes(shard.read_bytes()[:100])  # a damaged file (not from a kill: atomic)
    with pytest.raises(InputError, match="shard-00001.parquet is corrupt"):
        load_dataset(tmp_path)
    # re-running the generation redoes a damaged shard
    generate(tmp_path, n=6, runner=ToyRunner(), progress=False, shard_size=3)
    assert len(load_dataset(tmp_path)) == 6


def test_an_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    for out in (f, f / "sub"):
        with pytest.raises(InputError, match="afile' is a file, not a directory"):
            generate(out, n=2, runner=ToyRunner(), progress=False)
    assert f.read_text() == "x"


def test_default_runner_needs_the_soils_green_function(tmp_path, monkeypatch):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path / "no-data"))
    with pytest.raises(InputError, match="Green's function|not available"):
        generate(tmp_path / "ds", n=2, progress=False)
    assert not (tmp_path / "ds").exists()  # refused before anything is written


def test_default_runner_is_the_full_solver(tmp_path):
    from surrogate.paths import green_dir

    assert (green_dir("ducarne2017") / "green.npz").is_file(), \
        "the shipped Green's function of ducarne2017 is missing (data/green/ducarne2017)"
    from highfi.pipeline import run

    out = generate(tmp_path, n=2, seed=9, progress=False, shard_size=1)
    df = load_dataset(out)
    m = json.loads((out / MANIFEST).read_text())
    assert m["runner"] == "highfi.pipeline.run[integrator=foh]" and len(m["green_hash"]) == 64
    for i, s in enumerate(design(2, seed=9)):
        r = run(s)
        assert r.source == "highfi-green"
        assert df.loc[i, "ppv_max_08m"] == np.float32(r.ppv_m_s["max"][6])


def test_the_dop853_runner_makes_a_set_of_its_own(tmp_path):
    """``--runner highfi-dop853``: the full solver with DOP853 (the default up to 0.3.0),
    named in the manifest as 0.3.0's sets are, so a set of the default runner (foh) is not
    resumed or grown with it; ``--runner highfi-foh`` is the default, named."""
    from surrogate.paths import green_dir

    assert (green_dir("ducarne2017") / "green.npz").is_file(), \
        "the shipped Green's function of ducarne2017 is missing (data/green/ducarne2017)"
    from highfi.pipeline import run
    from surrogate.cli import main

    out = tmp_path / "dop853"
    assert main(["dataset", "--runner", "highfi-dop853", "--n", "2", "--seed", "9", "--jobs",
                 "1", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / MANIFEST).read_text())
    assert m["runner"] == "highfi.pipeline.run"
    df = load_dataset(out)
    for i, s in enumerate(design(2, seed=9)):
        want = run(s, integrator="dop853").ppv_m_s["max"][6]
        assert df.loc[i, "ppv_max_08m"] == np.float32(want)
        assert want != run(s).ppv_m_s["max"][6]  # the default is another integrator
    with pytest.raises(InputError, match="runner"):
        generate(out, n=2, seed=9, progress=False)  # the default runner: another set
    foh = tmp_path / "foh"
    assert main(["dataset", "--runner", "highfi-foh", "--n", "1", "--seed", "9", "--jobs", "1",
                 "--out", str(foh), "--quiet"]) == 0
    generate(foh, n=1, seed=9, progress=False, jobs=1)  # the default runner resumes it
    assert read_manifest(foh)["runner"] == "highfi.pipeline.run[integrator=foh]"


# ------------------------------------------------------------------------------- packs

class _CountingRunner(ToyRunner):
    calls: list = []

    def __call__(self, scenario):
        _CountingRunner.calls.append(scenario)
        return super().__call__(scenario)


def _packed_pair(tmp_path, n=23, **kw):
    """(loose reference set, packed set): shards of 2, packs of 3 shards."""
    kw = dict(seed=4, runner=_CountingRunner(), progress=False, shard_size=2, **kw)
    ref = generate(tmp_path / "loose", n=n, pack_shards=0, **kw)
    return ref, kw


def test_packs_hold_finished_full_shards_and_read_the_same(tmp_path):
    ref, kw = _packed_pair(tmp_path)
    out = generate(tmp_path / "packed", n=23, pack_shards=3, **kw)
    files = sorted(p.name for p in out.iterdir())
    # shards 0-8 in three packs; 9 and 10 are full but their group holds the short
    # shard 11 (scenario 22 alone), so they stay loose
    assert files == [MANIFEST, "pack-00000-00002.parquet", "pack-00003-00005.parquet",
                     "pack-00006-00008.parquet"] + [shard_name(k) for k in (9, 10, 11)]
    m = json.loads((out / MANIFEST).read_text())
    assert m["format_version"] == 3 and m["output_dtype"] == "float32"
    assert [(p["first_shard"], p["last_shard"], p["start"], p["stop"]) for p in m["packs"]] \
        == [(0, 2, 0, 6), (3, 5, 6, 12), (6, 8, 12, 18)]
    df, ref_df = load_dataset(out), load_dataset(ref)
    pd.testing.assert_frame_equal(df, ref_df, check_exact=True)
    assert dataset_hash(df) == dataset_hash(ref_df)
    # a pack is one file instead of three, each mostly Parquet footer
    pack = (out / "pack-00000-00002.parquet").stat().st_size
    assert pack < 0.5 * sum((ref / shard_name(k)).stat().st_size for k in range(3))


def test_a_longer_design_keeps_its_packs(tmp_path):
    ref, kw = _packed_pair(tmp_path, n=40)
    generate(tmp_path / "grown", n=23, pack_shards=3, **kw)
    _CountingRunner.calls = []
    grown = generate(tmp_path / "grown", n=40, pack_shards=3, **kw)
    assert len(_CountingRunner.calls) == 40 - 22  # the short shard 11 is redone as full
    fresh = generate(tmp_path / "fresh", n=40, pack_shards=3, **kw)
    assert sorted(p.name for p in grown.iterdir()) == sorted(p.name for p in fresh.iterdir())
    pd.testing.assert_frame_equal(load_dataset(grown), load_dataset(ref), check_exact=True)
    for f in fresh.glob("pack-*.parquet"):  # bit for bit, the old packs and the new ones
        assert (grown / f.name).read_bytes() == f.read_bytes()


def test_a_kill_between_the_packing_steps_loses_nothing(tmp_path, monkeypatch):
    import surrogate.dataset as ds

    ref, kw = _packed_pair(tmp_path)
    ref_df = load_dataset(ref)
    real_write_json = ds.write_json

    def killed_before_listing(path, doc):
        if doc.get("packs"):
            raise KeyboardInterrupt  # the packs are written, the manifest does not list them
        real_write_json(path, doc)

    def killed_before_deleting(out, manifest):
        raise KeyboardInterrupt  # the manifest lists the packs, the shards are still there

    for name, kill in (("write_json", killed_before_listing),
                       ("_remove_packed_shards", killed_before_deleting)):
        out = tmp_path / name
        with monkeypatch.context() as mp:
            mp.setattr(ds, name, kill)
            with pytest.raises(KeyboardInterrupt):
                generate(out, n=23, pack_shards=3, **kw)
        assert len(list(out.glob("pack-*.parquet"))) == 3
        assert len(list(out.glob("shard-*.parquet"))) == 12
        pd.testing.assert_frame_equal(load_dataset(out), ref_df, check_exact=True)
        _CountingRunner.calls = []
        generate(out, n=23, pack_shards=3, **kw)  # the next run completes the step
        assert _CountingRunner.calls == []
        assert len(list(out.glob("shard-*.parquet"))) == 3
        assert len(json.loads((out / MANIFEST).read_text())["packs"]) == 3
        pd.testing.assert_frame_equal(load_dataset(out), ref_df, check_exact=True)


class _InterruptedRunner(_CountingRunner):
    """Ctrl-C (or SIGTERM, which the CLI raises as a KeyboardInterrupt) at its 16th call."""

    def __call__(self, scenario):
        if len(_CountingRunner.calls) == 15:
            raise KeyboardInterrupt
        return super().__call__(scenario)


def test_an_interrupted_run_packs_what_it_finished(tmp_path):
    ref, kw = _packed_pair(tmp_path)
    out = tmp_path / "interrupted"
    _CountingRunner.calls = []
    with pytest.raises(KeyboardInterrupt):
        generate(out, n=23, pack_shards=3, **dict(kw, runner=_InterruptedRunner()))
    # scenarios 0-13 finished (shards 0-6), 14 was in flight: shards 0-5 are in two packs,
    # shard 6 stays loose, and the manifest lists the packs and says the set is unfinished
    assert sorted(p.name for p in out.iterdir()) == [
        MANIFEST, "pack-00000-00002.parquet", "pack-00003-00005.parquet", shard_name(6)]
    m = json.loads((out / MANIFEST).read_text())
    assert m["complete"] is False and [p["stop"] for p in m["packs"]] == [6, 12]
    ref_df = load_dataset(ref)
    pd.testing.assert_frame_equal(load_dataset(out), ref_df.iloc[:14], check_exact=True)
    _CountingRunner.calls = []
    generate(out, n=23, pack_shards=3, **kw)  # the resumed run runs only what was left
    assert len(_CountingRunner.calls) == 23 - 14
    pd.testing.assert_frame_equal(load_dataset(out), ref_df, check_exact=True)
    fresh = generate(tmp_path / "fresh", n=23, pack_shards=3, **kw)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in fresh.iterdir())


def test_a_lost_pack_is_reported_and_redone(tmp_path):
    ref, kw = _packed_pair(tmp_path)
    out = generate(tmp_path / "packed", n=23, pack_shards=3, **kw)
    (out / "pack-00003-00005.parquet").unlink()
    with pytest.raises(InputError, match=r"pack pack-00003-00005.parquet \(scenarios 6-11\) "
                                         "is missing"):
        load_dataset(out)
    _CountingRunner.calls = []
    generate(out, n=23, pack_shards=3, **kw)
    assert len(_CountingRunner.calls) == 6
    pd.testing.assert_frame_equal(load_dataset(out), load_dataset(ref), check_exact=True)
    (out / "pack-00000-00002.parquet").write_bytes(b"PAR1 not a parquet file")
    with pytest.raises(InputError, match="pack pack-00000-00002.parquet is corrupt"):
        load_dataset(out)


def _store_max(mp) -> None:
    """Make ``generate`` write the "max" columns, as format versions 1 and 2 did."""
    import surrogate.dataset as ds

    mp.setattr(ds, "STORED_OUTPUT_COLUMNS", domain.OUTPUT_COLUMNS)
    mp.setattr(ds, "_STORED_J", np.arange(domain.N_OUTPUTS))
    mp.setattr(ds, "_without_max", lambda table, what: table)  # packs keep them too


def test_a_version_1_set_is_upgraded_in_place(tmp_path, monkeypatch):
    """Format version 1 stored float64 outputs, "max" columns included, in shards only.
    Re-running its command packs it; it then reads as float32-rounded numbers, the same as
    a set made today."""
    import surrogate.dataset as ds

    ref, kw = _packed_pair(tmp_path)
    old = tmp_path / "v1"
    with monkeypatch.context() as mp:
        mp.setattr(ds, "OUTPUT_DTYPE", "float64")
        _store_max(mp)
        generate(old, n=23, pack_shards=0, **kw)
    m = json.loads((old / MANIFEST).read_text())
    for key in ("output_dtype", "packs"):  # what version 1 did not write
        del m[key]
    (old / MANIFEST).write_text(json.dumps(dict(m, format_version=1)))
    v1 = load_dataset(old)
    r = toy_run(design(23, seed=4)[5])
    assert v1.loc[5, "ppv_y_03m"] == r.ppv_m_s["y"][1]  # float64, as it was stored
    _CountingRunner.calls = []
    generate(old, n=23, pack_shards=3, **kw)
    assert _CountingRunner.calls == []
    m = json.loads((old / MANIFEST).read_text())
    assert m["format_version"] == 3 and len(m["packs"]) == 3
    v2 = load_dataset(old)
    pd.testing.assert_frame_equal(v2, load_dataset(ref), check_exact=True)
    # the loose version-1 shards (9-11) are float64 on disk and read rounded
    assert v2.loc[22, "ppv_y_03m"] == np.float32(toy_run(design(23, seed=4)[22]).ppv_m_s["y"][1])
    y1, y2 = (d[list(domain.OUTPUT_COLUMNS)].to_numpy() for d in (v1, v2))
    assert 0 < np.max(np.abs(y2 / y1 - 1)) <= 2.0 ** -24


def test_a_set_stores_no_max_and_reads_it_as_the_largest_component(tmp_path):
    """Format version 3: no file holds the "max" columns; the set reads them as the
    largest of x, y and z, which is what the runner itself returned (toy_run computes its
    own "max"), as float32 like every output."""
    import pyarrow.parquet as pq

    from surrogate.dataset import MAX_COLUMNS, STORED_OUTPUT_COLUMNS

    ref, kw = _packed_pair(tmp_path)
    out = generate(tmp_path / "packed", n=23, pack_shards=3, **kw)
    assert len(MAX_COLUMNS) == 46 and len(STORED_OUTPUT_COLUMNS) == 138
    for d in (ref, out):
        for f in d.glob("*.parquet"):
            names = pq.read_schema(f).names
            assert not set(MAX_COLUMNS) & set(names) and set(STORED_OUTPUT_COLUMNS) <= set(names)
    df = load_dataset(out)
    assert list(df.columns[-domain.N_OUTPUTS:]) == list(domain.OUTPUT_COLUMNS)
    direct = np.array([[np.float32(v) for ind in (r.ppv_m_s, r.kbf_max_m_s)
                        for c in domain.OUT_COMPONENTS for v in ind[c]]
                       for r in map(toy_run, design(23, seed=4))])
    assert np.array_equal(df[list(domain.OUTPUT_COLUMNS)].to_numpy(), direct)


def _version_2_set(tmp_path, monkeypatch, kw, name="v2"):
    """A set as format version 2 wrote it: packs and shards with the "max" columns."""
    old = tmp_path / name
    with monkeypatch.context() as mp:
        _store_max(mp)
        generate(old, n=23, pack_shards=3, **kw)
    m = json.loads((old / MANIFEST).read_text())
    (old / MANIFEST).write_text(json.dumps(dict(m, format_version=2)))
    return old


def test_a_version_2_set_is_upgraded_in_place_with_the_same_numbers(tmp_path, monkeypatch):
    """Re-running a version-2 set's command rewrites its packs without the "max" columns:
    nothing is run, the set reads the same bit for bit (same dataset hash, so its models'
    records stay valid), and the packs are smaller. A kill after the first pack is
    rewritten leaves a set that reads the same too."""
    import pyarrow.parquet as pq

    import surrogate.dataset as ds

    ref, kw = _packed_pair(tmp_path)
    ref_df = load_dataset(ref)
    old = _version_2_set(tmp_path, monkeypatch, kw)
    packs = json.loads((old / MANIFEST).read_text())["packs"]
    before = {pk["file"]: (old / pk["file"]).stat().st_size for pk in packs}
    assert all(ds.MAX_COLUMNS[0] in pq.read_schema(old / f).names for f in before)
    pd.testing.assert_frame_equal(load_dataset(old), ref_df, check_exact=True)
    ds._drop_stored_max(old, packs[:1])  # what a kill after the first rewrite leaves
    pd.testing.assert_frame_equal(load_dataset(old), ref_df, check_exact=True)
    _CountingRunner.calls = []
    generate(old, n=23, pack_shards=3, **kw)
    assert _CountingRunner.calls == []
    assert json.loads((old / MANIFEST).read_text())["format_version"] == 3
    for f, size in before.items():
        assert ds.MAX_COLUMNS[0] not in pq.read_schema(old / f).names
        assert (old / f).stat().st_size < 0.9 * size
    new_df = load_dataset(old)
    pd.testing.assert_frame_equal(new_df, ref_df, check_exact=True)
    assert dataset_hash(new_df) == dataset_hash(ref_df)
    # grown by this code, a pack holds loose shards of version 2 (9-10) and new ones
    grown_ref, _ = _packed_pair(tmp_path / "grown-ref", n=40)
    _CountingRunner.calls = []
    generate(old, n=40, pack_shards=3, **kw)
    assert len(_CountingRunner.calls) == 40 - 22
    assert not set(ds.MAX_COLUMNS) & set(pq.read_schema(old / "pack-00009-00011.parquet").names)
    pd.testing.assert_frame_equal(load_dataset(old), load_dataset(grown_ref), check_exact=True)


def test_an_upgrade_refuses_a_stored_max_that_is_not_the_largest_component(tmp_path,
                                                                           monkeypatch):
    """Format version 3 cannot hold a "max" that is not the largest component: the
    upgrade stops, naming the pack, the column and the scenario, and leaves the pack as it
    was. ``result_row`` refuses a result with such a "max" (so ``run_shard`` records its
    scenario as failed)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    import surrogate.dataset as ds

    _, kw = _packed_pair(tmp_path)
    old = _version_2_set(tmp_path, monkeypatch, kw)
    f = old / "pack-00003-00005.parquet"
    t = pq.read_table(f)
    j = t.column_names.index("ppv_max_05m")
    col = t.column(j).to_numpy().copy()
    col[2] *= 1.5  # scenario 8
    ds._write_shard(f, t.set_column(j, "ppv_max_05m", pa.array(col)))
    kept = f.read_bytes()
    with pytest.raises(InputError, match=r"pack pack-00003-00005.parquet: ppv_max_05m of "
                                         r"scenario 8 is .* not the largest of x, y and z"):
        generate(old, n=23, pack_shards=3, **kw)
    assert f.read_bytes() == kept
    r = toy_run(design(1, seed=4)[0])
    r.ppv_m_s["max"] = r.ppv_m_s["max"] * 1.01
    with pytest.raises(ValueError, match="scenario 7: ppv max at 2 m is .* not the largest"):
        ds.result_row(r, 7)


# ------------------------------------------------------------------------- resume, kill

def _reference(tmp_path, n, shard_size):
    ref = generate(tmp_path / "reference", n=n, seed=5, runner=ToyRunner(), progress=False,
                   shard_size=shard_size)
    return ref, load_dataset(ref)


def test_resume_after_kill_equals_uninterrupted(tmp_path):
    n, shard_size = 40, 2
    out = tmp_path / "killed"
    script = textwrap.dedent(f"""
        from surrogate.dataset import generate
        from surrogate.toy import ToyRunner
        if __name__ == "__main__":
            generate({str(out)!r}, n={n}, seed=5, runner=ToyRunner(delay_s=0.1),
                     progress=False, shard_size={shard_size}, jobs=2)
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if len(list(out.glob("shard-*.parquet"))) >= 3:
                break
            assert proc.poll() is None, "generation ended before it could be killed"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)  # the parent and its loky workers, at once
    finally:
        proc.wait(timeout=30)
    n_shards = n // shard_size
    finished = sorted(out.glob("shard-*.parquet"))
    assert 3 <= len(finished) < n_shards, "the kill did not land in the middle"
    partial = len(load_dataset(out))
    assert partial == shard_size * len(finished)  # only whole shards survive a kill -9

    calls = []
    generate(out, n=n, seed=5, runner=ToyRunner(), shard_size=shard_size, jobs=1,
             progress=lambda done, total: calls.append(done))
    assert calls[0] == partial  # the finished shards were not redone
    ref, ref_df = _reference(tmp_path, n, shard_size)
    df = load_dataset(out)
    pd.testing.assert_frame_equal(df, ref_df, check_exact=True)
    assert dataset_hash(df) == dataset_hash(ref_df)
    for k in range(n_shards):  # bit for bit, file by file
        assert (out / shard_name(k)).read_bytes() == (ref / shard_name(k)).read_bytes()
    assert not list(out.glob(".*.tmp"))


def _stat(pid: int | str) -> tuple[str, int] | None:
    """(state, parent pid) of a process from Linux /proc, None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return fields[0], int(fields[1])


def _children(pid: int) -> list[int]:
    """Live (not zombie) child processes of ``pid``."""
    stats = {int(d.name): _stat(d.name) for d in Path("/proc").glob("[0-9]*")}
    return [c for c, st in stats.items() if st and st[1] == pid and st[0] != "Z"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_sigterm_stops_the_workers_and_keeps_the_finished_shards(tmp_path):
    """``kill PID`` (SIGTERM) of ``surrogate dataset`` unwinds like Ctrl-C: status 143, a
    one-line message, the loky workers stopped (before, they were left running without a
    parent), and the finished shards kept, whole, for the resume."""
    out = tmp_path / "termed"
    script = textwrap.dedent(f"""
        import sys
        import surrogate.cli as cli
        from surrogate.toy import ToyRunner
        if __name__ == "__main__":
            cli._runner = lambda name: ToyRunner(delay_s=0.05)
            sys.exit(cli.main(["dataset", "--runner", "toy", "--n", "400", "--seed", "5",
                               "--shard-size", "2", "--jobs", "2", "--quiet",
                               "--out", {str(out)!r}]))
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list(out.glob("shard-*.parquet"))) < 3:
            assert proc.poll() is None, "generation ended before it could be stopped"
            time.sleep(0.02)
        workers = _children(proc.pid)
        assert len(workers) >= 2  # the loky workers (and its resource tracker)
        proc.send_signal(signal.SIGTERM)
        # orphaned workers would hold stderr open, so this also times out if they outlive it
        _, err = proc.communicate(timeout=60)
    finally:
        try:  # whatever is left of the process group (nothing, if the test passes)
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=30)
    assert proc.returncode == 143, err
    assert "surrogate dataset: terminated (SIGTERM)" in err
    def left():
        return [w for w in workers if (_stat(w) or ("Z",))[0] != "Z"]

    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and left():
        time.sleep(0.1)
    assert not left(), f"worker processes {left()} outlived the terminated parent"
    finished = sorted(out.glob("shard-*.parquet"))
    assert 3 <= len(finished) < 200
    assert len(load_dataset(out)) == 2 * len(finished)
    assert not list(out.glob(".*.tmp"))


def test_loky_equals_local(tmp_path):
    _, ref_df = _reference(tmp_path, 12, 3)
    par = generate(tmp_path / "loky", n=12, seed=5, runner=ToyRunner(), progress=False,
                   shard_size=3, jobs=2, backend="loky")
    pd.testing.assert_frame_equal(load_dataset(par), ref_df, check_exact=True)


def test_dask_cluster_equals_local(tmp_path):
    import distributed  # a dependency (dask[distributed]): missing, the test fails
    _, ref_df = _reference(tmp_path, 12, 3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        out = generate(tmp_path / "dask", n=12, seed=5, runner=ToyRunner(), progress=False,
                       shard_size=3, backend="dask", scheduler=cluster.scheduler_address)
    df = load_dataset(out)
    pd.testing.assert_frame_equal(df, ref_df, check_exact=True)
    assert json.loads((out / MANIFEST).read_text())["complete"] is True


# ------------------------------------------------------------------------------ reuse

SLOW_M_S = 6.0  # the "code change" of the reuse tests touches the crossings below this


class CountingToyRunner(ToyRunner):
    """The toy solver, unchanged; counts its runs."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = []

    def __call__(self, scenario):
        self.calls.append(scenario)
        return super().__call__(scenario)


class ChangedToyRunner(ToyRunner):
    """The toy solver after a code change that doubles the indicators of the crossings
    slower than SLOW_M_S and leaves the others bit for bit; counts its runs."""

    def __init__(self, everywhere: bool = False) -> None:
        super().__init__()
        self.calls = []
        self.everywhere = everywhere  # all crossings changed

    def __call__(self, scenario):
        self.calls.append(scenario)
        r = super().__call__(scenario)
        if scenario.speed_m_s >= SLOW_M_S and not self.everywhere:
            return r
        return type(r)(r.scenario, r.distances_m, {k: 2 * v for k, v in r.ppv_m_s.items()},
                       {k: 2 * v for k, v in r.kbf_max_m_s.items()}, r.source)


def _slow(shape_idx, cont):
    return cont[:, 2] < SLOW_M_S


def _old_set(path, monkeypatch, n=120, version="0.0.1"):
    with monkeypatch.context() as mp:  # made by an older code version
        mp.setattr(highfi, "__version__", version)
        generate(path, n=n, seed=5, runner=ToyRunner(), progress=False, shard_size=20)
    return path


def test_a_set_of_0_4_0_is_not_resumed_and_its_model_leaves_steep_humps(tmp_path,
                                                                        monkeypatch):
    """0.5.0 changed the tyre's contact on steep humps: a 0.4.0 set is neither resumed nor
    reused (no cheap rule says which rows changed), and the app shows no staleness note
    for its model, which leaves humps steeper than STEEP_SLOPE to the full solver."""
    from planner.core import stale_model_notes
    from surrogate.dataset import STEEP_SLOPE, steep_limit

    old = _old_set(tmp_path / "old", monkeypatch, version="0.4.0")
    kw = {"runner": ToyRunner(), "progress": False, "shard_size": 20}
    with pytest.raises(InputError, match="0.4.0.*tyre.*steep"):
        generate(tmp_path / "b", n=120, seed=5, reuse=old, **kw)
    with pytest.raises(InputError, match="differs in: code_version.*made by code version "
                                         "0.4.0: 0.4.0 -> 0.5.0: the tyre"):
        generate(old, n=140, seed=5, **kw)   # resumed or grown in place
    assert steep_limit("0.4.0") == steep_limit("0.3.0") == STEEP_SLOPE
    assert steep_limit(highfi.__version__) is None and steep_limit("0.2.0") is None
    assert stale_model_notes({"dataset": {"code_version": "0.4.0"}}) == []


def test_reuse_runs_the_changed_scenarios_only_and_equals_a_fresh_set(tmp_path, monkeypatch):
    from surrogate.dataset import N_REUSE_CHECKS

    old = _old_set(tmp_path / "old", monkeypatch)
    runner = ChangedToyRunner()
    # the new set is also longer than the old one: the 40 new scenarios are run as well
    new = generate(tmp_path / "new", n=160, seed=5, runner=runner, progress=False,
                   shard_size=20, reuse=old, changed=_slow)
    fresh = generate(tmp_path / "fresh", n=160, seed=5, runner=ChangedToyRunner(),
                     progress=False, shard_size=20)
    a, b = load_dataset(new), load_dataset(fresh)
    assert dataset_hash(a) == dataset_hash(b)
    assert a.attrs["manifest"]["code_version"] == highfi.__version__
    _, cont = design_array(160, seed=5)
    n_slow_old = int(np.sum(cont[:120, 2] < SLOW_M_S))
    assert 20 < n_slow_old < 100  # the test means something: both kinds of rows occur
    assert len(runner.calls) == N_REUSE_CHECKS + n_slow_old + 40
    reused = a.attrs["manifest"]["reused"]
    assert reused["from_code_version"] == "0.0.1"
    assert reused["n_copied"] == 120 - n_slow_old and reused["n_run_again"] == n_slow_old
    assert len(reused["checked_bit_for_bit"]) == N_REUSE_CHECKS
    # a resumed or grown set needs no reuse, and keeps the record
    generate(tmp_path / "new", n=180, seed=5, runner=ChangedToyRunner(), progress=False,
             shard_size=20)
    assert read_manifest(tmp_path / "new")["reused"] == reused


def test_reuse_stops_when_its_rule_misses_a_change(tmp_path, monkeypatch):
    old = _old_set(tmp_path / "old", monkeypatch)
    with pytest.raises(InputError, match="rule .* misses a change: scenario .* should come "
                                         "out as stored, but.*differs"):
        generate(tmp_path / "new", n=120, seed=5, runner=ChangedToyRunner(), progress=False,
                 shard_size=20, reuse=old,
                 changed=lambda s, c: np.zeros(len(s), dtype=bool))  # "nothing changed"
    assert not (tmp_path / "new").exists()  # checked before anything was written


def test_reuse_refuses_what_it_cannot_copy(tmp_path, monkeypatch):
    old = _old_set(tmp_path / "old", monkeypatch)
    kw = {"runner": ToyRunner(), "progress": False, "shard_size": 20}
    with pytest.raises(InputError, match="is the output directory"):
        generate(old, n=120, seed=5, reuse=old, changed=_slow, **kw)
    with pytest.raises(InputError, match="another dataset.*design.seed"):
        generate(tmp_path / "a", n=120, seed=6, reuse=old, changed=_slow, **kw)
    with pytest.raises(InputError, match="code version '0.0.1'.*no rule"):
        generate(tmp_path / "b", n=120, seed=5, reuse=old, **kw)  # toy runner: no rule
    # a set of 0.2.0 is refused with the reason: every scenario changed in 0.3.0
    v020 = _old_set(tmp_path / "v020", monkeypatch, version="0.2.0")
    with pytest.raises(InputError, match="code version '0.2.0'.*cubic kernel.*afresh"):
        generate(tmp_path / "c", n=120, seed=5, reuse=v020, **kw)


def test_a_set_of_a_version_with_the_same_numbers_is_copied_in_full(tmp_path, monkeypatch):
    """A version this one reproduces (as 0.4.0 did 0.3.0's sets: only the default
    integrator changed; none since 0.5.0, so one is put in SAME_RESULTS here): its set is
    brought over whole (its rows checked bit for bit on a few), and the app does not call
    its model stale."""
    import surrogate.dataset as ds
    from planner.core import stale_model_notes
    from surrogate.dataset import N_REUSE_CHECKS

    monkeypatch.setattr(ds, "SAME_RESULTS", {"0.3.0": "0.3.0 -> this: only the default "
                                                      "vehicle integrator changed"})
    assert highfi.__version__ not in ds.SAME_RESULTS
    old = _old_set(tmp_path / "old", monkeypatch, version="0.3.0")
    runner = CountingToyRunner()
    new = generate(tmp_path / "new", n=120, seed=5, runner=runner, progress=False,
                   shard_size=20, reuse=old)
    reused = read_manifest(new)["reused"]
    assert reused["n_copied"] == 120 and reused["n_run_again"] == 0
    assert "default vehicle integrator" in reused["rule"]
    assert len(runner.calls) == N_REUSE_CHECKS
    assert dataset_hash(load_dataset(new)) == dataset_hash(load_dataset(old))
    # ... and resumed or grown in place; its manifest keeps the version that made rows
    runner = CountingToyRunner()
    generate(old, n=140, seed=5, runner=runner, progress=False, shard_size=20)
    m = read_manifest(old)
    assert m["code_version"] == highfi.__version__ and m["earlier_code_versions"] == ["0.3.0"]
    assert len(runner.calls) == N_REUSE_CHECKS + 20 and len(load_dataset(old)) == 140
    generate(old, n=140, seed=5, runner=runner, progress=False, shard_size=20)
    assert len(runner.calls) == N_REUSE_CHECKS + 20  # now of this version: no check
    assert read_manifest(old)["earlier_code_versions"] == ["0.3.0"]
    # unless the claim is wrong: the stored rows are run again first
    wrong = _old_set(tmp_path / "wrong", monkeypatch, version="0.3.0")
    with pytest.raises(InputError, match="made by code version 0.3.0.*should come out as "
                                         "stored"):
        generate(wrong, n=140, seed=5, runner=ChangedToyRunner(everywhere=True),
                 progress=False, shard_size=20)
    assert read_manifest(wrong)["code_version"] == "0.3.0"  # left as it was
    assert stale_model_notes({"dataset": {"code_version": "0.3.0"}}) == []
    monkeypatch.setattr(ds, "SAME_RESULTS", {})
    assert "code version 0.2.0" in stale_model_notes({"dataset": {"code_version": "0.2.0"}})[0]
