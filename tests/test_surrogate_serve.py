"""Many scenarios answered as the app answers one (surrogate/serve.py, ``surrogate predict
--scenarios-csv``): the surrogate where its accuracy gate lets it and the full solver
elsewhere, a run interrupted and resumed from its checkpoint gives what an uninterrupted one
gives, a checkpoint of another solver is refused, and bad CSV input names line and column."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from highfi.errors import InputError
from highfi.pipeline import data_dir, run
from highfi.scenario import Scenario
from surrogate import load_model
from surrogate.cli import main
from surrogate.dataset import arrays, scenarios_from_arrays
from surrogate.gate import gate_dir
from surrogate.serve import (
    FULL_SOLVER,
    SURROGATE,
    SolverStamp,
    read_checkpoint,
    read_scenarios_csv,
    results_table,
    serve,
)
from surrogate.toy import ToyRunner

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def gated(toy_checkpoint, tmp_path_factory):
    """The toy checkpoint (tests/conftest.py) with an accuracy gate at loose targets, so
    that it answers some toy scenarios and not others: (model directory, scenarios, which
    of them it answers)."""
    data, df, plain = toy_checkpoint
    out = shutil.copytree(plain, tmp_path_factory.mktemp("serve") / "gated")
    gate_dir(out, data, median_pct=20, p95_pct=40, echo=None)
    model = load_model(out)
    s, c, _ = arrays(df)
    pick = np.arange(0, len(s), 20)   # 20 scenarios
    scenarios = scenarios_from_arrays(s[pick], c[pick])
    answered = model.answered(model.predict_arrays(s[pick], c[pick]))
    assert answered.any() and not answered.all()
    return out, scenarios, answered


class Counting:
    """The toy's own answer (its "full solver"), counting calls; raises KeyboardInterrupt
    at call number ``stop_at`` (1-based) to stand for an interruption."""

    def __init__(self, stop_at: int | None = None):
        self.calls, self.stop_at = 0, stop_at

    def __call__(self, scenario):
        self.calls += 1
        if self.stop_at is not None and self.calls == self.stop_at:
            raise KeyboardInterrupt
        return ToyRunner()(scenario)


def _same(a, b) -> bool:
    return (a.source == b.source and a.scenario == b.scenario
            and all(np.array_equal(x[c], y[c]) for x, y in ((a.ppv_m_s, b.ppv_m_s),
                                                              (a.kbf_max_m_s, b.kbf_max_m_s))
                    for c in ("x", "y", "z", "max")))


def test_served_is_the_surrogate_where_it_answers_and_the_solver_elsewhere(gated):
    path, scenarios, answered = gated
    model = load_model(path)
    solver = Counting()
    served = serve(model, scenarios, solver=solver, progress=False)
    alone = model.predict(scenarios)
    assert solver.calls == int((~answered).sum())
    for r, a, yes, s in zip(served, alone, answered, scenarios, strict=True):
        if yes:
            assert r.source == SURROGATE and _same(r, a)
        else:
            truth = ToyRunner()(s)
            assert _same(r, truth) and not _same(r, a)
    # fallback=False is the surrogate's answer everywhere, and the solver is not called
    assert all(_same(r, a) for r, a in zip(serve(model, scenarios, fallback=False,
                                                solver=Counting(stop_at=1)), alone, strict=True))


def test_an_interrupted_run_resumes_from_its_checkpoint(gated, tmp_path, monkeypatch,
                                                        green_data_dir):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(green_data_dir))
    path, scenarios, answered = gated
    model = load_model(path)
    n_full = int((~answered).sum())
    assert n_full >= 3
    whole = serve(model, scenarios, solver=Counting(), progress=False)
    ck = tmp_path / "out.csv.partial.jsonl"
    with pytest.raises(KeyboardInterrupt):
        serve(model, scenarios, checkpoint=ck, solver=Counting(stop_at=3), progress=False)
    lines = ck.read_text().splitlines()
    assert len(lines) == 1 + 2   # the stamp, then the two results finished
    # a kill -9 in the middle of a line: that line is lost, nothing else
    with open(ck, "a") as fh:
        fh.write(lines[-1][: len(lines[-1]) // 2])
    assert len(read_checkpoint(ck, scenarios, SolverStamp.of(model.soil))) == 2
    solver = Counting()
    resumed = serve(model, scenarios, checkpoint=ck, solver=solver, progress=False)
    assert solver.calls == n_full - 2
    assert all(_same(a, b) for a, b in zip(resumed, whole, strict=True))
    # the torn line did not swallow the next ones: every full-solver result is on file now
    assert len(read_checkpoint(ck, scenarios, SolverStamp.of(model.soil))) == n_full
    solver = Counting()
    serve(model, scenarios, checkpoint=ck, solver=solver, progress=False)
    assert solver.calls == 0
    # another list: a line is used only for the very scenario it was computed for
    solver = Counting()
    again = serve(model, scenarios[::-1], checkpoint=ck, solver=solver, progress=False)
    assert all(_same(a, b) for a, b in zip(again, whole[::-1], strict=True))
    assert solver.calls == n_full   # (20 scenarios reversed: no index keeps its scenario)
    # a checkpoint of another solver is refused, not mixed in
    head = json.loads(lines[0])
    ck.write_text("\n".join([json.dumps(dict(head, code_version="0.0.1"))] + lines[1:]) + "\n")
    with pytest.raises(InputError, match="code version 0.0.1"):
        serve(model, scenarios, checkpoint=ck, solver=Counting(), progress=False)
    ck.write_text("shape,height_mm\n")
    with pytest.raises(InputError, match="not a checkpoint"):
        serve(model, scenarios, checkpoint=ck, solver=Counting(), progress=False)


def test_two_jobs_give_what_one_gives(gated, tmp_path, monkeypatch, green_data_dir):
    """Full-solver runs in two loky processes (the real highfi.run on the test Green's
    function, which the workers load from the data directory), checkpointed as they
    finish in any order: the same results, bit for bit, in the scenarios' order (loky gives
    each worker one BLAS thread, this process has its default; the vehicle runs on one
    thread either way, highfi.blas). The workers are started
    first in another data directory, as a test before may have left them: loky reuses
    them, and they must still use the caller's Green's function."""
    import os

    from joblib import Parallel, delayed

    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path / "elsewhere"))
    Parallel(n_jobs=2, backend="loky")(delayed(os.getpid)() for _ in range(4))
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(green_data_dir))
    path, scenarios, answered = gated
    model = load_model(path)
    some = [scenarios[i] for i in np.flatnonzero(~answered)[:4]]
    one = serve(model, some, progress=False)
    ck = tmp_path / "two.partial.jsonl"
    two = serve(model, some, jobs=2, checkpoint=ck, progress=False)
    assert [r.source for r in two] == [FULL_SOLVER] * 4
    assert all(_same(a, b) for a, b in zip(one, two, strict=True))
    assert len(read_checkpoint(ck, some, SolverStamp.of(model.soil))) == 4
    with pytest.raises(InputError, match="jobs = 0"):
        serve(model, some, jobs=0)


def test_without_a_surrogate_the_solver_answers_all(gated):
    _, scenarios, _ = gated
    solver = Counting()
    res = serve(None, scenarios[:4], solver=solver, progress=False)
    assert solver.calls == 4 and all(_same(r, ToyRunner()(s))
                                     for r, s in zip(res, scenarios[:4], strict=True))
    with pytest.raises(InputError, match="fallback=False needs a surrogate"):
        serve(None, scenarios, fallback=False)
    mixed = [scenarios[0], Scenario(scenarios[1].hump, 10.0, soil="example-site")]
    with pytest.raises(InputError, match="2 soils"):
        serve(None, mixed, solver=solver)


def test_a_missing_green_function_says_what_to_do(gated, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(tmp_path / "empty"))
    path, scenarios, answered = gated
    src = tmp_path / "in.csv"
    _csv(src, scenarios)
    assert main(["predict", "--model", str(path), "--scenarios-csv", str(src)]) == 2
    err = capsys.readouterr().err
    assert "has no Green's functions" in err and "--surrogate-only" in err
    assert main(["predict", "--model", str(path), "--scenarios-csv", str(src),
                 "--surrogate-only"]) == 0


def _csv(path, scenarios) -> None:
    rows = [{k: d[k] for k in ("shape", "height_mm", "length_m", "speed_kmh", "tyre_factor")}
            for d in (s.to_dict() for s in scenarios)]
    pd.DataFrame(rows).to_csv(path, index=False)


def test_the_cli_serves_a_csv_file_with_the_real_full_solver(gated, tmp_path, monkeypatch,
                                                             green_data_dir, capsys):
    """With the test Green's function as ducarne2017's: the rows the gate sends away are
    highfi.run's answers, the others the surrogate's, in the CSV and in the JSON."""
    monkeypatch.setenv("HUMPVIB_DATA_DIR", str(green_data_dir))
    path, scenarios, answered = gated
    yes, no = int(np.flatnonzero(answered)[0]), int(np.flatnonzero(~answered)[0])
    # the CSV's rounded values (6 digits, the document's) are new scenarios: take the
    # gate's answer for them from the model, not from the fixture
    src = tmp_path / "in.csv"
    _csv(src, [scenarios[yes], scenarios[no]])
    rows = read_scenarios_csv(src)
    model = load_model(path)
    want = model.answered(model.predict_with_arrays(rows)[1])
    out = tmp_path / "out.csv"
    from surrogate.predict import SurrogateModel

    passes = []
    real = SurrogateModel.predict_with_arrays
    monkeypatch.setattr(SurrogateModel, "predict_with_arrays",
                        lambda self, sc: passes.append(len(sc)) or real(self, sc))
    assert main(["predict", "--model", str(path), "--scenarios-csv", str(src),
                 "--out", str(out)]) == 0
    assert passes == [2]   # one forward pass decides and answers
    monkeypatch.setattr(SurrogateModel, "predict_with_arrays", real)
    err = capsys.readouterr().err
    assert f"2 scenarios of soil ducarne2017: {int(want.sum())} answered by the surrogate" in err
    table = pd.read_csv(out)
    assert not (tmp_path / "out.csv.partial.jsonl").exists()
    refs = [a if w else run(row, method="green")
            for row, a, w in zip(rows, model.predict(rows), want, strict=True)]
    # (the test Green's function has receivers at fewer distances than the surrogate's 23)
    assert len(table) == sum(len(r.distances_m) for r in refs)
    for k, ref in enumerate(refs):
        part = table[table.scenario == k]
        assert set(part.source) == {SURROGATE if want[k] else FULL_SOLVER}
        assert list(part.answered) == [bool(want[k])] * len(ref.distances_m)
        assert list(part.distance_m) == list(ref.distances_m)
        # the table's 6 significant digits: a relative rounding error of at most 5e-6
        np.testing.assert_allclose(part.kbf_max_max_mm_s, 1e3 * ref.kbf_max_m_s["max"],
                                   rtol=5e-6)
        np.testing.assert_allclose(part.ppv_y_mm_s, 1e3 * ref.ppv_m_s["y"], rtol=5e-6)
    # every row from the full solver: highfi.run's documents, no model needed
    out_full = tmp_path / "full.json"
    assert main(["predict", "--scenarios-csv", str(src), "--out", str(out_full),
                 "--full-solver-only"]) == 0
    assert json.loads(out_full.read_text()) == [run(r, method="green").to_dict() for r in rows]
    assert ("2 scenarios of soil ducarne2017: 0 answered by the surrogate, 2 by the full "
            "solver, in") in capsys.readouterr().err
    # JSON: the result documents of section 4, one per row
    out_json = tmp_path / "out.json"
    assert main(["predict", "--model", str(path), "--scenarios-csv", str(src),
                 "--out", str(out_json), "--surrogate-only"]) == 0
    docs = json.loads(out_json.read_text())
    assert [d["source"] for d in docs] == [SURROGATE, SURROGATE]
    assert docs == [r.to_dict() for r in model.predict(rows)]
    if not want.all():
        assert "may miss its accuracy target" in capsys.readouterr().err


def test_results_table_has_one_row_per_scenario_and_distance(gated):
    path, scenarios, answered = gated
    model = load_model(path)
    res = model.predict(scenarios[:3])
    t = results_table(res, answered[:3])
    assert len(t) == 3 * 23 and list(t.distance_m[:23]) == list(range(2, 25))
    np.testing.assert_allclose(t.ppv_max_mm_s[23:46], 1e3 * res[1].ppv_m_s["max"], rtol=5e-6)
    assert list(t.answered[::23]) == list(answered[:3])


@pytest.mark.parametrize("text, match", [
    ("shape,height_mm,length_m,speed_kmh,tyre\nflat-top,54,1.7,30,1\n",
     "unknown column.*'tyre'"),
    ("shape,height_mm,length_m,speed_kmh,tyre_factor\nflat-top,54,1.7,thirty,1\n",
     "line 2: speed_kmh = 'thirty' is not a number"),
    ("shape,height_mm,length_m,speed_kmh,tyre_factor\nflat-top,54,1.7,30,1\n"
     "watts,900,3.6,30,1\n", "line 3: height_mm = 900.*mm"),
    ("shape,height_mm,length_m\nwatts,300,0.5\n",
     r"line 2: height_mm = 300 mm is too large for a circular \(Watts\) hump of length 0.5 m; "
     r"allowed range \(0, 250\) mm"),
    ("shape,height_mm,length_m,speed_kmh,tyre_factor\ncone,54,1.7,30,1\n", "line 2: shape"),
    ("shape,height_mm\nflat-top,54,1.7\n", "line 2: more values"),
    ("shape,height_mm\n\nflat-top,54,1.7\n", "line 3: more values"),  # the file's line
    ("shape,height_mm,length_m,speed_kmh\nhalf-sine,100,5\n",
     "line 2: 3 values for the header's 4 columns; leave a cell empty"),
    ("shape,height_mm,length_m,speed_kmh,tyre_factor\n", "no scenarios"),
    ("", "empty file"),
])
def test_bad_csv_input_names_the_line_and_the_column(tmp_path, text, match):
    p = tmp_path / "s.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        read_scenarios_csv(p)


def test_files_that_are_no_utf8_csv_are_named(tmp_path):
    p = tmp_path / "excel.csv"
    p.write_bytes("shape,height_mm\nflat-top,54\n# Fl\u00e4che\n".encode("cp1252"))
    with pytest.raises(InputError, match=r"--scenarios-csv: .*excel.csv' is not UTF-8 text "
                                         r"\(byte 0xe4 at position 32\); save it as UTF-8"):
        read_scenarios_csv(p)
    with pytest.raises(InputError, match="is a directory; give a file"):
        read_scenarios_csv(tmp_path)


def test_a_list_is_answered_for_one_soil(tmp_path, capsys):
    """The shipped surrogates (data/models/): a list whose soil column names one soil is
    answered by that soil's surrogate; one that names two, or another soil than --soil or
    --model's, is refused at its first such line."""
    def predict(rows: list[str], *flags) -> tuple[int, str]:
        p = tmp_path / "s.csv"
        p.write_text("shape,speed_kmh,soil\n" + "".join(f"flat-top,30,{r}\n" for r in rows))
        capsys.readouterr()
        rc = main(["predict", "--scenarios-csv", str(p), "--surrogate-only", *flags])
        return rc, capsys.readouterr().err

    rc, err = predict(["example-site", ""])
    assert rc == 0 and "2 scenarios of soil example-site" in err
    rc, err = predict(["", ""])
    assert rc == 0 and "2 scenarios of soil ducarne2017" in err
    rc, err = predict(["ducarne2017", "example-site"])
    assert rc == 2 and "its soil column names ducarne2017, example-site; one soil per" in err
    rc, err = predict(["", "example-site"], "--soil", "ducarne2017")
    assert rc == 2 and ("line 3: soil = 'example-site' in its soil column, but the list is "
                        "answered for soil 'ducarne2017' (--soil)") in err
    rc, err = predict(["example-site"], "--model", str(data_dir() / "models" / "ducarne2017"))
    assert rc == 2 and "(--model's soil)" in err
    rc, err = predict(["nosuch"])
    assert rc == 2 and ("its soil column: soil 'nosuch' has no registered surrogate" in err
                        and "registered: ducarne2017, example-site" in err)


def test_the_soil_of_one_prediction_is_an_id_or_a_soil_file(capsys):
    assert main(["predict", "--soil", str(data_dir() / "soils" / "example_site.toml"),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["scenario"]["soil"] == "example-site"
    assert main(["predict", "--soil", "nosuch"]) == 2
    assert ("--soil: soil 'nosuch' has no registered surrogate"
            in capsys.readouterr().err)
    assert main(["predict", "--soil", "example-site", "--model",
                 str(data_dir() / "models" / "ducarne2017")]) == 2
    assert "is the surrogate of soil 'ducarne2017'; give one of them" in capsys.readouterr().err


def test_csv_defaults_and_the_soil(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("shape,speed_kmh\nhalf-sine,45\n")
    (s,) = read_scenarios_csv(p, soil="example-site")
    assert (s.hump.height_m, s.hump.length_m, s.speed_kmh, s.soil) == (0.1, 3.6, 45.0,
                                                                         "example-site")


def test_cli_refusals(gated, tmp_path, capsys):
    path, scenarios, _ = gated
    src = tmp_path / "in.csv"
    _csv(src, scenarios[:2])
    for argv, match in [
        (["--scenarios-csv", str(src), "--speed-kmh", "50"], "--speed-kmh: the scenarios come"),
        (["--scenarios-csv", str(src), "--out", str(tmp_path / "o.txt")], "allowed suffixes"),
        (["--scenarios-csv", str(src), "--out", str(tmp_path / "no" / "o.csv")],
         "does not exist"),
        (["--out", str(tmp_path / "o.csv")], "--out goes with --scenarios-csv"),
        (["--jobs", "2"], "--jobs goes with --scenarios-csv"),
        (["--scenarios-csv", str(src), "--surrogate-only", "--full-solver-only"],
         "give one of them"),
        (["--scenarios-csv", str(src), "--full-solver-only"], "leave out --model"),
        (["--scenarios-csv", str(tmp_path / "missing.csv")], "does not exist"),
    ]:
        capsys.readouterr()
        assert main(["predict", "--model", str(path), *argv]) == 2
        assert match in capsys.readouterr().err
