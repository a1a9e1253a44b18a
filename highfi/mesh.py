"""Graded structured hexahedral mesh of the half (or quarter) ground model.

Geometry and conventions (contracts with the rest of the code): x along the road, y across,
z vertical up, the ground surface (top of the road) at z = 0 and soil below. The half
model covers y >= 0 with a symmetry plane at y = 0; the quarter model (``symmetric_x``,
Lamb's problem) also has x >= 0 with a symmetry plane at x = 0.

Element-size rule (written here and in docs/ground.md)
------------------------------------------------------
Trilinear hexahedra (Hex1), selective reduced integration of the volumetric term, mixed
mass matrix (half consistent, half row-sum lumped):

    h <= c_S / (N f_max),   N = POINTS_PER_WAVELENGTH = 8 elements per shear wavelength

with c_S the smallest shear speed of the material at that depth. A Bloch-wave analysis of
the infinite Hex1 mesh (``highfi.ground.bloch_phase_speed_error``) gives, for this
element, a shear phase-speed error between -1.5 % and -0.1 % over all propagation
directions at N = 8 (-1.0 %..0.0 % at N = 10, -2.8 %..-0.3 % at N = 6); the error falls
as 1/N^2, so the bulk of a signal, below f_max, is much more accurate. The consistent mass
gives +1.1..+2.6 % at N = 8 and the lumped mass -4.0..-2.6 %.

* x, y (horizontal): one uniform spacing ``h`` over the load path / receiver x-range and
  over y in [0, y_max], set by the smallest shear speed of the model (the top soil layer:
  the mesh is a tensor product, so the surface spacing holds at every depth). ``h`` is a
  divisor of 1 m (1, 1/2, 1/3, ...) so that the receivers (integer metres from the road
  axis) and the wheel track (y = 1.0 m) are mesh nodes. Beyond the uniform regions, a
  geometric grading (ratio ``grading_ratio`` <= 1.2) up to ``max_size_factor * h`` leads
  to the absorbing (Lysmer) faces.
* z (depth): every road and soil layer interface is a mesh plane; inside each layer the
  spacing grows geometrically (same ratio) from the size above up to the local rule
  ``c_S(layer) / (N f_max)``, capped at ``max_size_factor * h``; at the surface it starts
  at ``h`` or less. The z grading ratio (``z_grading_ratio``, default 1.3) may exceed the
  horizontal one because the thin road layers (0.12-0.25 m) would otherwise impose many
  thin soil elements below them; a size step of 1.3 is still smooth for waves of 8 or more
  elements per wavelength.
* ``deep_grading_from_m`` (default None: the rule holds at every depth): below that depth
  the z spacing grows to the cap regardless of the rule. Surface (Rayleigh) waves decay
  within about one wavelength, and the body waves that go down are absorbed, not
  recorded; used for the Lamb's-problem benchmark of a homogeneous half-space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from highfi.errors import InputError, check_choice, check_range
from highfi.soil import Soil

__all__ = [
    "POINTS_PER_WAVELENGTH",
    "MeshSpec",
    "BoxFaces",
    "GroundMesh",
    "MemoryEstimate",
    "PRODUCTION_SPEC",
    "TEST_SPEC",
    "build_mesh",
    "mesh_from_coordinates",
    "grid_coordinates",
    "horizontal_spacing",
    "estimate_memory_bytes",
    "estimate_memory",
]

#: Elements (= nodes, linear elements) per shortest shear wavelength: see module docstring.
POINTS_PER_WAVELENGTH = 8.0

#: Local node order of a hexahedron as (bx, by, bz) bits: the order skfem's MeshHex uses.
HEX_BITS = np.array(
    [[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1], [1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 1, 1]],
    dtype=np.int64,
)


@dataclass(frozen=True)
class MeshSpec:
    """What the mesh must resolve and cover (SI units).

    ``x_range_m``: region of uniform x spacing (load path and receiver x-range), both ends
    rounded outwards to a multiple of h. ``y_max_m``: uniform y spacing over [0, y_max]
    (must cover the receivers). ``margin_m``: graded region between the uniform regions and
    the absorbing x and y faces. ``depth_m``: depth of the absorbing bottom face.
    ``h_m`` overrides the spacing given by the element-size rule (it must divide 1 m).
    ``absorbing_beta_s`` > 0 makes the graded margins an absorbing layer: extra
    stiffness-proportional damping rising as s^2 from 0 at the uniform region to
    ``absorbing_beta_s`` at ``absorbing_width_m`` into the margin (None: the whole margin),
    constant beyond (s = normalised position across the ramp; below
    ``deep_grading_from_m`` also towards the bottom), in ``absorbing_levels`` steps (each a
    damped copy of the layer's material). The ramp must lie where the elements still carry
    the waves: graded elements too coarse for them reflect (docs/ground.md section 5).
    """

    f_max_hz: float = 30.0
    points_per_wavelength: float = POINTS_PER_WAVELENGTH
    h_m: float | None = None
    x_range_m: tuple[float, float] = (-12.0, 12.0)
    y_max_m: float = 25.0
    margin_m: float = 10.0
    depth_m: float = 25.0
    grading_ratio: float = 1.15
    z_grading_ratio: float = 1.3
    max_size_factor: float = 4.0
    symmetric_x: bool = False
    deep_grading_from_m: float | None = None
    absorbing_beta_s: float = 0.0
    absorbing_width_m: float | None = None
    absorbing_levels: int = 8

    def __post_init__(self) -> None:
        check_range("f_max_hz", self.f_max_hz, 0.0, 1000.0, "Hz", lo_open=True)
        check_range("points_per_wavelength", self.points_per_wavelength, 2.0, 100.0, "")
        if self.h_m is not None:
            check_range("h_m", self.h_m, 0.0, 1.0, "m", lo_open=True)
            k = 1.0 / self.h_m
            if abs(k - round(k)) > 1e-9:
                raise InputError(f"h_m = {self.h_m:g} m must divide 1 m (1, 1/2, 1/3, ...) so "
                                 "that receivers and the wheel track are nodes")
        x0, x1 = self.x_range_m
        check_range("x_range_m[0]", x0, -1e3, 1e3, "m")
        check_range("x_range_m[1]", x1, x0, 1e3, "m", lo_open=True)
        if self.symmetric_x and x0 != 0.0:
            raise InputError(f"x_range_m[0] = {x0:g} m: the quarter model (symmetric_x) needs "
                             "x_range_m[0] = 0")
        check_range("y_max_m", self.y_max_m, 1.0, 1e3, "m")
        check_range("margin_m", self.margin_m, 0.0, 1e3, "m")
        check_range("depth_m", self.depth_m, 0.5, 1e3, "m")
        check_range("grading_ratio", self.grading_ratio, 1.0, 1.3, "")
        check_range("z_grading_ratio", self.z_grading_ratio, 1.0, 1.5, "")
        check_range("max_size_factor", self.max_size_factor, 1.0, 20.0, "")
        if self.deep_grading_from_m is not None:
            check_range("deep_grading_from_m", self.deep_grading_from_m, 0.0, self.depth_m,
                        "m")
        check_range("absorbing_beta_s", self.absorbing_beta_s, 0.0, 0.5, "s")
        check_range("absorbing_levels", self.absorbing_levels, 1, 64, "")
        if self.absorbing_width_m is not None:
            check_range("absorbing_width_m", self.absorbing_width_m, 0.0, self.margin_m, "m",
                        lo_open=True)


#: Production mesh of the seed soil: h = 1/2 m (rule N = 8 at 26.5 Hz for c_S = 106 m/s;
#: N = 7.1 at 30 Hz), load path and receiver x-range |x| <= 12 m, receivers to 24 m;
#: 30 m graded margins (elements up to 8 h = 4 m) to the x and y absorbing faces: with the
#: near-incompressible deep layers the Lysmer faces must be far from the sources for the
#: model to be translation invariant along x (docs/ground.md section 10; 10 m margins gave
#: 34 % between Green's functions and the direct run in the x component). The first 10 m of
#: the margins are an absorbing layer (stiffness-proportional damping rising to
#: beta = 0.01 s, constant beyond): without it the graded elements, too coarse for the
#: surface waves, sent 30-72 % of a Rayleigh pulse back to the receivers (Lamb's problem
#: with this margin layout, docs/ground.md section 5); with it 1.6-4.1 %.
PRODUCTION_SPEC = MeshSpec(f_max_hz=30.0, h_m=0.5, x_range_m=(-12.0, 12.0), y_max_m=25.0,
                           margin_m=30.0, depth_m=25.0, max_size_factor=8.0,
                           absorbing_beta_s=0.01, absorbing_width_m=10.0)

#: Small mesh for tests (seconds).
TEST_SPEC = MeshSpec(f_max_hz=10.0, h_m=1.0, x_range_m=(-3.0, 3.0), y_max_m=4.0,
                     margin_m=2.0, depth_m=4.0, grading_ratio=1.2, max_size_factor=2.0)


def horizontal_spacing(soil: Soil, spec: MeshSpec) -> float:
    """Horizontal spacing h: ``spec.h_m`` or the largest divisor of 1 m obeying the rule."""
    if spec.h_m is not None:
        return float(spec.h_m)
    h_rule = soil.min_shear_speed_m_s / (spec.points_per_wavelength * spec.f_max_hz)
    if h_rule >= 1.0:
        return 1.0
    return 1.0 / math.ceil(1.0 / h_rule - 1e-9)


def _graded(length: float, h_start: float, h_max: float, ratio: float) -> np.ndarray:
    """Element sizes filling ``length`` exactly: h_start q, h_start q^2, ... capped at h_max.

    n is the smallest count with which ratio ``ratio`` reaches ``length``; the actual ratio
    q <= ratio is then found by bisection so that the sizes sum to ``length``."""
    if length <= 0.0:
        return np.zeros(0)

    def sizes(n: int, q: float) -> np.ndarray:
        return np.minimum(h_start * q ** np.arange(1, n + 1), h_max)

    n = 1
    while sizes(n, ratio).sum() < length * (1 - 1e-12):
        n += 1
    lo, hi = 1e-3, ratio
    for _ in range(200):
        q = 0.5 * (lo + hi)
        if sizes(n, q).sum() < length:
            lo = q
        else:
            hi = q
    arr = sizes(n, 0.5 * (lo + hi))
    return arr * (length / arr.sum())


def _uniform(a: float, b: float, h: float) -> np.ndarray:
    n = int(round((b - a) / h))
    return a + h * np.arange(n + 1)


def _z_planes(soil: Soil, spec: MeshSpec, h: float) -> np.ndarray:
    """z coordinates (ascending, from -depth to 0)."""
    n_rule = spec.points_per_wavelength * spec.f_max_hz
    h_cap = spec.max_size_factor * h
    depth = spec.depth_m
    planes = {0.0, depth}
    extra = () if spec.deep_grading_from_m is None else (spec.deep_grading_from_m,)
    for d in soil.interface_depths_m + soil.road_interface_depths_m + extra:
        if 1e-9 < d < depth - 1e-9:
            planes.add(round(d, 12))
    planes = sorted(planes)
    road_d = soil.road_interface_depths_m
    sizes: list[float] = []
    prev = None
    for top, bot in zip(planes[:-1], planes[1:], strict=True):
        mid = 0.5 * (top + bot)
        c_s = soil.layers[soil.layer_index_at_depth(mid)].c_s_m_s
        if road_d and mid < road_d[-1]:
            ir = int(np.searchsorted(np.asarray(road_d), mid))
            c_s = min(c_s, soil.road_layers[ir].c_s_m_s)
        target = min(c_s / n_rule, h_cap)
        if spec.deep_grading_from_m is not None and top >= spec.deep_grading_from_m - 1e-9:
            target = h_cap  # below: grow to the cap (waves going down are not resolved)
        if prev is None:
            target = min(target, h)
            prev = target / spec.z_grading_ratio  # first element may be as large as target
        seg = _graded(bot - top, prev, target, spec.z_grading_ratio)
        sizes.extend(seg.tolist())
        prev = float(seg[-1])
    depths = np.concatenate([[0.0], np.cumsum(sizes)])
    # snap the interfaces exactly
    for d in planes:
        i = int(np.argmin(np.abs(depths - d)))
        depths[i] = d
    return 0.0 - depths[::-1] + 0.0  # no -0.0 at the surface


def uniform_bounds(spec: MeshSpec, h: float) -> tuple[float, float, float]:
    """(x0, x1, y1): the uniform region x in [x0, x1], y in [0, y1], the spec's ranges
    rounded outwards to multiples of h."""
    return (math.floor(spec.x_range_m[0] / h + 1e-9) * h,
            math.ceil(spec.x_range_m[1] / h - 1e-9) * h,
            math.ceil(spec.y_max_m / h - 1e-9) * h)


def grid_coordinates(soil: Soil, spec: MeshSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted x, y, z node coordinates of the tensor-product mesh."""
    h = horizontal_spacing(soil, spec)
    r, cap = spec.grading_ratio, spec.max_size_factor * h
    x0, x1, y1 = uniform_bounds(spec, h)
    xu = _uniform(x0, x1, h)
    gx = np.cumsum(_graded(spec.margin_m, h, cap, r)) if spec.margin_m > 0 else np.zeros(0)
    if spec.symmetric_x:
        x = np.concatenate([xu, x1 + gx])
    else:
        x = np.concatenate([x0 - gx[::-1], xu, x1 + gx])
    y = np.concatenate([_uniform(0.0, y1, h), y1 + gx])
    z = _z_planes(soil, spec, h)
    return x, y, z


@dataclass(frozen=True, eq=False)
class BoxFaces:
    """Axis-aligned boundary quadrilaterals of one face of the box.

    ``nodes`` (4, nf): corner nodes ordered by the bits (b1, b2) of the two tangent axes
    ``tangent_axes`` as k = b1 + 2 b2; ``element`` (nf,): the element each face belongs to;
    ``normal_axis`` 0/1/2; ``sizes`` (2, nf): edge lengths along the tangent axes.
    """

    name: str
    normal_axis: int
    tangent_axes: tuple[int, int]
    nodes: np.ndarray
    element: np.ndarray
    sizes: np.ndarray

    @property
    def area(self) -> np.ndarray:
        return self.sizes[0] * self.sizes[1]


@dataclass(frozen=True, eq=False)
class GroundMesh:
    """Tensor-product Hex1 mesh with per-element material and boundary faces.

    ``p`` (3, n_nodes), ``t`` (8, n_elements) in skfem's MeshHex local order;
    node index = ix + nx (iy + ny iz), element index = ex + (nx-1) (ey + (ny-1) ez);
    ``element_material`` indexes ``materials`` (``soil.all_materials``: soil layers then
    road layers, then ``extra_materials``: the damped copies of an absorbing margin).
    """

    soil: Soil
    spec: MeshSpec
    h_m: float
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    p: np.ndarray
    t: np.ndarray
    element_material: np.ndarray
    faces: dict[str, BoxFaces] = field(repr=False)
    extra_materials: tuple = ()

    @property
    def materials(self):
        return self.soil.all_materials + self.extra_materials

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.x), len(self.y), len(self.z)

    @property
    def n_nodes(self) -> int:
        return self.p.shape[1]

    @property
    def n_elements(self) -> int:
        return self.t.shape[1]

    @property
    def absorbing_faces(self) -> tuple[str, ...]:
        names = ["x_max", "y_max", "bottom"]
        if not self.spec.symmetric_x:
            names.insert(0, "x_min")
        return tuple(names)

    @property
    def symmetry_faces(self) -> tuple[str, ...]:
        return ("y_min", "x_min") if self.spec.symmetric_x else ("y_min",)

    def node_index(self, ix, iy, iz):
        nx, ny, _ = self.shape
        return np.asarray(ix) + nx * (np.asarray(iy) + ny * np.asarray(iz))

    @cached_property
    def element_sizes(self) -> np.ndarray:
        """(3, n_elements) edge lengths hx, hy, hz."""
        nx, ny, nz = self.shape
        dx, dy, dz = np.diff(self.x), np.diff(self.y), np.diff(self.z)
        ex, ey, ez = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1),
                                 indexing="ij")
        order = lambda a: a.transpose(2, 1, 0).ravel()  # noqa: E731  (ex fastest)
        return np.stack([dx[order(ex)], dy[order(ey)], dz[order(ez)]])

    def _axis_index(self, coord: np.ndarray, value: float, name: str, tol: float) -> int:
        i = int(np.argmin(np.abs(coord - value)))
        if abs(coord[i] - value) > tol:
            raise InputError(f"{name} = {value:g} m is not a mesh node line; nearest node "
                             f"{coord[i]:g} m (mesh spacing {self.h_m:g} m)")
        return i

    def node_at(self, x: float, y: float, z: float = 0.0, tol: float = 1e-6) -> int:
        """Index of the node at (x, y, z); InputError if there is none."""
        return int(self.node_index(self._axis_index(self.x, x, "x", tol),
                                   self._axis_index(self.y, y, "y", tol),
                                   self._axis_index(self.z, z, "z", tol)))

    def receiver_nodes(self, distances_m, x_m: float = 0.0) -> np.ndarray:
        """Surface nodes at (x_m, y = d, 0) for each distance d from the road axis."""
        d = np.atleast_1d(np.asarray(distances_m, dtype=float))
        if d.size and (d.max() > self.y[-1] or d.min() < 0):
            raise InputError(f"receiver distances {d.min():g}..{d.max():g} m must lie in the "
                             f"mesh, allowed range [0, {self.y[-1]:g}] m")
        return np.array([self.node_at(x_m, float(v), 0.0) for v in d], dtype=np.int64)

    def wheel_track_line(self, y_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(node indices, x coordinates) of the surface node line at y = y_m, along x."""
        iy = self._axis_index(self.y, y_m, "wheel_track_y_m", 1e-6)
        iz = len(self.z) - 1
        ix = np.arange(len(self.x))
        return self.node_index(ix, iy, iz).astype(np.int64), self.x.copy()

    @cached_property
    def uniform_x_range(self) -> tuple[float, float]:
        x0 = math.floor(self.spec.x_range_m[0] / self.h_m + 1e-9) * self.h_m
        x1 = math.ceil(self.spec.x_range_m[1] / self.h_m - 1e-9) * self.h_m
        return float(x0), float(x1)

    def skfem_mesh(self):
        """The same mesh as a ``skfem.MeshHex`` (node and element order kept)."""
        from skfem import MeshHex

        return MeshHex(self.p, self.t)

    def summary(self) -> str:
        nx, ny, nz = self.shape
        return (f"GroundMesh {nx}x{ny}x{nz} nodes ({self.n_nodes} nodes, {self.n_elements} "
                f"elements, {3 * self.n_nodes} DOF before symmetry), h = {self.h_m:g} m, "
                f"x {self.x[0]:g}..{self.x[-1]:g} m, y 0..{self.y[-1]:g} m, "
                f"depth {-self.z[0]:g} m")


def _faces(mesh_shape, x, y, z, name) -> BoxFaces:
    nx, ny, nz = mesh_shape
    coords = (x, y, z)
    n = (nx, ny, nz)
    axis = {"x_min": 0, "x_max": 0, "y_min": 1, "y_max": 1, "bottom": 2, "surface": 2}[name]
    at_max = name in ("x_max", "y_max", "surface")
    t1, t2 = [a for a in range(3) if a != axis]
    i1, i2 = np.meshgrid(np.arange(n[t1] - 1), np.arange(n[t2] - 1), indexing="ij")
    i1, i2 = i1.ravel(), i2.ravel()
    fixed_node = n[axis] - 1 if at_max else 0
    fixed_elem = n[axis] - 2 if at_max else 0

    def node(idx):
        return idx[0] + nx * (idx[1] + ny * idx[2])

    corners = []
    for k in range(4):
        b1, b2 = k & 1, k >> 1
        idx = [None, None, None]
        idx[axis] = np.full_like(i1, fixed_node)
        idx[t1], idx[t2] = i1 + b1, i2 + b2
        corners.append(node(idx))
    eidx = [None, None, None]
    eidx[axis] = np.full_like(i1, fixed_elem)
    eidx[t1], eidx[t2] = i1, i2
    elem = eidx[0] + (nx - 1) * (eidx[1] + (ny - 1) * eidx[2])
    sizes = np.stack([np.diff(coords[t1])[i1], np.diff(coords[t2])[i2]])
    return BoxFaces(name, axis, (t1, t2), np.stack(corners), elem.astype(np.int64), sizes)


def build_mesh(soil: Soil, spec: MeshSpec) -> GroundMesh:
    """Build the graded tensor-product mesh of ``soil`` following ``spec``."""
    x, y, z = grid_coordinates(soil, spec)
    return mesh_from_coordinates(soil, x, y, z, spec=spec, h_m=horizontal_spacing(soil, spec))


def mesh_from_coordinates(soil: Soil, x, y, z, *, spec: MeshSpec | None = None,
                          h_m: float | None = None) -> GroundMesh:
    """Tensor-product mesh from explicit node coordinates (ascending; z <= 0, z[-1] = 0).

    Materials by element centroid as in :func:`build_mesh` (road layers over
    y < road_width / 2). ``spec`` only records the intent (symmetric_x is read from it)."""
    x, y, z = (np.asarray(c, dtype=float) for c in (x, y, z))
    for name, c in (("x", x), ("y", y), ("z", z)):
        if c.ndim != 1 or c.size < 2 or np.any(np.diff(c) <= 0):
            raise InputError(f"{name} node coordinates must be ascending with >= 2 values")
    if abs(z[-1]) > 1e-12:
        raise InputError(f"z[-1] = {z[-1]:g} m: the ground surface must be at z = 0")
    if spec is None:
        spec = MeshSpec(x_range_m=(float(x[0]), float(x[-1])), y_max_m=max(1.0, y[-1]),
                        margin_m=0.0, depth_m=max(0.5, -z[0]), symmetric_x=bool(x[0] == 0.0))
    if h_m is None:
        h_m = float(np.min(np.diff(x)))
    nx, ny, nz = len(x), len(y), len(z)
    X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
    p = np.stack([a.transpose(2, 1, 0).ravel() for a in (X, Y, Z)])  # x fastest
    ex, ey, ez = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), np.arange(nz - 1),
                             indexing="ij")
    ex, ey, ez = (a.transpose(2, 1, 0).ravel() for a in (ex, ey, ez))
    t = np.stack([(ex + b[0]) + nx * ((ey + b[1]) + ny * (ez + b[2])) for b in HEX_BITS])
    # material by element centroid
    yc = 0.5 * (y[ey] + y[ey + 1])
    depth = -0.5 * (z[ez] + z[ez + 1])
    soil_idx = np.searchsorted(np.asarray(soil.interface_depths_m), depth)
    mat = soil_idx.astype(np.int64)
    if soil.road_layers:
        road_d = np.asarray(soil.road_interface_depths_m)
        in_road = (yc < 0.5 * soil.road_width_m) & (depth < road_d[-1])
        mat[in_road] = len(soil.layers) + np.searchsorted(road_d, depth[in_road])
    faces = {name: _faces((nx, ny, nz), x, y, z, name)
             for name in ("x_min", "x_max", "y_min", "y_max", "bottom", "surface")}
    extra: tuple = ()
    if spec.absorbing_beta_s > 0.0:
        xc = 0.5 * (x[ex] + x[ex + 1])
        s = absorbing_position(spec, float(h_m), xc, yc, depth)
        mat, extra = _absorbing_materials(soil.all_materials, mat, s, spec)
    return GroundMesh(soil=soil, spec=spec, h_m=float(h_m), x=x, y=y, z=z, p=p,
                      t=t.astype(np.int64), element_material=mat, faces=faces,
                      extra_materials=extra)


def absorbing_position(spec: MeshSpec, h: float, xc, yc, depth) -> np.ndarray:
    """Normalised position s in [0, 1] of points across the absorbing ramp: 0 inside the
    uniform region, rising linearly to 1 at ``absorbing_width_m`` into the margin (default:
    the whole margin) and 1 beyond; the largest over x, y and, below
    ``deep_grading_from_m``, depth (that ramp spans the deep-graded zone)."""
    x0, x1, y1 = uniform_bounds(spec, h)
    m = max(spec.margin_m if spec.absorbing_width_m is None else spec.absorbing_width_m,
            1e-12)
    sx = np.maximum(np.asarray(xc) - x1, 0.0 if spec.symmetric_x else x0 - np.asarray(xc))
    s = np.maximum(sx, np.asarray(yc) - y1) / m
    if spec.deep_grading_from_m is not None and spec.depth_m > spec.deep_grading_from_m:
        d0 = spec.deep_grading_from_m
        s = np.maximum(s, (np.asarray(depth) - d0) / (spec.depth_m - d0))
    return np.clip(s, 0.0, 1.0)


def _absorbing_materials(base: tuple, mat: np.ndarray, s: np.ndarray, spec: MeshSpec):
    """Element materials with the absorbing margin's damping: level round(L s^2) of L adds
    level / L * absorbing_beta_s to the layer's beta (a damped copy per level and layer)."""
    L = int(spec.absorbing_levels)
    level = np.rint(L * s**2).astype(np.int64)
    extra = tuple(
        replace(m, name=f"{m.name} (absorbing {lv}/{L})",
                damping_beta_s=m.damping_beta_s + spec.absorbing_beta_s * lv / L)
        for lv in range(1, L + 1) for m in base)
    return mat + level * len(base), extra


# ------------------------------------------------------------------- memory estimate

@dataclass(frozen=True)
class MemoryEstimate:
    """Up-front size of a ground model and of its Newmark factorisation."""

    n_nodes: int
    n_elements: int
    n_dofs: int
    nnz: int
    assembly_bytes: int
    matrices_bytes: int
    factor_bytes: int

    @property
    def total_bytes(self) -> int:
        return self.matrices_bytes + max(self.factor_bytes, self.assembly_bytes)

    def __str__(self) -> str:
        g = 1024.0**3
        return (f"{self.n_dofs} DOF ({self.n_nodes} nodes, {self.n_elements} elements), "
                f"nnz {self.nnz / 1e6:.1f}M, matrices {self.matrices_bytes / g:.2f} GiB, "
                f"factor ~{self.factor_bytes / g:.2f} GiB, peak ~{self.total_bytes / g:.2f} GiB")


#: Fill of the sparse Cholesky-type factor: nnz(L) ~ FILL_C * n_dof^(4/3) (3D grid, nested
#: dissection). Calibrated on PARDISO (mtype 2, METIS) runs of meshes of this module:
#: 59,200 DOF -> 42.4M (C = 18.4), 364,182 DOF -> 512M (C = 19.7) (docs/ground.md).
FILL_C = 20.0
#: Bytes per factor entry (value + PARDISO's supernodal overhead: 4.63 GB for 512M).
FACTOR_BYTES_PER_NNZ = 9.0
#: The same for a single-precision factor (PARDISO iparm[27] = 1: 4-byte values). Measured
#: on the ducarne2017 Green's-function quarter model (235,857 DOF, 292 M factor entries):
#: peak RSS 3.56 GB in double and 2.48 GB in single precision, 8.8 and 5.1 bytes per entry
#: over the matrices (docs/ground.md sections 6 and 7).
FACTOR_BYTES_PER_NNZ_SINGLE = 5.0


def estimate_memory(soil: Soil, spec: MeshSpec, precision: str = "double") -> MemoryEstimate:
    """Sizes of the model for ``spec`` without building it (cheap), for a factor in
    ``precision`` ("double" or "single")."""
    check_choice("precision", precision, ("double", "single"))
    x, y, z = grid_coordinates(soil, spec)
    n = np.array([len(x), len(y), len(z)], dtype=np.int64)
    n_nodes = int(n.prod())
    n_el = int((n - 1).prod())
    sym_nodes = int(n[0] * n[2]) + (int(n[1] * n[2]) if spec.symmetric_x else 0)
    n_dofs = 3 * n_nodes - sym_nodes
    nnz = int(9 * np.prod(3 * n - 2))
    csr = 12 * nnz + 4 * n_dofs
    # K, M, C kept during the run, K_eff and its upper triangle while factorising
    matrices = 4 * csr + csr // 2
    assembly = n_el * 576 * (4 + 4 + 8) * 2
    per_entry = FACTOR_BYTES_PER_NNZ if precision == "double" else FACTOR_BYTES_PER_NNZ_SINGLE
    factor = int(FILL_C * n_dofs ** (4.0 / 3.0) * per_entry)
    return MemoryEstimate(n_nodes, n_el, n_dofs, nnz, assembly, matrices, factor)


def require_memory(soil: Soil, spec: MeshSpec, max_memory_bytes: float | None,
                   what: str = "ground model", precision: str = "double") -> MemoryEstimate:
    """:func:`estimate_memory`, refusing (InputError, before any meshing) a model whose
    estimated peak exceeds ``max_memory_bytes`` (None: no limit)."""
    est = estimate_memory(soil, spec, precision)
    if max_memory_bytes is not None and est.total_bytes > max_memory_bytes:
        raise InputError(
            f"{what} of {est.n_dofs} DOF needs an estimated {est.total_bytes / 2**30:.1f} GiB;"
            f" allowed at most {max_memory_bytes / 2**30:.1f} GiB (use a coarser mesh: a "
            "larger h_m or lower f_max_hz, or a smaller domain)")
    return est


def estimate_memory_bytes(soil: Soil, spec: MeshSpec) -> int:
    """Estimated peak memory (bytes) of assembling and factorising the model."""
    return estimate_memory(soil, spec).total_bytes
