"""Many scenarios answered the way the app answers one (``surrogate predict --scenarios-csv``).

The surrogate alone does not meet the accuracy target's 95th percentile (docs/surrogate.md);
what the app serves does, because its accuracy gate (:mod:`surrogate.gate`) sends the
scenarios where the surrogate may miss the target to the full solver. :func:`serve` does the
same for a list: one batched forward pass, then ``highfi.run`` (the Green's-function path)
for every scenario the model does not answer (outside its domain, or outside its gate;
:func:`fill_from_full_solver` is that second step alone). A result's ``source`` says
which answered it ("surrogate" or "highfi-green").

The full solver takes 0.2-0.4 s per scenario here, so a long list can take minutes. With a
``checkpoint`` file, every full-solver result is appended to it as one JSON line (flushed and
fsync'ed) as soon as it is computed; the same call after an interruption (Ctrl-C, ``kill
-9``) reads the file back and computes only the missing scenarios. A line that was being
written when the process died is ignored. The file's first line records the full solver's
code version and Green's-function hash: a checkpoint from another solver or soil is refused,
never silently mixed in. JSON keeps a float's every bit (``repr``), so a resumed list is
the same as an uninterrupted one.

:func:`read_scenarios_csv` and :func:`results_table` are the CSV edges (document units: mm,
m, km/h, mm/s).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from highfi.errors import InputError, check_range
from highfi.scenario import COMPONENTS, OPTIONAL_KEYS, SCENARIO_KEYS, Result, Scenario

#: what answered a scenario (``Result.source``)
SURROGATE, FULL_SOLVER = "surrogate", "highfi-green"
_INDICATORS = (("ppv", "ppv_m_s"), ("kbf_max", "kbf_max_m_s"))
_OUT_COMPONENTS = (*COMPONENTS, "max")


# ---------------------------------------------------------------------------- CSV in
_SHORT = object()  # a row's value for a header column it has no cell for


def read_scenarios_csv(path: str | Path, soil: str | None = None) -> list[Scenario]:
    """The scenarios of a CSV file (:func:`scenarios_from_csv_text`); :class:`InputError`
    for a file that does not exist."""
    return scenarios_from_csv_text(read_text_file(path, "--scenarios-csv"), soil,
                                   name=str(path))


def read_text_file(path: str | Path, what: str) -> str:
    """The text of a UTF-8 file (a byte-order mark is dropped); :class:`InputError`, naming
    ``what`` (the flag), for a path that does not exist, is a directory or is not UTF-8."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what}: {str(p)!r} is a directory; give a file")
    if not p.is_file():
        raise InputError(f"{what}: {str(p)!r} does not exist")
    try:
        return p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{what}: {str(p)!r} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x}"
                         f" at position {exc.start}); save it as UTF-8 (in a spreadsheet: "
                         "CSV UTF-8)") from None


def csv_soils(text: str) -> list[tuple[int, str]] | None:
    """(line, value) of the ``soil`` column of scenarios CSV text (stripped, row by row;
    the line the row ends on), or None if it has no such column."""
    reader = csv.DictReader(io.StringIO(text.removeprefix("\ufeff")))
    header = [h.strip() for h in (reader.fieldnames or [])]
    if "soil" not in header:
        return None
    key = (reader.fieldnames or [])[header.index("soil")]
    return [(reader.line_num, (row.get(key) or "").strip()) for row in reader]


def scenarios_from_csv_text(text: str, soil: str | None = None, *, name: str = "CSV"
                            ) -> list[Scenario]:
    """The scenarios of CSV text: a header row with ``shape, height_mm, length_m,
    speed_kmh, tyre_factor`` (and optionally ``vehicle``, ``soil``, ``contact``; other
    columns are refused; a missing column, or an empty cell, takes the seed's default, as in
    the result document; a row with fewer cells than the header is refused), one scenario
    per row, in the units of the result document. ``soil`` fills a missing soil column.
    Every bad value is an :class:`InputError` that names the file (``name``), the line and
    the column."""
    allowed = SCENARIO_KEYS + OPTIONAL_KEYS
    reader = csv.DictReader(io.StringIO(text.removeprefix("\ufeff")), restval=_SHORT)
    header = [h.strip() for h in (reader.fieldnames or [])]
    if not header:
        raise InputError(f"{name}: empty file; expected a header row with columns "
                         f"{', '.join(allowed)}")
    unknown = [h for h in header if h not in allowed]
    if unknown:
        raise InputError(f"{name}: unknown column(s) {', '.join(map(repr, unknown))}; "
                         f"allowed: {', '.join(allowed)}")
    scenarios = []
    for row in reader:
        line = reader.line_num   # the file's line the row ends on (blank lines counted)
        if None in row:
            raise InputError(f"{name}, line {line}: more values than the header's "
                             f"{len(header)} columns")
        if _SHORT in row.values():
            n = sum(v is not _SHORT for v in row.values())
            raise InputError(f"{name}, line {line}: {n} values for the header's "
                             f"{len(header)} columns; leave a cell empty (a,,c) for the "
                             "seed's default")
        doc = {k.strip(): v.strip() for k, v in row.items() if v and v.strip()}
        for k in ("height_mm", "length_m", "speed_kmh", "tyre_factor"):
            if k in doc:
                try:
                    doc[k] = float(doc[k])
                except ValueError:
                    raise InputError(f"{name}, line {line}: {k} = {doc[k]!r} is not a "
                                     "number") from None
        if soil is not None:
            doc.setdefault("soil", soil)
        try:
            scenarios.append(Scenario.from_dict(doc))
        except InputError as e:
            raise InputError(f"{name}, line {line}: {e}") from None
    if not scenarios:
        raise InputError(f"{name}: no scenarios (a header row and no data rows)")
    return scenarios


# ---------------------------------------------------------------------- checkpoint
@dataclass(frozen=True)
class SolverStamp:
    """What a full-solver result depends on besides its scenario: the code version and
    the Green's functions (their hash)."""

    code_version: str
    green_hash: str | None

    @classmethod
    def of(cls, soil: str) -> SolverStamp:
        import highfi
        from surrogate.dataset import default_green_hash

        return cls(highfi.__version__, default_green_hash(soil))

    def as_dict(self) -> dict:
        return {"code_version": self.code_version, "green_hash": self.green_hash}


def scenario_id(s: Scenario) -> list:
    """A scenario's every input, exactly (floats as they are, not rounded as in its
    document): what a checkpoint line must match to be reused."""
    h = s.hump
    return [h.shape, h.height_m, h.length_m, h.plateau_m, s.speed_m_s, s.tyre_factor,
            s.vehicle, s.soil, s.contact]


def _result_line(index: int, res: Result) -> str:
    return json.dumps({"index": index, "scenario": scenario_id(res.scenario),
                       "source": res.source, "distances_m": [float(d) for d in res.distances_m],
                       **{key: {c: [float(x) for x in res_map[c]] for c in _OUT_COMPONENTS}
                          for key, res_map in (("ppv_m_s", res.ppv_m_s),
                                               ("kbf_max_m_s", res.kbf_max_m_s))}})


def read_checkpoint(path: Path, scenarios: Sequence[Scenario], stamp: SolverStamp
                    ) -> dict[int, Result]:
    """The full-solver results a checkpoint holds for ``scenarios`` (by index; a line
    whose scenario is not the one at its index is not used). :class:`InputError` for a
    checkpoint of another code version or Green's function."""
    if not path.is_file():
        return {}
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().split("\n")
    try:
        head = json.loads(lines[0])
    except json.JSONDecodeError:
        head = None
    if not isinstance(head, dict) or "code_version" not in head:
        raise InputError(f"{path} is not a checkpoint of `surrogate predict --scenarios-csv` "
                         "(its first line is not the solver's stamp); remove it or choose "
                         "another --out")
    if head != stamp.as_dict():
        raise InputError(
            f"{path} holds full-solver results of code version {head.get('code_version')} "
            f"with Green's functions {head.get('green_hash')}, and the solver now is "
            f"{stamp.code_version} with {stamp.green_hash}; remove the file to compute them "
            "again (or choose another --out)")
    done: dict[int, Result] = {}
    for text in lines[1:]:
        try:
            d = json.loads(text)
            i = int(d["index"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue   # the line in flight when the process died, or an empty one
        if 0 <= i < len(scenarios) and d.get("scenario") == scenario_id(scenarios[i]):
            s = scenarios[i]
            done[i] = Result(s, np.asarray(d["distances_m"]),
                             {c: np.asarray(v) for c, v in d["ppv_m_s"].items()},
                             {c: np.asarray(v) for c, v in d["kbf_max_m_s"].items()},
                             d.get("source", FULL_SOLVER))
    return done


class _Appender:
    """Appends lines to the checkpoint, each flushed and fsync'ed (or does nothing)."""

    def __init__(self, path: Path | None, stamp: SolverStamp | None):
        self.fh = None
        if path is None:
            return
        new = not path.is_file() or path.stat().st_size == 0
        self.fh = open(path, "a", encoding="utf-8")
        if new:
            self.write(json.dumps(stamp.as_dict()))
        else:   # a torn last line must not swallow the next one
            with open(path, "rb") as fh:
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":
                    self.fh.write("\n")

    def write(self, line: str) -> None:
        if self.fh is None:
            return
        self.fh.write(line + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()


# -------------------------------------------------------------------------- serve
@dataclass(frozen=True)
class FullSolver:
    """The reference answer: ``highfi.run`` through the Green's functions in
    ``green_file``. The file is resolved once, in the calling process (:meth:`of`), so that
    worker processes use the same one whatever their environment (a reused loky worker
    keeps the ``HUMPVIB_DATA_DIR`` it was started with)."""

    green_file: Path

    @classmethod
    def of(cls, soil: str) -> FullSolver:
        """The solver of a soil's stored Green's functions; :class:`InputError` (with the
        command that computes them) if there are none."""
        from highfi.pipeline import get_green, green_path

        get_green(soil)   # checks that they exist and can be read
        return cls(green_path(soil).resolve())

    def __call__(self, scenario: Scenario) -> Result:
        from highfi.pipeline import run

        return run(scenario, method="green", green=self.green_file)


def serve(model, scenarios: Sequence[Scenario], *, fallback: bool = True,
          answered: np.ndarray | None = None, **solve) -> list[Result]:
    """One Result per scenario, in order: the surrogate's where ``model.answered`` (in its
    domain and within its accuracy gate), the full solver's elsewhere
    (:func:`fill_from_full_solver`, which takes the keywords ``solve``: ``checkpoint``,
    ``solver``, ``jobs``, ``progress``).

    ``model=None``: the full solver answers every scenario. ``answered``: which scenarios
    the surrogate answers, if the caller has its own rule (the app adds its spread
    threshold, ``planner.core.app_answers``); default ``model.answered``.
    ``fallback=False``: the surrogate's for all (what ``model.predict`` gives). A caller
    that has the prediction already (to decide, or to report) calls
    :func:`fill_from_full_solver` on it instead, so the list is not predicted twice."""
    scenarios = list(scenarios)
    if model is None:
        if not fallback:
            raise InputError("serve: fallback=False needs a surrogate (model is None)")
        soils = {s.soil for s in scenarios}
        if len(soils) > 1:
            raise InputError(f"serve: the scenarios are of {len(soils)} soils "
                             f"({', '.join(sorted(soils))}); give one soil per call")
        return fill_from_full_solver([None] * len(scenarios), scenarios,
                                     range(len(scenarios)), next(iter(soils), None), **solve)
    results, pred = model.predict_with_arrays(scenarios)
    if not fallback or not scenarios:
        return results
    ok = model.answered(pred) if answered is None else np.asarray(answered, dtype=bool)
    if ok.shape != (len(scenarios),):
        raise InputError(f"serve: answered has shape {ok.shape}, expected "
                         f"({len(scenarios)},)")
    # predict_with_arrays refused scenarios of another soil than the model's
    return fill_from_full_solver(results, scenarios, np.flatnonzero(~ok), model.soil, **solve)


def fill_from_full_solver(results: list, scenarios: Sequence[Scenario], todo, soil: str | None,
                          *, checkpoint: str | Path | None = None,
                          solver: Callable[[Scenario], Result] | None = None, jobs: int = 1,
                          progress: bool | Callable[[int, int], None] = True) -> list:
    """``results`` (one per scenario) with the entries at the indices ``todo`` replaced by
    the full solver's (``solver``; default :class:`FullSolver` of ``soil``, the soil of
    every scenario in ``todo``).

    ``checkpoint``: a JSON-lines file that keeps the full-solver results as they come, so
    an interrupted call, repeated, computes only the missing ones (module docstring).
    ``jobs``: full-solver runs side by side (joblib's loky processes; each loads the
    Green's functions once). ``progress``: a tqdm bar over the full-solver runs (True),
    none (False), or a callback ``progress(done, total)``."""
    jobs = int(check_range("jobs", jobs, 1, 256, "processes"))
    results, todo = list(results), [int(i) for i in todo]
    if not todo:
        return results
    path = None if checkpoint is None else Path(checkpoint)
    stamp = None if path is None else SolverStamp.of(soil)
    done = {} if path is None else read_checkpoint(path, scenarios, stamp)
    done = {i: done[i] for i in todo if i in done}
    for i, r in done.items():
        results[i] = r
    left = [i for i in todo if i not in done]
    if left and solver is None:
        solver = FullSolver.of(soil)
    bar = _bar(progress, len(todo), len(done))
    out = _Appender(path if left else None, stamp)
    try:
        for i, r in _solved(solver, scenarios, left, jobs):
            results[i] = r
            out.write(_result_line(i, r))
            bar(1)
    finally:
        out.close()
        bar(None)
    return results


def _solve_one(solver, i: int, scenario: Scenario) -> tuple[int, Result]:
    try:
        return i, solver(scenario)
    except InputError as e:
        raise InputError(f"scenario {i} ({scenario.to_dict()}): {e}") from None


def _solved(solver, scenarios, indices: list[int], jobs: int):
    """(index, result) of each of ``indices``, as they finish (in order for one job)."""
    if jobs == 1 or len(indices) < 2:
        for i in indices:
            yield _solve_one(solver, i, scenarios[i])
        return
    from joblib import Parallel, delayed

    yield from Parallel(n_jobs=min(jobs, len(indices)), backend="loky",
                        return_as="generator_unordered")(
        delayed(_solve_one)(solver, i, scenarios[i]) for i in indices)


def _bar(progress, total: int, initial: int) -> Callable[[int | None], None]:
    """``step(1)`` after each full-solver run, ``step(None)`` at the end."""
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=initial, unit="scenario", desc="full solver")
        return lambda n: bar.close() if n is None else bar.update(n)
    if callable(progress):
        count = [initial]

        def step(n):
            if n is not None:
                count[0] += n
                progress(count[0], total)
        return step
    return lambda n: None


# --------------------------------------------------------------------------- out
def results_table(results: Sequence[Result], answered: Sequence[bool] | None = None):
    """A pandas DataFrame, one row per scenario and distance: the scenario's inputs (document
    units), ``source``, ``in_domain`` (surrogate rows), ``answered`` (if given: whether the
    accuracy gate lets the surrogate answer), ``distance_m``, then ``ppv_<c>_mm_s`` and
    ``kbf_max_<c>_mm_s`` for c in x, y, z, max, to 6 significant digits (as in the result
    document)."""
    import pandas as pd

    rows = []
    for k, res in enumerate(results):
        sc = res.scenario.to_dict()
        head = {"scenario": k, **sc, "source": res.source, "in_domain": res.in_domain}
        if answered is not None:
            head["answered"] = bool(answered[k])
        for j, d in enumerate(res.distances_m):
            row = dict(head, distance_m=float(d))
            for name, attr in _INDICATORS:
                vals = getattr(res, attr)
                for c in _OUT_COMPONENTS:
                    row[f"{name}_{c}_mm_s"] = float(f"{1e3 * vals[c][j]:.6g}")
            rows.append(row)
    return pd.DataFrame(rows)
