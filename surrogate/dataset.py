"""Training sets: a design of experiments run through the full solver, in resumable shards.

``design(n, seed, bounds)`` draws scenarios from a scrambled Sobol sequence (or a Latin
hypercube) over shape x height x length x speed x tyre factor (:mod:`surrogate.domain`).
The continuous inputs are uniform in their logarithm (each spans a factor 7-10 and the
accuracy target is relative); the shape is the first coordinate cut in three. With Sobol,
``design(n, seed)`` is a prefix of ``design(m, seed)`` for m > n.

``generate(out_dir, soil, n, seed, ...)`` runs every scenario through a runner (default:
``highfi.pipeline.run(scenario, method="green", soil=...)``) and writes::

    out_dir/manifest.json          inputs, outputs, code version, soil id, Green's-function
                                   hash, design parameters, the shard table
    out_dir/shard-00000.parquet    scenarios [0, shard_size), then [shard_size, 2 shard_size) ...
    out_dir/pack-00000-00079.parquet   shards 0 to 79 in one file, once all are finished

Each shard covers a fixed range of scenario indices, is computed by one worker and is
written by the parent process atomically (temporary file + ``os.replace``), so after a
``kill -9`` only the shards in flight are lost, and re-running the same call computes
exactly the missing ones: the resumed set equals an uninterrupted one bit for bit (the
runner is deterministic). Workers never write; they return arrays, so the same code runs
on a Dask cluster without a shared file system (``backend="dask"``, joblib's dask backend
on a ``distributed.Client``).

A larger ``n`` with the same seed continues a Sobol set: the first scenarios of a longer
Sobol design are the shorter design, so the finished shards are kept and only the new
scenarios are run (the result equals a set generated at the larger ``n`` from the start).
"Bit for bit" holds on one host: on another the design may come out a few ulp off
(numpy's exp rounds the last bit otherwise on another CPU), and a set begun elsewhere is
the same design when its stored scenarios agree with it to :data:`DESIGN_RTOL`; it is
then resumed or grown, its manifest's design hash that of the host it was begun on.

Packs: a 50-row shard is largely Parquet footer (one column chunk per output: 17-40 KB
of metadata next to 37-76 KB of numbers), so when a run of ``pack_shards`` consecutive
full shards is finished they are copied into one pack file, the pack is entered in the
manifest, and only then are the shards deleted (each step atomic: a kill between two of
them leaves either the shards or the pack in the manifest, and the next run completes the
step). The outputs are stored as float32 (7 significant digits, far below the 0.1 %
smoothness of the targets) with Parquet's byte-stream-split encoding: about 0.7 KB per
scenario in a pack, against 2.7 KB in the float64 shards of format version 1.
``load_dataset`` rounds the outputs of a version-1 shard to float32 once its set is
version 2 or later, so a set reads the same whether a shard is loose, packed, or written before
the format changed. A version-1 set is upgraded in place by re-running its ``generate``
call (the numbers change by at most 2^-24 = 6e-8 relative, so a model trained on the
version-1 set sees another dataset hash).

Format version 3 does not store the 46 "max" columns: the full solver's "max" is the
largest of the x, y and z values (``highfi.indicators``), so ``load_dataset`` derives it
exactly (a maximum of float32 numbers is one of them) and a set reads the same, with the
same :func:`dataset_hash`, as it did in version 2. A scenario is about 0.54 KB in a pack.
:func:`result_row` refuses a result whose "max" is not its largest component, so nothing is
lost. Re-running the ``generate`` call of a version-2 set rewrites its packs without the
"max" columns, one pack at a time and atomically, after checking that each stored "max"
is the largest component bit for bit (a file of either layout reads the same, so a kill
in the middle loses nothing).

A set made by an older code version can seed one of the current version
(``generate(..., reuse=OLD_DIR)``, ``surrogate dataset --reuse OLD_DIR``): the scenarios
whose result a code change since then may have changed (:func:`changed_since`, a rule per
older version) are run, every other row is copied. Before anything is written, a few of
the rows to be copied are run again and must equal the stored ones bit for bit, so a rule
that misses a change stops the run instead of spreading old numbers. The set written is
an ordinary set of the current version (its manifest says what was reused in
``reused``); resuming or growing it needs no ``reuse``.

A scenario whose run raises does not stop the generation: it is recorded with its
message (column ``error`` of its shard), left out of the set with a warning, and its shard
is redone by the next run of the same command (so a fixed solver bug heals on resume).

``load_dataset(dir)`` returns one row per finished scenario: ``scenario_index``, ``shape``,
``height_m``, ``length_m``, ``speed_m_s``, ``tyre_factor`` (SI) and the 184 outputs
``{ppv|kbf_max}_{x|y|z|max}_{02..24}m`` in m/s.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

import highfi
from highfi.errors import InputError, check_choice, check_range
from highfi.road import Hump
from highfi.scenario import Result, Scenario
from highfi.vehicle import DEFAULT_INTEGRATOR
from surrogate import domain
from surrogate.paths import green_dir

FORMAT = "humpvib-dataset"
FORMAT_VERSION = 3
# 1: float64 outputs in shards, no packs; 2: float32, packs, the "max" columns stored;
# 3: the "max" columns derived on load
READABLE_VERSIONS = (1, 2, 3)
MANIFEST = "manifest.json"
METHODS = ("sobol", "lhs")
BACKENDS = ("loky", "dask")
DEFAULT_SHARD_SIZE = 50
DEFAULT_PACK_SHARDS = 80  # 4,000 scenarios per pack at the default shard size
OUTPUT_DTYPE = "float32"  # of the stored outputs from format version 2
ERROR_COLUMN = "error"  # per scenario: "" or the message of a failed run
# each "max" column (derived on load from format version 3) and its x, y, z columns
_MAX_OF = {m: tuple(domain.OUTPUT_COLUMNS[domain.output_block(ind, c)][j]
                    for c in domain.COMPONENTS)
           for ind in domain.INDICATORS
           for j, m in enumerate(domain.OUTPUT_COLUMNS[domain.output_block(ind, "max")])}
MAX_COLUMNS = domain.MAX_COLUMNS
assert MAX_COLUMNS == tuple(_MAX_OF)
STORED_OUTPUT_COLUMNS = domain.COMPONENT_COLUMNS
_STORED_J = domain.COMPONENT_J


# --------------------------------------------------------------------------- design

def design_array(n: int, seed: int = 0, bounds=domain.BOUNDS, method: str = "sobol"
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(shape index (n,), continuous inputs (n, 4) in SI) of the design."""
    from scipy.stats import qmc

    n = int(check_range("n", n, 1, 10_000_000, "scenarios"))
    check_choice("method", method, METHODS)
    bounds = domain.check_bounds(bounds)
    rng = np.random.default_rng(int(seed))
    d = 1 + len(domain.CONTINUOUS)
    if method == "sobol":
        u = qmc.Sobol(d, scramble=True, rng=rng).random_base2(max(0, math.ceil(math.log2(n))))
        u = u[:n]
    else:
        u = qmc.LatinHypercube(d, rng=rng).random(n)
    shape_idx = np.minimum((u[:, 0] * len(domain.SHAPES)).astype(np.int64),
                           len(domain.SHAPES) - 1)
    cont = np.empty((n, len(domain.CONTINUOUS)))
    for j, name in enumerate(domain.CONTINUOUS):
        lo, hi = np.log(bounds[name])
        cont[:, j] = np.exp(lo + u[:, 1 + j] * (hi - lo))
        # exp(log(x)) may leave the box by one ulp; clip to it
        cont[:, j] = np.clip(cont[:, j], *bounds[name])
    return shape_idx, cont


def scenarios_from_arrays(shape_idx, cont, *, soil: str = "ducarne2017",
                          vehicle: str = domain.DEFAULT_VEHICLE) -> list[Scenario]:
    return [Scenario(Hump(domain.SHAPES[int(k)], float(c[0]), float(c[1])), float(c[2]),
                     float(c[3]), vehicle=vehicle, soil=soil)
            for k, c in zip(shape_idx, cont, strict=True)]


def design(n: int, seed: int = 0, bounds=domain.BOUNDS, method: str = "sobol", *,
           soil: str = "ducarne2017", vehicle: str = domain.DEFAULT_VEHICLE) -> list[Scenario]:
    """``n`` scenarios of the design of experiments (Sobol scrambled with ``seed``, or LHS)."""
    return scenarios_from_arrays(*design_array(n, seed, bounds, method), soil=soil,
                                 vehicle=vehicle)


def shard_ranges(n: int, shard_size: int) -> list[tuple[int, int]]:
    return [(a, min(a + shard_size, n)) for a in range(0, n, shard_size)]


def shard_name(k: int) -> str:
    return f"shard-{k:05d}.parquet"


def pack_name(first: int, last: int) -> str:
    """File of the pack that holds shards ``first`` to ``last`` (inclusive)."""
    return f"pack-{first:05d}-{last:05d}.parquet"


# --------------------------------------------------------------------------- runners

@dataclass(frozen=True)
class HighfiRunner:
    """The full solver from stored Green's functions: ``highfi.pipeline.run``.

    ``green``: the Green's-function file to use (None: ``data/green/<scenario.soil>/green.npz``,
    which the pipeline resolves and caches once per worker process). On a cluster the
    workers must see that file at the same path. ``integrator``: the vehicle's, "foh"
    (the default from code version 0.4.0) or "dop853" (:func:`highfi.vehicle.simulate`); a
    set records it in its runner name, so sets of the two never mix. The names do not
    depend on the default: "highfi.pipeline.run" is DOP853 (the name sets of 0.3.0 and
    earlier carry), "highfi.pipeline.run[integrator=foh]" the exact integrator.
    """

    green: str | None = None
    method: str = "green"
    integrator: str = DEFAULT_INTEGRATOR

    @property
    def name(self) -> str:
        base = "highfi.pipeline.run"
        return base if self.integrator == "dop853" else f"{base}[integrator={self.integrator}]"

    def __call__(self, scenario: Scenario) -> Result:
        from highfi.pipeline import run  # imported lazily: highfi does not need it to import

        return run(scenario, method=self.method, green=self.green, integrator=self.integrator)


def _check_runner_available(runner, soil_id: str) -> None:
    """Fail early, in this process, if the full solver cannot run this soil."""
    if not isinstance(runner, HighfiRunner):
        return
    try:
        from highfi.pipeline import get_green
    except ModuleNotFoundError as exc:
        if exc.name != "highfi.pipeline":
            raise
        raise InputError("runner: highfi.pipeline is not available in this tree (the "
                         "end-to-end full solver); pass another runner, e.g. "
                         "surrogate.toy.ToyRunner() for a synthetic set") from None
    gf = get_green(runner.green if runner.green is not None else soil_id)
    if gf.soil_id != soil_id:
        raise InputError(f"runner: the Green's function is of soil {gf.soil_id!r}; the "
                         f"dataset is for soil {soil_id!r}")


def runner_name(runner) -> str:
    return str(getattr(runner, "name", None) or getattr(runner, "__qualname__", None)
               or type(runner).__qualname__)


def result_row(result: Result, scenario_index: int = -1) -> np.ndarray:
    """The 184 outputs (m/s) of one result in the order of
    :data:`surrogate.domain.OUTPUT_COLUMNS`, checked (``scenario_index`` names it in
    errors): positive and finite, and each "max" the largest of its x, y and z (what the
    full solver computes, and what :func:`load_dataset` derives instead of storing it)."""
    if not isinstance(result, Result):
        raise TypeError(f"runner returned {type(result).__name__} for scenario "
                        f"{scenario_index}; expected highfi.Result")
    if not np.allclose(np.asarray(result.distances_m, dtype=float), domain.DISTANCES):
        raise ValueError(f"scenario {scenario_index}: result distances "
                         f"{list(result.distances_m)} differ from 2..24 m")
    parts = []
    for ind, table in (("ppv", result.ppv_m_s), ("kbf_max", result.kbf_max_m_s)):
        for c in domain.OUT_COMPONENTS:
            a = np.asarray(table[c], dtype=np.float64)
            if a.shape != domain.DISTANCES.shape or not np.all(np.isfinite(a) & (a > 0)):
                raise ValueError(f"scenario {scenario_index}: {ind} {c} must be "
                                 f"{len(domain.DISTANCES)} positive finite values (m/s)")
            parts.append(a)
        largest = np.max(parts[-4:-1], axis=0)
        if not np.array_equal(parts[-1], largest):
            j = int(np.argmax(parts[-1] != largest))
            raise ValueError(f"scenario {scenario_index}: {ind} max at "
                             f"{domain.DISTANCES[j]:g} m is {parts[-1][j]:.9g} m/s, not the "
                             f"largest of x, y and z ({largest[j]:.9g} m/s)")
    return np.concatenate(parts)


def run_shard(runner, scenarios: list[Scenario], start: int, indices=None
              ) -> tuple[np.ndarray, list[str]]:
    """Worker task: the (len(scenarios), 184) outputs of one shard and one error message per
    scenario ("" if it ran). A scenario whose run raises gets NaN outputs and its message,
    so one failure does not stop a long generation (the shard is redone on resume).
    ``indices``: the scenario index of each scenario (default start, start + 1, ...)."""
    rows, errors = [], []
    for i, s in enumerate(scenarios):
        try:
            rows.append(result_row(runner(s), start + i if indices is None else indices[i]))
            errors.append("")
        except Exception as exc:  # noqa: BLE001 - recorded, reported, retried on resume
            rows.append(np.full(domain.N_OUTPUTS, np.nan))
            errors.append(f"{type(exc).__name__}: {exc}"[:500] or type(exc).__name__)
    return np.vstack(rows), errors


# ------------------------------------------------------------------------ files

def _atomic_write_bytes(path: Path, write: Callable[[Path], None]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(Path(tmp))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a data file is for everyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, doc: dict) -> None:
    """``doc`` as indented, key-sorted JSON, written atomically (temporary file, fsync,
    ``os.replace``)."""
    text = json.dumps(doc, indent=2, sort_keys=True) + "\n"
    _atomic_write_bytes(path, lambda p: p.write_text(text, encoding="utf-8"))


def _shard_table(start: int, shape_idx, cont, outputs, errors):
    import pyarrow as pa

    cols = {"scenario_index": pa.array(np.arange(start, start + len(shape_idx)),
                                       type=pa.int64()),
            "shape": pa.array([domain.SHAPES[int(k)] for k in shape_idx], type=pa.string())}
    for j, name in enumerate(domain.CONTINUOUS):
        cols[name] = pa.array(np.asarray(cont[:, j], dtype=np.float64))
    for j, name in zip(_STORED_J, STORED_OUTPUT_COLUMNS, strict=True):  # no "max" (v3)
        cols[name] = pa.array(np.ascontiguousarray(outputs[:, j], dtype=OUTPUT_DTYPE))
    cols[ERROR_COLUMN] = pa.array(list(errors), type=pa.string())
    return pa.table(cols)


def _outputs_as(schema, dtype):
    """``schema`` with the output columns of numpy type ``dtype``, the rest unchanged."""
    import pyarrow as pa

    out, typ = set(domain.OUTPUT_COLUMNS), pa.from_numpy_dtype(np.dtype(dtype))
    return pa.schema([pa.field(f.name, typ) if f.name in out else f for f in schema])


def _derived_max(table, name: str):
    """The "max" column ``name``: the largest of its x, y and z columns of ``table``
    (exact: it is one of them)."""
    import pyarrow.compute as pc

    return pc.max_element_wise(*(table.column(c) for c in _MAX_OF[name]))


def _with_max(table, names: list[str]):
    """``table``'s columns ``names`` in that order, the "max" columns derived where they
    are not stored (format 3)."""
    import pyarrow as pa

    have = set(table.column_names)
    return pa.table({c: table.column(c) if c in have else _derived_max(table, c)
                     for c in names})


def _without_max(table, what: str):
    """``table`` without its stored "max" columns (if any), once each is checked to be the
    largest component bit for bit; otherwise :class:`InputError` naming ``what`` (the
    file), the column and the scenario, and nothing is dropped."""
    stored = [c for c in MAX_COLUMNS if c in table.column_names]
    for name in stored:
        a = table.column(name).to_numpy()
        b = _derived_max(table, name).to_numpy()
        ok = (a == b) | (np.isnan(a) & np.isnan(b))  # a failed scenario: NaN everywhere
        if not ok.all():
            i = int(np.argmax(~ok))
            k = int(table.column("scenario_index")[i].as_py())
            raise InputError(f"{what}: {name} of scenario {k} is {a[i]:.9g} m/s, not the "
                             f"largest of x, y and z ({b[i]:.9g} m/s); a set of format "
                             f"version {FORMAT_VERSION} cannot store it (it derives "
                             "\"max\"): keep this set where it is and generate a new one "
                             "in another directory")
    return table.drop_columns(stored)


def _drop_stored_max(out: Path, packs: list[dict]) -> None:
    """Rewrite each listed pack that still stores the "max" columns (format version 2)
    without them, atomically and one at a time; a file of either layout reads the same."""
    import pyarrow.parquet as pq

    for pk in packs:
        f = out / pk["file"]
        if MAX_COLUMNS[0] in pq.read_schema(f).names:
            _write_shard(f, _without_max(pq.read_table(f), f"dataset {str(out)!r}: "
                                         f"pack {pk['file']}"))


def _write_shard(path: Path, table) -> None:
    """A shard or a pack, atomically. Byte-stream-split floats compress (the exponent
    bytes of neighbouring rows agree); no column statistics, which nothing reads and which
    would double the footer."""
    import pyarrow.parquet as pq

    floats = [c for c in (*domain.CONTINUOUS, *domain.OUTPUT_COLUMNS) if c in table.column_names]
    _atomic_write_bytes(path, lambda p: pq.write_table(
        table, p, compression="zstd", write_statistics=False,
        use_dictionary=["shape", ERROR_COLUMN], use_byte_stream_split=floats))


def _shard_ok(path: Path, rows: int) -> bool:
    """A finished shard: readable, the expected rows, no failed scenario (those are
    retried: a fixed bug heals on resume)."""
    import pyarrow.parquet as pq

    try:
        if pq.read_metadata(path).num_rows != rows:
            return False
        errors = pq.read_table(path, columns=[ERROR_COLUMN]).column(0).to_pylist()
        return not any(errors)
    except Exception:  # noqa: BLE001 - any unreadable file is redone
        return False


def green_dir_hash(path: str | Path) -> str | None:
    """SHA-256 over the relative names and contents of the files under ``path`` (the
    stored Green's functions of a soil); None if the directory does not exist."""
    p = Path(path)
    if not p.is_dir():
        return None
    h = hashlib.sha256()
    for f in sorted(q for q in p.rglob("*") if q.is_file()):
        h.update(f.relative_to(p).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def default_green_hash(soil_id: str) -> str | None:
    """SHA-256 of ``data/green/<soil id>/green.npz`` (the file ``highfi.pipeline`` reads),
    else of the whole ``data/green/<soil id>/`` directory; None if there is none."""
    f = green_dir(soil_id) / "green.npz"
    if f.is_file():
        h = hashlib.sha256()
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        return h.hexdigest()
    return green_dir_hash(green_dir(soil_id))


def _resolve_soil(soil) -> tuple[str, object | None]:
    """(soil id, Soil object or None) from an id, a TOML path or a Soil."""
    from highfi.soil import SOIL_PRESETS, Soil, load_soil

    if isinstance(soil, Soil):
        return soil.id, soil
    if isinstance(soil, Path) or str(soil).endswith(".toml"):
        s = load_soil(soil)
        return s.id, s
    if not isinstance(soil, str) or not soil:
        raise InputError(f"soil = {soil!r} must be a soil id or a soil TOML file")
    return soil, SOIL_PRESETS.get(soil)


def _manifest(*, soil_id, vehicle, green_hash, n, seed, method, bounds, shard_size, runner,
              shape_idx, cont) -> dict:
    h = _design_sha256(shape_idx, cont)
    ranges = shard_ranges(n, shard_size)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "soil": soil_id,
        "vehicle": vehicle,
        "green_hash": green_hash,
        "code_version": highfi.__version__,
        "runner": runner_name(runner),
        "design": {"n": n, "seed": int(seed), "method": method,
                   "bounds": domain.bounds_to_json(bounds),
                   "log_uniform": True, "design_sha256": h},
        "shard_size": shard_size,
        "output_dtype": OUTPUT_DTYPE,
        "packs": [],
        "shards": [{"file": shard_name(k), "start": a, "stop": b}
                   for k, (a, b) in enumerate(ranges)],
        "inputs": {"shape": list(domain.SHAPES), "height_m": "m", "length_m": "m",
                   "speed_m_s": "m/s", "tyre_factor": "-",
                   "vehicle": vehicle, "soil": soil_id},
        "outputs": {"columns": "{indicator}_{component}_{distance:02d}m", "unit": "m/s",
                    "indicators": list(domain.INDICATORS),
                    "components": list(domain.OUT_COMPONENTS),
                    "distances_m": [float(d) for d in domain.DISTANCES]},
    }


_VOLATILE = ("created_utc", "complete", "n_failed_last_run", "packs", "reused",
             "earlier_code_versions")
_FORMAT_KEYS = ("format_version", "output_dtype")  # a readable older version is upgraded


def _same_dataset(a: dict, b: dict) -> list[str]:
    """Keys in which manifest ``a`` (on disk) and ``b`` (of this call) describe different
    datasets; not the file layout (packs), nor the format of an ``a`` this code reads."""
    skip = set(_VOLATILE)
    if a.get("format_version") in READABLE_VERSIONS:
        skip |= set(_FORMAT_KEYS)
    return sorted(k for k in set(a) | set(b) if k not in skip and a.get(k) != b.get(k))


#: How far a design computed again may be from the stored one and still be the same
#: design (relative, per input). The same command draws the same Sobol points everywhere,
#: but numpy's exp has SIMD variants that round differently: the shipped ducarne2017 set,
#: made on other hosts (most likely with AVX-512), differs from its design computed on an
#: AVX2 host by one ulp in 36,720 of its 212,992 rows (docs/surrogate.md, "Session 29").
#: A few ulp (2.2e-16 each) are that; a different design differs by far more.
DESIGN_RTOL = 1e-14


def _stored_design_agrees(out: Path, shape_idx: np.ndarray, cont: np.ndarray,
                          upto: int | None = None) -> bool:
    """The finished scenarios stored in ``out`` (those with an index below ``upto``, if
    given) are those of the design (``shape_idx``, ``cont``) at the same indices: the same
    shapes, inputs within :data:`DESIGN_RTOL`. False when none is stored."""
    try:
        df = load_dataset(out)
    except InputError:
        return False
    idx = df["scenario_index"].to_numpy()
    if upto is not None:
        keep = idx < upto
        df, idx = df[keep], idx[keep]
    if not len(idx) or idx.max() >= len(shape_idx):
        return False
    s_old, c_old, _ = arrays(df)
    return bool(np.array_equal(s_old, shape_idx[idx])
                and np.allclose(c_old, cont[idx], rtol=DESIGN_RTOL, atol=0.0))


def _design_sha256(shape_idx: np.ndarray, cont: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(shape_idx, dtype="<i8").tobytes()
                          + np.ascontiguousarray(cont, dtype="<f8").tobytes()).hexdigest()


def _differences_but_size(old: dict, new: dict, also: tuple[str, ...] = ()) -> set[str]:
    """Keys in which manifests ``old`` and ``new`` differ (``design.<key>`` for the design's
    own), other than the design size (n, and so the design hash and the shard table) and
    the keys ``also``."""
    diff = set(_same_dataset(old, new)) - {"design", "shards", *also}
    od, nd = old.get("design", {}), new["design"]
    return diff | {f"design.{k}" for k in set(od) | set(nd)
                   if k not in ("n", "design_sha256") and od.get(k) != nd.get(k)}


def _is_extension(old: dict, new: dict, shape_idx: np.ndarray, cont: np.ndarray,
                  out: Path | None = None) -> bool:
    """``new`` is ``old`` with more scenarios of the same Sobol sequence: everything but
    the design size is equal, and the first ``old`` n scenarios of the new design are
    exactly the old design (a scrambled Sobol sequence is a prefix of its longer runs; a
    Latin hypercube is not), or, computed on another host, agree with the scenarios stored
    in ``out`` to :data:`DESIGN_RTOL`."""
    if _differences_but_size(old, new):
        return False
    od, nd = old.get("design", {}), new["design"]
    n_old = od.get("n")
    if nd["method"] != "sobol" or not isinstance(n_old, int) or not 0 < n_old < nd["n"]:
        return False
    return (_design_sha256(shape_idx[:n_old], cont[:n_old]) == od.get("design_sha256")
            or (out is not None and _stored_design_agrees(out, shape_idx, cont, n_old)))


def _is_same_design_elsewhere(old: dict, new: dict, shape_idx: np.ndarray,
                              cont: np.ndarray, out: Path) -> bool:
    """``new`` is ``old``'s design computed again on another host: everything but the
    design's hash is equal, and the scenarios stored in ``out`` agree with it to
    :data:`DESIGN_RTOL` (the hash is of the exact bits, :data:`DESIGN_RTOL` says why they
    can differ)."""
    od, nd = old.get("design", {}), new["design"]
    return (not _differences_but_size(old, new) and od.get("n") == nd["n"]
            and _stored_design_agrees(out, shape_idx, cont))


# ------------------------------------------------------------------------ generate

def _check_out_dir(out: Path) -> None:
    """:class:`InputError` if ``out`` (a directory to create or resume) or one of its
    existing ancestors is a file."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise InputError(f"--out = {str(out)!r}: {str(p)!r} is a file, not a "
                                 "directory; give a directory for the training set")
            return


def generate(
    out_dir: str | Path,
    soil="ducarne2017",
    n: int = 4000,
    seed: int = 0,
    jobs: int = 1,
    backend: str = "loky",
    scheduler=None,
    runner=None,
    progress: bool | Callable[[int, int], None] = True,
    *,
    shard_size: int = DEFAULT_SHARD_SIZE,
    bounds=domain.BOUNDS,
    method: str = "sobol",
    green_hash: str | Callable[[], str | None] | None = None,
    vehicle: str = domain.DEFAULT_VEHICLE,
    pack_shards: int = DEFAULT_PACK_SHARDS,
    reuse: str | Path | None = None,
    changed: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> Path:
    """Generate (or resume) a training set in ``out_dir``; return ``out_dir``.

    soil : soil id, soil TOML file or ``highfi.soil.Soil``
    jobs : worker processes (1: in this process); with ``backend="dask"`` the cluster's
        workers are used and ``jobs`` only sizes a local cluster when ``scheduler`` is None
    scheduler : address of a ``distributed`` scheduler ("tcp://host:8786") or a Client
    runner : picklable ``runner(scenario) -> Result``; default :class:`HighfiRunner`
        (``highfi.pipeline.run`` on the soil's stored Green's functions)
    progress : tqdm bar (True), nothing (False) or a callback ``progress(done, total)``
    green_hash : hash of the soil's Green's functions, or a callable returning it; default
        :func:`default_green_hash` (of ``data/green/<soil id>/green.npz``)
    pack_shards : finished full shards copied into one pack file (0 or 1: never pack); the
        layout only, a set reads the same packed or not
    reuse : another set of the same design (any size) made by an older code version: its
        rows are copied except for the scenarios the code changes since may have changed
    changed : ``changed(shape_idx, cont) -> bool mask`` of those scenarios; default the
        rule of :func:`changed_since` for the reused set's code version

    Raises :class:`InputError` if ``out_dir`` holds a different dataset (other design,
    soil, Green's functions, code version or runner): a set never mixes two of them. A
    larger ``n`` on a Sobol set is the same design continued: its finished shards are kept
    and only the new scenarios are run (the last shard, if it was short, is redone).
    """
    out = Path(out_dir)
    n = int(check_range("n", n, 1, 10_000_000, "scenarios"))
    jobs = int(check_range("jobs", jobs, 1, 4096, "processes"))
    shard_size = int(check_range("shard_size", shard_size, 1, 100_000, "scenarios"))
    pack_shards = int(check_range("pack_shards", pack_shards, 0, 1_000_000, "shards"))
    check_choice("backend", backend, BACKENDS)
    _check_out_dir(out)
    soil_id, _ = _resolve_soil(soil)
    if runner is None:
        runner = HighfiRunner()
    _check_runner_available(runner, soil_id)
    if callable(green_hash):
        green_hash = green_hash()
    elif green_hash is None:
        green_hash = default_green_hash(soil_id)
    bounds = domain.check_bounds(bounds)
    shape_idx, cont = design_array(n, seed, bounds, method)
    manifest = _manifest(soil_id=soil_id, vehicle=vehicle, green_hash=green_hash, n=n,
                         seed=seed, method=method, bounds=bounds, shard_size=shard_size,
                         runner=runner, shape_idx=shape_idx, cont=cont)
    reuse_rows: dict[int, np.ndarray] = {}
    reused_doc = None
    if reuse is not None:  # checked (and its premise tested) before anything is written
        reuse_rows, reused_doc = _reusable_rows(Path(reuse), out, manifest, shape_idx, cont,
                                                runner, changed)
    out.mkdir(parents=True, exist_ok=True)
    mpath = out / MANIFEST
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"dataset {str(out)!r}: {MANIFEST} does not parse ({exc}); "
                             "use another directory") from None
        made_by = old.get("code_version")
        earlier = list(old.get("earlier_code_versions", []))
        # a set of a version with the same numbers (SAME_RESULTS) is resumed, once a few of
        # its rows are run again bit for bit; the manifest keeps the versions that made rows
        other_version = made_by != manifest["code_version"] and results_unchanged_since(made_by)
        if other_version:
            earlier = sorted({*earlier, str(made_by)})
            old = old | {"code_version": manifest["code_version"]}
        diff = _same_dataset(old, manifest)
        if diff and _is_extension(old, manifest, shape_idx, cont, out):
            diff = []  # a larger n of the same Sobol design: its shards are kept
        elif diff and _is_same_design_elsewhere(old, manifest, shape_idx, cont, out):
            # the same design, its last bits rounded by another host's exp: the set keeps
            # the hash of the design it was begun with (its stored inputs are kept as they
            # are; the scenarios still to run get this host's, within DESIGN_RTOL)
            diff = []
            manifest["design"]["design_sha256"] = old["design"]["design_sha256"]
        if diff:
            why = NOT_REUSABLE.get(str(made_by)) if "code_version" in diff else None
            raise InputError(f"dataset {str(out)!r} holds a different dataset (differs in: "
                             f"{', '.join(diff)}); resume only with the same parameters, or "
                             "use another directory"
                             + (f" (it was made by code version {made_by}: {why})" if why
                                else ""))
        if other_version:
            _check_stored_rows(load_dataset(out), runner, manifest,
                               f"dataset {str(out)!r} (made by code version {made_by}, "
                               f"{SAME_RESULTS[made_by]})")
        if earlier:
            manifest["earlier_code_versions"] = earlier
        manifest["created_utc"] = old.get("created_utc")
        manifest["packs"] = _kept_packs(out, old.get("packs", []), manifest["shards"])
        _drop_stored_max(out, manifest["packs"])  # a version-2 set becomes version 3
        if reused_doc is None and old.get("reused"):
            reused_doc = old["reused"]
    else:
        manifest["created_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
    if reused_doc is not None:
        manifest["reused"] = reused_doc
    manifest["complete"] = False
    write_json(mpath, manifest)
    for tmp in [*out.glob(".shard-*.tmp"), *out.glob(".pack-*.tmp")]:  # interrupted writes
        tmp.unlink(missing_ok=True)

    packed = _packed_shards(manifest["packs"])
    todo = []
    done_rows = 0
    for k, sh in enumerate(manifest["shards"]):
        a, b = sh["start"], sh["stop"]
        if k in packed or _shard_ok(out / sh["file"], b - a):
            done_rows += b - a
        else:
            todo.append((k, a, b))
    bar, report = _progress(progress, n, done_rows)
    failed: list[tuple[int, str]] = []
    try:
        tasks = []
        for k, a, b in todo:
            ix = np.array([i for i in range(a, b) if i not in reuse_rows], dtype=np.int64)
            if ix.size:
                tasks.append((k, a, b, ix, scenarios_from_arrays(
                    shape_idx[ix], cont[ix], soil=soil_id, vehicle=vehicle)))
            else:  # every row copied: written here, nothing to run
                outputs, errors = _with_reused(a, b, ix, np.empty((0, domain.N_OUTPUTS)), [],
                                               reuse_rows)
                _write_shard(out / shard_name(k),
                             _shard_table(a, shape_idx[a:b], cont[a:b], outputs, errors))
                done_rows += b - a
                report(b - a, done_rows)
        for k, a, b, ix, (run_out, run_err) in _run_tasks(runner, tasks, jobs, backend,
                                                          scheduler):
            outputs, errors = _with_reused(a, b, ix, run_out, run_err, reuse_rows)
            _write_shard(out / shard_name(k),
                         _shard_table(a, shape_idx[a:b], cont[a:b], outputs, errors))
            failed += [(a + i, e) for i, e in enumerate(errors) if e]
            done_rows += b - a
            report(b - a, done_rows)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep the finished shards, packed
        _pack_and_list(out, manifest, pack_shards)
        raise
    finally:
        if bar is not None:
            bar.close()
    manifest["complete"] = not failed
    manifest["n_failed_last_run"] = len(failed)
    _pack_and_list(out, manifest, pack_shards)
    if failed:
        first = "; ".join(f"scenario {i}: {e}" for i, e in failed[:3])
        warnings.warn(f"{len(failed)} scenario(s) failed and are left out of {str(out)!r} "
                      f"(re-run the same command to retry them): {first}", stacklevel=2)
    return out


# ------------------------------------------------------------------------- packs

def _packed_shards(packs: list[dict]) -> dict[int, dict]:
    """{shard number: the pack that holds it}."""
    return {k: pk for pk in packs for k in range(pk["first_shard"], pk["last_shard"] + 1)}


def _kept_packs(out: Path, packs: list[dict], shards: list[dict]) -> list[dict]:
    """The packs of an earlier run that still hold whole shards of this run's table (a
    longer Sobol design keeps its first shards) and whose file is sound; any other pack is
    dropped and its shards, if their files are gone too, are run again."""
    kept = []
    for pk in packs:
        f, last = pk["first_shard"], pk["last_shard"]
        if (last < len(shards) and shards[f]["start"] == pk["start"]
                and shards[last]["stop"] == pk["stop"]
                and _shard_ok(out / pk["file"], pk["stop"] - pk["start"])):
            kept.append(pk)
    return kept


def _pack(out: Path, manifest: dict, pack_shards: int) -> None:
    """Copy every run of ``pack_shards`` consecutive full, finished shards that is not yet
    packed into one pack file, and enter it in ``manifest["packs"]`` (not yet written)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    shards, size = manifest["shards"], manifest["shard_size"]
    packed = _packed_shards(manifest["packs"])
    for first in range(0, len(shards) - pack_shards + 1, pack_shards):
        group = range(first, first + pack_shards)
        if any(k in packed for k in group):
            continue
        if not all(shards[k]["stop"] - shards[k]["start"] == size
                   and _shard_ok(out / shards[k]["file"], size) for k in group):
            continue
        # a version-1 shard holds float64 outputs, a version-1 or 2 one the "max" columns
        # (a grown set may pack its loose older shards with new ones)
        parts = []
        for k in group:
            t = pq.read_table(out / shards[k]["file"])
            parts.append(_without_max(t.cast(_outputs_as(t.schema, OUTPUT_DTYPE)),
                                      f"dataset {str(out)!r}: {shards[k]['file']}"))
        table = pa.concat_tables(parts)
        last = first + pack_shards - 1
        pk = {"file": pack_name(first, last), "first_shard": first, "last_shard": last,
              "start": shards[first]["start"], "stop": shards[last]["stop"]}
        _write_shard(out / pk["file"], table)
        manifest["packs"].append(pk)
    manifest["packs"].sort(key=lambda pk: pk["first_shard"])


def _pack_and_list(out: Path, manifest: dict, pack_shards: int) -> None:
    """Pack the finished full shards (if ``pack_shards`` >= 2), write the manifest, then
    delete the packed shards' own files. Each step is atomic, so a kill between two of them
    loses nothing (the next run finishes the step)."""
    if pack_shards >= 2:
        _pack(out, manifest, pack_shards)
    write_json(out / MANIFEST, manifest)
    _remove_packed_shards(out, manifest)


def _remove_packed_shards(out: Path, manifest: dict) -> None:
    """Delete the shard files whose rows are in a pack of the (written) manifest, and pack
    files the manifest does not list (left by a run killed before it could list them)."""
    for k in _packed_shards(manifest["packs"]):
        (out / shard_name(k)).unlink(missing_ok=True)
    listed = {pk["file"] for pk in manifest["packs"]}
    for f in out.glob("pack-*.parquet"):
        if f.name not in listed:
            f.unlink(missing_ok=True)


def _progress(progress, total: int, initial: int):
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=initial, unit="scenario", desc="training set")
        return bar, lambda step, done: bar.update(step)
    if callable(progress):
        progress(initial, total)
        return None, lambda step, done: progress(done, total)
    return None, lambda step, done: None


def _run_tasks(runner, tasks, jobs: int, backend: str, scheduler) -> Iterable:
    """Yield (k, start, stop, indices, outputs) as shards finish (in any order); a task is
    (k, start, stop, indices, scenarios): the scenarios of shard k still to run."""
    if not tasks:
        return
    if backend == "loky" and jobs == 1:
        for k, a, b, ix, sc in tasks:
            yield k, a, b, ix, run_shard(runner, sc, a, ix)
        return
    from joblib import Parallel, delayed, parallel_config

    def calls():
        return (delayed(_task)(runner, k, a, b, ix, sc) for k, a, b, ix, sc in tasks)

    if backend == "loky":
        with parallel_config(backend="loky", n_jobs=jobs):
            yield from Parallel(return_as="generator_unordered")(calls())
        return
    with _dask_client(scheduler, jobs), parallel_config(backend="dask"):
        yield from Parallel(n_jobs=-1, return_as="generator_unordered")(calls())


def _task(runner, k, a, b, ix, scenarios):
    return k, a, b, ix, run_shard(runner, scenarios, a, ix)


def _with_reused(a: int, b: int, ix: np.ndarray, run_out: np.ndarray, run_err: list[str],
                 reuse_rows: dict[int, np.ndarray]) -> tuple[np.ndarray, list[str]]:
    """The whole shard [a, b): the rows run (at indices ``ix``) and the copied ones."""
    outputs = np.empty((b - a, domain.N_OUTPUTS))
    errors = [""] * (b - a)
    for i in range(a, b):
        if i in reuse_rows:
            outputs[i - a] = reuse_rows[i]
    for j, i in enumerate(ix):
        outputs[i - a] = run_out[j]
        errors[i - a] = run_err[j]
    return outputs, errors


# ------------------------------------------------------------------------- reuse

#: Code versions whose sets this version reproduces bit for bit, each with the runner it
#: names (only defaults changed since), and what changed.
#: (Up to 0.4.0: 0.3.0, whose sets 0.4.0 reproduced: only the default vehicle integrator
#: changed in 0.4.0. None since 0.5.0.)
SAME_RESULTS: dict[str, str] = {}

#: Above this largest hump slope (-) a set of a version of :data:`STEEP_HUMPS_CHANGED`
#: differs from this version's numbers; at or below it by at most 4e-4 (relative) in the
#: indicators, measured on 390 scenarios of the ducarne2017 design (docs/tyre.md).
STEEP_SLOPE = 0.3

#: Code versions whose numbers 0.5.0 changed on steep humps only: a model trained on a set
#: of one of them takes humps steeper than :data:`STEEP_SLOPE` as outside its domain.
STEEP_HUMPS_CHANGED = {
    v: f"{v} -> 0.5.0: the tyre finds where each radial spring meets the road by a search "
       "along its ray where the fixed-point steps of up to 0.4.0 may not (highfi.tyre): "
       "flat-tops whose ramps are steeper than about 0.5 change by up to 27 %, the "
       f"scenarios whose hump is at most {STEEP_SLOPE} steep by at most 4e-4, many not at "
       "all"
    for v in ("0.3.0", "0.4.0")
}

#: Code versions whose sets no later version can reuse, and why.
NOT_REUSABLE = {
    **{v: f"{v} -> 0.3.0: the axle loads are spread on the path nodes with Keys' cubic "
          "kernel instead of the linear shape functions (highfi.ground.spreading_weights), "
          "which changes every scenario's result"
       for v in ("0.1.0", "0.2.0")},
    # which scenarios changed is known only from each one's tyre profile (about 40 ms):
    # no cheaper rule than running them
    **{v: text + "; which did is known only by computing each one's tyre profile"
       for v, text in STEEP_HUMPS_CHANGED.items()},
}


def steep_limit(code_version: str | None) -> float | None:
    """The largest hump slope up to which a set of ``code_version`` has this version's
    numbers (to 4e-4), if only steeper humps changed since (:data:`STEEP_HUMPS_CHANGED`);
    None otherwise (the same numbers everywhere, or no such rule)."""
    return STEEP_SLOPE if code_version in STEEP_HUMPS_CHANGED else None


def changed_since(code_version: str, runner=None, soil_id: str = "ducarne2017",
                  vehicle: str = domain.DEFAULT_VEHICLE):
    """(rule, description) for a set made by ``code_version``: ``rule(shape_idx, cont)``
    is the bool mask of the scenarios whose result the code changes since then may have
    changed; None if no rule is known or every scenario changed (then the set cannot seed
    one of this version; :data:`NOT_REUSABLE` says why for the known versions).

    - the same version, and the versions of :data:`SAME_RESULTS` (0.3.0): nothing changed;
    - 0.1.0 and 0.2.0 (full solver): every scenario changed in 0.3.0 (the cubic spreading
      of the loads on the path nodes). The 0.1.0 -> 0.2.0 rule was: the scenarios whose
      record ends with an axle load on the load path (docs/ground.md section 10).
    """
    if results_unchanged_since(code_version):
        return (lambda shape_idx, cont: np.zeros(len(shape_idx), dtype=bool)), \
            SAME_RESULTS.get(code_version, "the same code version: nothing changed")
    return None


def results_unchanged_since(code_version: str | None) -> bool:
    """True if this code gives the numbers ``code_version`` gave, for every runner a set
    names (the same version, or one of :data:`SAME_RESULTS`)."""
    return code_version == highfi.__version__ or code_version in SAME_RESULTS


N_REUSE_CHECKS = 4  # copied rows run again before a reuse starts, must equal bit for bit


def _reusable_rows(src: Path, out: Path, manifest: dict, shape_idx, cont, runner, changed
                   ) -> tuple[dict[int, np.ndarray], dict]:
    """{scenario index: outputs} of the rows of set ``src`` to copy into the set of
    ``manifest``, and the manifest's ``reused`` record. Checks that ``src`` is the same
    design and dataset but for the code version, and runs ``N_REUSE_CHECKS`` of the rows
    to copy again: they must come out bit for bit as stored (float32)."""
    if src.resolve() == out.resolve():
        raise InputError(f"reuse = {str(src)!r} is the output directory; the set to reuse "
                         "must be another directory (a set is never rewritten in place)")
    old = read_manifest(src)
    diff = _differences_but_size(old, manifest, also=("code_version",))
    if diff:
        raise InputError(f"reuse = {str(src)!r} is another dataset (differs in: "
                         f"{', '.join(sorted(diff))}); only a set of the same design, soil, "
                         "Green's functions and runner can be reused")
    if changed is None:
        found = changed_since(str(old.get("code_version")), runner, manifest["soil"],
                              manifest["vehicle"])
        if found is None:
            why = NOT_REUSABLE.get(str(old.get("code_version")))
            raise InputError(f"reuse = {str(src)!r} was made by code version "
                             f"{old.get('code_version')!r} with runner {old.get('runner')!r};"
                             + (f" {why}: generate the set afresh" if why else
                                f" no rule says which of its scenarios this version "
                                f"({highfi.__version__}) changes: generate the set afresh"))
        changed, rule_text = found
    else:
        rule_text = "given by the caller (generate(changed=...))"
    df = load_dataset(src)
    idx = df["scenario_index"].to_numpy()
    idx_ok = idx < len(shape_idx)
    df, idx = df[idx_ok], idx[idx_ok]
    s_old, c_old, y_old = arrays(df)
    if not (np.array_equal(s_old, shape_idx[idx])
            and np.allclose(c_old, cont[idx], rtol=DESIGN_RTOL, atol=0.0)):
        raise InputError(f"reuse = {str(src)!r}: its scenarios are not those of this design "
                         "at the same indices")
    mask = np.asarray(changed(s_old, c_old), dtype=bool)
    keep = np.flatnonzero(~mask)
    rows = {int(idx[j]): y_old[j] for j in keep}
    picks = _check_stored_rows(df.iloc[keep], runner, manifest,
                               f"reuse = {str(src)!r}: the rule ({rule_text}) misses a change")
    doc = {"from": str(src), "from_code_version": old.get("code_version"),
           "from_dataset_hash": dataset_hash(df), "rule": rule_text,
           "n_copied": len(rows), "n_run_again": int(mask.sum()),
           "checked_bit_for_bit": picks}
    return rows, doc


def _check_stored_rows(df, runner, manifest: dict, what: str) -> list[int]:
    """Run ``N_REUSE_CHECKS`` rows of ``df`` spread over it again: each must equal the
    stored one bit for bit (float32), or the claim in ``what`` that this code gives the
    stored numbers is wrong. Returns the scenario indices checked."""
    if not len(df):
        return []
    s_old, c_old, y_old = arrays(df)
    idx = df["scenario_index"].to_numpy()
    picks = np.linspace(0, len(df) - 1, min(N_REUSE_CHECKS, len(df))).astype(int)
    for j in picks:
        sc = scenarios_from_arrays(s_old[j:j + 1], c_old[j:j + 1], soil=manifest["soil"],
                                   vehicle=manifest["vehicle"])[0]
        now = result_row(runner(sc), int(idx[j])).astype(OUTPUT_DTYPE)
        if not np.array_equal(now, y_old[j].astype(OUTPUT_DTYPE)):
            worst = float(np.max(np.abs(now / y_old[j] - 1)))
            raise InputError(f"{what}: scenario {int(idx[j])} should come out as stored, "
                             f"but this code's result differs (by up to {100 * worst:.3g} "
                             "%): generate the set afresh in another directory")
    return [int(idx[j]) for j in picks]


@contextlib.contextmanager
def _dask_client(scheduler, jobs: int):
    from distributed import Client, LocalCluster

    if scheduler is not None and not isinstance(scheduler, str):  # a Client already
        yield scheduler
        return
    if scheduler is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None)
        with cluster, Client(cluster) as client:
            yield client
        return
    with Client(scheduler) as client:
        yield client


# ------------------------------------------------------------------------ load

def read_manifest(path: str | Path) -> dict:
    d = Path(path)
    if not d.is_dir():
        raise InputError(f"dataset {str(d)!r} is not a directory (expected one made by "
                         "surrogate dataset / surrogate.dataset.generate)")
    mp = d / MANIFEST
    if not mp.is_file():
        raise InputError(f"dataset {str(d)!r}: {MANIFEST} is missing; not a training set "
                         "directory")
    try:
        m = json.loads(mp.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"dataset {str(d)!r}: {MANIFEST} does not parse ({exc})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise InputError(f"dataset {str(d)!r}: {MANIFEST} is not a {FORMAT} manifest")
    if m.get("format_version") not in READABLE_VERSIONS:
        raise InputError(f"dataset {str(d)!r}: format_version = {m.get('format_version')!r};"
                         f" this code reads {', '.join(map(str, READABLE_VERSIONS))}")
    return m


def load_dataset(path: str | Path):
    """One row per finished scenario (sorted by ``scenario_index``), inputs and outputs as
    columns; the manifest in ``df.attrs["manifest"]``, failed scenarios (left out) in
    ``df.attrs["failed"]`` ({index: message}). Raises :class:`InputError` for a missing
    directory, a missing or bad manifest, or a corrupt shard."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    d = Path(path)
    m = read_manifest(d)
    expected = ["scenario_index", *domain.INPUT_COLUMNS, *domain.OUTPUT_COLUMNS, ERROR_COLUMN]
    stored = ["scenario_index", *domain.INPUT_COLUMNS, *STORED_OUTPUT_COLUMNS, ERROR_COLUMN]
    shards = m["shards"]
    packs = m.get("packs", [])
    packed = _packed_shards(packs)
    parts = [(pk["file"], pk["start"], pk["stop"]) for pk in packs]
    parts += [(sh["file"], sh["start"], sh["stop"]) for k, sh in enumerate(shards)
              if k not in packed]
    tables = []
    for name, start, stop in sorted(parts, key=lambda part: part[1]):
        f = d / name
        if not f.exists():
            if name.startswith("pack-"):
                raise InputError(f"dataset {str(d)!r}: pack {name} (scenarios {start}-"
                                 f"{stop - 1}) is missing; re-run the generation to redo it")
            continue
        try:
            t = pq.read_table(f)
        except (pa.ArrowException, OSError) as exc:
            kind = "pack" if name.startswith("pack-") else "shard"
            raise InputError(f"dataset {str(d)!r}: {kind} {name} is corrupt ({exc}); "
                             "delete it and re-run the generation to redo it") from None
        idx = t.column("scenario_index").to_numpy() if "scenario_index" in t.column_names \
            else None
        if (t.column_names not in (expected, stored) or idx is None
                or not np.array_equal(idx, np.arange(start, stop))):
            raise InputError(f"dataset {str(d)!r}: {name} does not hold scenarios "
                             f"{start}-{stop - 1} with the expected columns")
        if m.get("output_dtype") == OUTPUT_DTYPE:  # version 2: a version-1 shard rounded
            t = t.cast(_outputs_as(t.schema, OUTPUT_DTYPE))
        t = _with_max(t, expected)  # format 3 stores no "max" (a file of 1 or 2 does)
        tables.append(t.cast(_outputs_as(t.schema, np.float64)))
    if tables:
        df = pa.concat_tables(tables).to_pandas()
    else:
        df = pd.DataFrame({c: pd.Series(dtype="int64" if c == "scenario_index" else
                                        object if c == "shape" else "float64")
                           for c in expected})
    bad = df[ERROR_COLUMN].astype(str) != ""
    failed = dict(zip(df.loc[bad, "scenario_index"].astype(int), df.loc[bad, ERROR_COLUMN],
                      strict=True))
    df = df.loc[~bad].drop(columns=[ERROR_COLUMN])
    df = df.sort_values("scenario_index", kind="stable").reset_index(drop=True)
    df.attrs["manifest"] = m
    df.attrs["failed"] = failed
    return df


def dataset_hash(df) -> str:
    """SHA-256 of a training table's content (indices, inputs, outputs), independent of the
    file layout: two sets with equal numbers have equal hashes."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(df["scenario_index"].to_numpy(), dtype="<i8").tobytes())
    h.update("\n".join(df["shape"].astype(str)).encode())
    for c in (*domain.CONTINUOUS, *domain.OUTPUT_COLUMNS):
        h.update(np.ascontiguousarray(df[c].to_numpy(), dtype="<f8").tobytes())
    return h.hexdigest()


def arrays(df) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(shape index (n,), continuous SI (n, 4), outputs m/s (n, 184)) of a training table."""
    shape = df["shape"].astype(str).to_numpy()
    bad = sorted(set(shape) - set(domain.SHAPES))
    if bad:
        raise InputError(f"dataset: shape values {bad} are not covered; allowed values: "
                         f"{', '.join(domain.SHAPES)}")
    shape_idx = np.array([domain.SHAPES.index(s) for s in shape], dtype=np.int64)
    cont = df[list(domain.CONTINUOUS)].to_numpy(dtype=np.float64)
    y = df[list(domain.OUTPUT_COLUMNS)].to_numpy(dtype=np.float64)
    return shape_idx, cont, y
