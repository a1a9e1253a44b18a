"""Green's functions of the ground model, and superposition of moving axle loads.

Why this is exact (DESIGN.md 3.6): the FE ground model is linear and time-invariant, and
so is the Newmark recursion with a constant dt. The response at the receivers to any
sequence of nodal forces is therefore a discrete convolution of those forces with the
response to a unit force applied at one time sample (the discrete Green's function). On a
mesh that is uniform in x along the wheel path, the Green's function of a wheel-track node
at x_j is that of the node at x = 0 shifted by x_j, so one FE run gives them all:

1. per soil, once: one FE run with a unit vertical force (1 N on the half model, one time
   sample) at the wheel-track node (0, y_w, 0), on the quarter model (symmetry planes y = 0
   and x = 0), recording the surface velocity on the grid (xi, d) for xi = 0, h, ..., P and
   the receiver distances d = 2..24 m;
2. per scenario: the axle loads are spread on the path nodes x_j in [-P, P] with the
   weights of :func:`highfi.ground.spreading_weights` (Keys' cubic kernel by default, the
   linear shape functions of the wheel-track line with ``spreading="linear"``, as the
   direct FE run does with the same setting), and each node's
   force history is convolved (FFT) with G(-x_j), using the mirror symmetry
   G_x(-xi) = -G_x(xi), G_y(-xi) = G_y(xi), G_z(-xi) = G_z(xi).

What is not exact: translation invariance holds for the uniform part of the mesh, but the
absorbing boundaries are at fixed places, so a shifted source sees them at other distances;
and the Green's function is recorded over a finite ``duration_s``. Both errors are measured
against the direct moving-load run on the same mesh (``highfi verify superposition``).

The load path is finite, |x| <= P: axle loads are tapered to zero over the last
``taper_m`` metres of the path (a cosine ramp) so that a load does not appear or vanish
abruptly. The same tapered loads drive the direct run (``tapered_axle_forces``).

File format (``.npz``, no pickles): ``velocity`` float64 (3, n_distances, n_xi, n_t) in
m/s per N, ``xi_m``, ``distances_m``, and ``meta_json`` (a JSON string: format version,
soil (as a TOML-equivalent dict), mesh spec, dt, duration, f_max, wheel track, code
version, timings). Written atomically: a file at the final path is always complete.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import fft as sfft

from highfi import __version__
from highfi.errors import InputError, check_choice, check_range
from highfi.mesh import (
    PRODUCTION_SPEC,
    TEST_SPEC,
    MeshSpec,
    build_mesh,
    horizontal_spacing,
    require_memory,
)
from highfi.soil import Soil, soil_from_dict, to_toml

GREEN_FORMAT_VERSION = 1
DISTANCES_M = tuple(float(d) for d in range(2, 25))
# kernel spectra kept per Green's function: a 5 s record's spectrum takes 21 MB, the slowest
# crossing's (8 s, every frequency) 130 MB
KERNEL_CACHE_BYTES = 256e6


@dataclass(frozen=True)
class GreenSpec:
    """How a Green's function is computed.

    ``mesh`` is the half-model spec with a symmetric load path ``x_range_m = (-P, P)``;
    the Green's run uses its quarter model (x >= 0), the direct run the half model.
    ``dt_s`` Newmark step (s); ``duration_s`` length of the recorded impulse response (s);
    ``taper_m`` length of the cosine taper of the loads at both path ends (m).
    ``x_by_reciprocity``: take the x component from a second run instead of from
    translation (see :func:`compute_green_function`). ``precision``: of the sparse
    factorisation and solves: "double", "single" (PARDISO only: 1.6x faster solves,
    docs/ground.md section 6) or "auto" (single with PARDISO, else double).
    """

    mesh: MeshSpec = PRODUCTION_SPEC
    dt_s: float = 0.002
    duration_s: float = 1.5
    wheel_track_y_m: float = 1.0
    distances_m: tuple[float, ...] = DISTANCES_M
    taper_m: float = 3.0
    solver: str = "auto"
    mass: str = "mixed"
    x_by_reciprocity: bool = False
    precision: str = "double"

    def __post_init__(self) -> None:
        x0, x1 = self.mesh.x_range_m
        if self.mesh.symmetric_x or not math.isclose(x0, -x1):
            raise InputError(f"GreenSpec.mesh.x_range_m = ({x0:g}, {x1:g}) m must be a "
                             "symmetric half-model path (-P, P)")
        check_range("dt_s", self.dt_s, 1e-4, 0.01, "s")
        check_range("duration_s", self.duration_s, 10 * self.dt_s, 20.0, "s")
        check_range("taper_m", self.taper_m, 0.0, x1, "m")
        check_choice("precision", self.precision, ("double", "single", "auto"))

    @property
    def path_half_length_m(self) -> float:
        return float(self.mesh.x_range_m[1])

    @property
    def quarter_mesh(self) -> MeshSpec:
        return replace(self.mesh, symmetric_x=True, x_range_m=(0.0, self.path_half_length_m))

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    @property
    def factor_precision(self) -> str:
        """The precision the factorisation will have on this machine ("auto" resolved:
        :func:`highfi.ground.resolve_solver`), for the memory estimate."""
        from highfi.ground import resolve_solver

        return resolve_solver(self.solver, self.precision)[1]


#: Production spec of the seed's soil: h = 0.5 m (f_max 30 Hz at 7 points per shortest shear
#: wavelength), path |x| <= 12 m, dt = 2 ms, impulse response recorded for 1.5 s; the x
#: component by reciprocity (exact for every path node, 23 more right-hand sides); PARDISO
#: in single precision where it is installed (kernels equal the double ones to ~1e-5).
PRODUCTION_GREEN = GreenSpec(x_by_reciprocity=True, precision="auto")

#: Elements per shortest shear wavelength at 30 Hz that :func:`production_green` asks of the
#: horizontal spacing (N = 7.07 for ducarne2017 at h = 1/2 m; Bloch phase-speed error of
#: about -2 % in the worst direction at N = 7, docs/ground.md).
PRODUCTION_MIN_ELEMENTS_PER_WAVELENGTH = 7.0


def production_green(soil: Soil) -> GreenSpec:
    """:data:`PRODUCTION_GREEN` with the horizontal element size of ``soil``: the largest
    divisor of 1 m giving at least :data:`PRODUCTION_MIN_ELEMENTS_PER_WAVELENGTH` elements
    per shortest shear wavelength at the spec's f_max (h = 1/2 m for ducarne2017, whose
    softest layer has c_S = 106 m/s; h = 1/3 m for a 95 m/s top layer)."""
    rule = replace(PRODUCTION_SPEC, h_m=None,
                   points_per_wavelength=PRODUCTION_MIN_ELEMENTS_PER_WAVELENGTH)
    h = horizontal_spacing(soil, rule)
    return replace(PRODUCTION_GREEN, mesh=replace(PRODUCTION_GREEN.mesh, h_m=h))


#: Small spec for tests (seconds).
TEST_GREEN = GreenSpec(mesh=TEST_SPEC, dt_s=0.005, duration_s=1.0, distances_m=(2.0, 3.0, 4.0),
                       taper_m=1.0)


@dataclass(frozen=True, eq=False)
class GreenFunction:
    """Surface-velocity Green's function of one soil on one mesh.

    ``velocity[c, i, k, n]``: component c (x, y, z) at (xi_m[k], distances_m[i], 0), time
    n dt, per newton of vertical force (+z, on the half model) at (0, wheel_track_y_m, 0) at
    time sample 0. With ``meta["x_component"] == "reciprocity"`` the x entry is instead
    minus the x velocity at (0, distances_m[i], 0) due to that force at (xi_m[k],
    wheel_track_y_m, 0), the same quantity in a translation-invariant model, computed for
    every path node (:func:`_x_by_reciprocity`).
    """

    velocity: np.ndarray
    xi_m: np.ndarray
    distances_m: np.ndarray
    dt_s: float
    wheel_track_y_m: float
    taper_m: float
    meta: dict
    # kernel spectra by (n_fft, n_freq): [array, uses]; not copied by dataclasses.replace,
    # not pickled (a worker builds its own)
    _spectra: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __getstate__(self) -> dict:
        return self.__dict__ | {"_spectra": {}}

    @property
    def soil_id(self) -> str:
        return self.meta["soil"]["id"]

    @property
    def f_max_hz(self) -> float:
        return float(self.meta["f_max_hz"])

    @property
    def h_m(self) -> float:
        return float(self.xi_m[1] - self.xi_m[0])

    @property
    def path_x_m(self) -> np.ndarray:
        """Path nodes x_j = -P, ..., P (m)."""
        return np.concatenate([-self.xi_m[:0:-1], self.xi_m])

    def computed_with(self, spec: GreenSpec) -> bool:
        """Whether this Green's function was computed with exactly ``spec`` (as stored in
        its metadata; a file from before a field was added does not match)."""
        return self.meta.get("spec") == _spec_dict(spec)

    def kernel_spectrum(self, n_fft: int, n_freq: int | None = None) -> np.ndarray:
        """rFFT of G(-x_j) for all path nodes, its first ``n_freq`` frequencies:
        (3, n_distances, n_path, n_freq), read-only.

        The path node x_j is the stored node |j - (n_xi - 1)| (the x component changes
        sign for x_j > 0), so only the n_xi stored records are transformed and the
        spectra are then indexed: the same numbers as transforming the n_path records,
        in half the time. Spectra are kept up to :data:`KERNEL_CACHE_BYTES` in all (one
        larger than that is not kept); to make room, the one used least often goes first
        (of those, the least recently used). Every 5 s record (the shortest, every crossing
        above about 20 km/h) has the same length, so most scenarios of a training set
        reuse one entry, which the slow crossings' spectra (each of its own length, used
        once) do not push out."""
        key = (n_fft, n_freq)
        cache = self._spectra
        if key in cache:
            entry = cache.pop(key)
            entry[1] += 1
            cache[key] = entry  # most recently used last
            return entry[0]
        n_xi = self.xi_m.size
        n_keep = n_fft // 2 + 1 if n_freq is None else min(n_freq, n_fft // 2 + 1)
        nbytes = 16 * self.velocity[:, :, :1, :1].size * (2 * n_xi - 1) * n_keep
        if nbytes <= KERNEL_CACHE_BYTES:  # make room first: the peak stays near the budget
            while sum(a.nbytes for a, _ in cache.values()) + nbytes > KERNEL_CACHE_BYTES:
                fewest = min(e[1] for e in cache.values())
                cache.pop(next(k for k, e in cache.items() if e[1] == fewest))
        stored = sfft.rfft(np.asarray(self.velocity, dtype=float), n=n_fft, axis=-1)
        stored = stored[..., :n_freq]
        spec = np.empty(stored.shape[:2] + (2 * n_xi - 1,) + stored.shape[3:], stored.dtype)
        spec[:, :, n_xi - 1:] = stored  # x_j >= 0
        spec[:, :, :n_xi - 1] = stored[:, :, :0:-1]  # x_j < 0: the mirrored stored node
        spec[0, :, n_xi:, :] *= -1.0
        spec.flags.writeable = False
        if spec.nbytes <= KERNEL_CACHE_BYTES:
            cache[key] = [spec, 1]
        return spec


def taper_weights(x_m: np.ndarray, half_length_m: float, taper_m: float) -> np.ndarray:
    """Cosine taper: 1 for |x| <= P - taper, 0 beyond P, smooth in between (-)."""
    x = np.abs(np.asarray(x_m, dtype=float))
    if taper_m <= 0:
        return (x <= half_length_m).astype(float)
    s = np.clip((half_length_m - x) / taper_m, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def tapered_axle_forces(x_m: np.ndarray, force_n: np.ndarray, half_length_m: float,
                        taper_m: float) -> np.ndarray:
    """Axle forces (N) multiplied by the path taper at their positions."""
    return np.asarray(force_n, dtype=float) * taper_weights(x_m, half_length_m, taper_m)


def path_nodal_forces(path_x_m: np.ndarray, x_m: np.ndarray, force_n: np.ndarray,
                      spreading: str | None = None) -> np.ndarray:
    """Vertical nodal forces (N, +z) on the half model's path nodes: (n_path, nt).

    Each axle force (both wheels, pushing down) gives -F/2 on the half model, spread on the
    path nodes around its position with ``spreading`` (None: the default,
    :data:`highfi.ground.DEFAULT_SPREADING`; :func:`highfi.ground.spreading_weights`), as
    :func:`highfi.ground.wheel_track_loads` does for the direct run. Loads off the path are
    dropped (they are tapered to zero before it ends).
    """
    from highfi.ground import DEFAULT_SPREADING, spreading_weights

    xn = np.asarray(path_x_m, dtype=float)
    x_m = np.atleast_2d(x_m)
    force_n = np.atleast_2d(force_n)
    n_path, nt = xn.size, x_m.shape[1]
    h = xn[1] - xn[0]
    out = np.zeros((n_path, nt))
    cols = np.arange(nt)
    for xa, fa in zip(x_m, force_n, strict=True):
        on = fa != 0
        idx, w = spreading_weights((xa[on] - xn[0]) / h, n_path,
                                   spreading or DEFAULT_SPREADING)
        np.add.at(out, (idx, np.broadcast_to(cols[on][:, None], idx.shape)),
                  -0.5 * fa[on][:, None] * w)
    return out


def superpose(gf: GreenFunction, x_m: np.ndarray, force_n: np.ndarray,
              f_cut_hz: float | None = None, spreading: str | None = None) -> np.ndarray:
    """Receiver velocities (m/s), (3, n_distances, nt), of axle loads sampled at gf.dt_s.

    ``x_m``, ``force_n``: (n_axles, nt) positions (m) and forces (N, both wheels, >= 0),
    already tapered (:func:`tapered_axle_forces`). ``f_cut_hz``: if given, the convolution
    is done for the frequencies below it only (the result is band-limited to f_cut; the
    pipeline low-passes at f_max < f_cut anyway), which is several times faster.
    ``spreading``: of the loads on the path nodes (:func:`path_nodal_forces`).

    The band limit is applied only to a record whose loads have ended (every nodal force
    zero at the last sample); otherwise the whole band is convolved. A record that ends
    with loads on the path (a slow crossing: the record stops ``TAIL_S`` after the rear
    axle left the hump, with the vehicle still on the path) is a force history cut off
    abruptly. The exact convolution is causal, so the cut does not reach the samples before
    it; a band limit by truncating the spectrum is not, and its ringing from the cut runs
    back into the end of the record (measured: 17 times the true peak x velocity at 3 m,
    half-sine 143 mm x 5.9 m at 10.6 km/h, and the PPV then depended on whether the
    decimation kept the last sample)."""
    force_n = np.atleast_2d(np.asarray(force_n, dtype=float))
    nt = force_n.shape[1]
    f = path_nodal_forces(gf.path_x_m, x_m, force_n, spreading)
    active = np.flatnonzero(np.any(f != 0, axis=1))
    n_fft = sfft.next_fast_len(nt + gf.velocity.shape[-1] - 1, real=True)
    n_all = n_fft // 2 + 1
    if f_cut_hz is None or np.any(f[:, -1] != 0):
        n_freq = n_all
    else:
        n_freq = min(n_all, int(f_cut_hz * n_fft * gf.dt_s) + 2)
    spec = gf.kernel_spectrum(n_fft, n_freq)
    f_hat = sfft.rfft(f[active], n=n_fft, axis=-1)[:, :n_freq]
    # sum over path nodes, frequency by frequency: (cd, j, w) x (j, w) -> (cd, w); the
    # loads usually reach every node, and then the spectra are used without a copy
    s = spec if active.size == f.shape[0] else spec[:, :, active, :]
    s = s.reshape(-1, active.size, n_freq)
    out_hat = np.einsum("ajw,jw->aw", s, f_hat).reshape(3, -1, n_freq)
    return sfft.irfft(out_hat, n=n_fft, axis=-1)[..., :nt]


# ---------------------------------------------------------------- computing and storing

def _spec_dict(spec: GreenSpec) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(spec)))


def _soil_dict(soil: Soil) -> dict:
    return {"id": soil.id, "name": soil.name, "toml": to_toml(soil)}


def green_soil(gf: GreenFunction) -> Soil:
    """The soil a Green's function was computed for (from its metadata)."""
    return soil_from_dict(tomllib.loads(gf.meta["soil"]["toml"]), where="Green's function soil")


def mesh_spec_from_dict(d: dict) -> MeshSpec:
    """A MeshSpec from its stored dict (JSON lists back to tuples; fields added since the
    dict was written take their defaults)."""
    return MeshSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def green_mesh_spec(gf: GreenFunction) -> MeshSpec:
    """The half-model mesh spec of a Green's function (that of the direct run)."""
    return mesh_spec_from_dict(gf.meta["spec"]["mesh"])


def compute_green_function(soil: Soil, spec: GreenSpec = PRODUCTION_GREEN, *,
                           max_memory_bytes: float | None = 12 * 2**30,
                           progress: Callable[[int, int], None] | None = None
                           ) -> GreenFunction:
    """One FE run of the quarter model: unit vertical impulse at the wheel-track node at
    x = 0, surface velocities recorded on the (xi, distance) grid. Refuses (InputError)
    a model whose estimated peak memory exceeds ``max_memory_bytes``."""
    from highfi.ground import impulse_response, model_from_mesh, newmark_system

    qspec = spec.quarter_mesh
    require_memory(soil, qspec, max_memory_bytes, "Green's function model",
                   precision=spec.factor_precision)
    t0 = time.perf_counter()
    mesh = build_mesh(soil, qspec)
    model = model_from_mesh(mesh, mass=spec.mass)
    t1 = time.perf_counter()
    system = newmark_system(model, spec.dt_s, spec.solver, precision=spec.precision)
    t2 = time.perf_counter()
    h = mesh.h_m
    n_xi = int(round(spec.path_half_length_m / h)) + 1
    xi = np.arange(n_xi) * h
    dist = np.asarray(spec.distances_m, dtype=float)
    record = np.array([[mesh.node_at(x, d, 0.0) for x in xi] for d in dist]).ravel()
    source = mesh.node_at(0.0, spec.wheel_track_y_m, 0.0)
    # one progress scale over both runs when the x component comes from a second one
    n_total = spec.n_steps * (2 if spec.x_by_reciprocity else 1)
    z_progress = None if progress is None else (lambda n, _: progress(n, n_total))
    _, v, _ = impulse_response(system, source, spec.n_steps, record, component=2,
                               progress=z_progress)
    # 1 N on the quarter model's symmetry plane x = 0 is 2 N on the half model.
    velocity = (0.5 * v).reshape(3, dist.size, n_xi, spec.n_steps)
    t3 = time.perf_counter()
    timings = {"assembly": t1 - t0, "factorize": t2 - t1, "steps": t3 - t2,
               "per_step": (t3 - t2) / spec.n_steps}
    n_dofs, solver_name = int(model.n_dofs), system.solver
    solver_precision = system.factor.precision
    del system, model  # free the factor before a second one is made
    if spec.x_by_reciprocity:
        x_progress = None if progress is None else (
            lambda n, _: progress(spec.n_steps + n, n_total))
        velocity[0] = _x_by_reciprocity(mesh, spec, xi, dist, timings, x_progress)
    meta = {
        "format_version": GREEN_FORMAT_VERSION,
        "code_version": __version__,
        "soil": _soil_dict(soil),
        "spec": _spec_dict(spec),
        "f_max_hz": float(qspec.f_max_hz),
        "h_m": float(h),
        "n_dofs": n_dofs,
        "solver": solver_name,
        "solver_precision": solver_precision,
        "x_component": "reciprocity" if spec.x_by_reciprocity else "translation",
        "timings_s": timings,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    return GreenFunction(velocity, xi, dist, spec.dt_s,
                         spec.wheel_track_y_m, spec.taper_m, meta)


def _x_by_reciprocity(mesh, spec: GreenSpec, xi: np.ndarray, dist: np.ndarray,
                      timings: dict, progress) -> np.ndarray:
    """The x component of the kernel, (n_distances, n_xi, n_steps), exact for every path
    node instead of translated from the node at x = 0.

    Reciprocity (K, M, C symmetric, zero initial state): the x velocity at receiver (0, d)
    due to a unit z force at the path node (xi, y_w) equals the z velocity at (xi, y_w) due
    to a unit x force at (0, d). A unit x force on the plane x = 0 makes u_x even and u_y,
    u_z odd in x: the quarter model with u_y = u_z = 0 on x = 0 (``antisymmetric_faces``),
    one right-hand side per receiver, z velocity recorded along the wheel track. Stored in
    the translation convention of :attr:`GreenFunction.velocity` (kernel_spectrum takes
    G(-x_j), and flips the x sign for x_j > 0), i.e. as minus the reciprocal response. This
    is what the direct run computes for a load at any path node, boundaries included."""
    from highfi.ground import impulse_responses, model_from_mesh, newmark_system

    t0 = time.perf_counter()
    model = model_from_mesh(mesh, mass=spec.mass, antisymmetric_faces=("x_min",))
    t1 = time.perf_counter()
    system = newmark_system(model, spec.dt_s, spec.solver, precision=spec.precision)
    t2 = time.perf_counter()
    rec = model.dofs([mesh.node_at(0.0, d, 0.0) for d in dist], 0)
    path = model.dofs([mesh.node_at(x, spec.wheel_track_y_m, 0.0) for x in xi], 2)
    r = impulse_responses(system, rec, spec.n_steps, path, progress=progress)
    t3 = time.perf_counter()
    timings.update({"x_assembly": t1 - t0, "x_factorize": t2 - t1, "x_steps": t3 - t2,
                    "x_per_step": (t3 - t2) / spec.n_steps, "x_rhs": int(len(dist))})
    return -0.5 * r


def save_green(gf: GreenFunction, path: str | Path) -> Path:
    """Write ``gf`` to ``path`` (.npz) atomically, with a ``manifest.json`` beside it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, velocity=gf.velocity, xi_m=gf.xi_m,
                                distances_m=gf.distances_m,
                                meta_json=np.array(json.dumps(gf.meta)))
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a data file is for everyone
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    manifest = {"file": path.name, "sha256": file_sha256(path),
                "produced_by": f"highfi green --soil {gf.soil_id} (highfi {__version__})",
                **{k: gf.meta[k] for k in ("format_version", "code_version", "f_max_hz",
                                           "h_m", "n_dofs", "solver", "timings_s",
                                           "created_utc", "spec", "soil")},
                "x_component": gf.meta.get("x_component", "translation")}
    mpath = path.with_name("manifest.json")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".manifest.", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(manifest, fh, indent=2)
    os.chmod(tmp, 0o644)
    os.replace(tmp, mpath)
    return path


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_green(path: str | Path) -> GreenFunction:
    """Read a Green's function file (no pickles); InputError if it is not a valid one."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"Green's function file {str(path)!r} does not exist (compute it with"
                         " `highfi green --soil SOIL --out PATH`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            velocity, xi, dist = z["velocity"], z["xi_m"], z["distances_m"]
            meta = json.loads(str(z["meta_json"]))
    except Exception as exc:  # zipfile, KeyError, ValueError, JSON errors: all "not valid"
        raise InputError(f"Green's function file {path.name} is not a valid file ({exc})"
                         ) from None
    if meta.get("format_version") != GREEN_FORMAT_VERSION:
        raise InputError(f"Green's function file {path.name}: format_version = "
                         f"{meta.get('format_version')!r}; this code reads version "
                         f"{GREEN_FORMAT_VERSION} (recompute it with `highfi green`)")
    spec = meta["spec"]
    if velocity.shape != (3, dist.size, xi.size, int(round(spec["duration_s"] / spec["dt_s"]))):
        raise InputError(f"Green's function file {path.name}: array shapes do not match")
    return GreenFunction(velocity, xi, dist, float(spec["dt_s"]), float(spec["wheel_track_y_m"]),
                         float(spec["taper_m"]), meta)
