"""Graded tensor-product mesh: node lines, interfaces, grading, faces, materials."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from highfi.errors import InputError
from highfi.mesh import (
    PRODUCTION_SPEC,
    TEST_SPEC,
    MeshSpec,
    build_mesh,
    estimate_memory,
    grid_coordinates,
    horizontal_spacing,
)
from highfi.soil import DUCARNE2017, HOMOGENEOUS_LAMB

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mesh():
    return build_mesh(DUCARNE2017, TEST_SPEC)


def test_spacing_rule():
    # c_S,min = 106.1 m/s, N = 8: f = 30 Hz -> h_rule = 0.442 -> 1/3 m; 10 Hz -> 1 m
    assert horizontal_spacing(DUCARNE2017, MeshSpec(f_max_hz=30.0)) == pytest.approx(1 / 3)
    assert horizontal_spacing(DUCARNE2017, MeshSpec(f_max_hz=10.0)) == 1.0
    assert horizontal_spacing(DUCARNE2017, MeshSpec(f_max_hz=50.0)) == pytest.approx(1 / 4)
    for f in (15.0, 30.0, 50.0):
        h = horizontal_spacing(DUCARNE2017, MeshSpec(f_max_hz=f))
        assert h <= DUCARNE2017.min_shear_speed_m_s / (8 * f)
        assert abs(1 / h - round(1 / h)) < 1e-9
    with pytest.raises(InputError, match="h_m"):
        MeshSpec(h_m=0.4)


@pytest.mark.parametrize("spec", [TEST_SPEC, PRODUCTION_SPEC])
def test_grid_properties(spec):
    x, y, z = grid_coordinates(DUCARNE2017, spec)
    h = horizontal_spacing(DUCARNE2017, spec)
    for c in (x, y, z):
        assert np.all(np.diff(c) > 0)
    # receivers at integer metres and the wheel track are nodes
    for d in range(1, int(spec.y_max_m)):
        assert np.min(np.abs(y - d)) < 1e-12
    assert np.min(np.abs(x - 0.0)) < 1e-12
    # uniform spacing over the path and receiver range
    xin = x[(x >= spec.x_range_m[0] - 1e-9) & (x <= spec.x_range_m[1] + 1e-9)]
    np.testing.assert_allclose(np.diff(xin), h, rtol=1e-9)
    np.testing.assert_allclose(np.diff(y[y <= spec.y_max_m + 1e-9]), h, rtol=1e-9)
    # grading ratio towards the absorbing faces, and cap
    for c in (x, y):
        dc = np.diff(c)
        assert np.max(dc[1:] / dc[:-1]) <= spec.grading_ratio * (1 + 1e-9)
        assert np.max(dc[:-1] / dc[1:]) <= spec.grading_ratio * (1 + 1e-9)
        assert dc.max() <= spec.max_size_factor * h * (1 + 1e-9)
    # every layer interface (road and soil) is a z plane
    for d in DUCARNE2017.interface_depths_m + DUCARNE2017.road_interface_depths_m:
        if d < spec.depth_m:
            assert np.min(np.abs(z + d)) < 1e-12
    assert z[-1] == 0.0 and z[0] == -spec.depth_m
    dz = np.diff(z)
    # z_grading_ratio 1.3 inside layers; the road layers (0.15/0.19/0.12/0.13 m) impose 1.6
    assert np.max(np.maximum(dz[1:] / dz[:-1], dz[:-1] / dz[1:])) <= 1.6
    inner = (dz[:-1] > 0.3) & (dz[1:] > 0.3)
    step = np.maximum(dz[1:] / dz[:-1], dz[:-1] / dz[1:])
    assert np.max(step[inner]) <= spec.z_grading_ratio + 1e-9
    # local wavelength rule in depth
    n = spec.points_per_wavelength * spec.f_max_hz
    dz = np.diff(z)
    zc = 0.5 * (z[1:] + z[:-1])
    for hz, zz in zip(dz, zc, strict=True):
        c_s = DUCARNE2017.layers[DUCARNE2017.layer_index_at_depth(-zz)].c_s_m_s
        assert hz <= max(c_s / n, 0.0) * (1 + 1e-9) or hz <= h + 1e-9


def test_materials_and_faces(mesh):
    soil = DUCARNE2017
    ns = len(soil.layers)
    cent = mesh.p[:, mesh.t].mean(axis=1)
    mat = mesh.element_material
    road = mat >= ns
    assert np.all(cent[1, road] < 3.0) and np.all(cent[2, road] > -0.59)
    free = (cent[1] > 3.0) & (cent[2] > -0.46)
    assert np.all(mat[free] == 0)
    assert np.all(mat[(cent[1] < 3.0) & (cent[2] > -0.15)] == ns)  # asphalt
    assert np.all(mat[cent[2] < -8.2] == ns - 1)  # half-space
    # faces: areas sum to the box face areas; nodes lie on the face
    lx, ly, lz = mesh.x[-1] - mesh.x[0], mesh.y[-1] - mesh.y[0], -mesh.z[0]
    want = {"x_min": ly * lz, "x_max": ly * lz, "y_min": lx * lz, "y_max": lx * lz,
            "bottom": lx * ly, "surface": lx * ly}
    for name, f in mesh.faces.items():
        assert f.area.sum() == pytest.approx(want[name], rel=1e-12)
        coord = mesh.p[f.normal_axis, f.nodes]
        assert np.ptp(coord) == 0.0
        # the face nodes belong to the face's element
        for k in range(4):
            assert np.all(np.any(mesh.t[:, f.element] == f.nodes[k], axis=0))
    # element sizes
    es = mesh.element_sizes
    np.testing.assert_allclose(es[0], mesh.p[0, mesh.t[2]] - mesh.p[0, mesh.t[0]])
    np.testing.assert_allclose(es[1], mesh.p[1, mesh.t[1]] - mesh.p[1, mesh.t[0]])
    np.testing.assert_allclose(es[2], mesh.p[2, mesh.t[3]] - mesh.p[2, mesh.t[0]])
    assert np.all(es > 0)


def test_lookups(mesh):
    r = mesh.receiver_nodes([2, 3, 4])
    np.testing.assert_allclose(mesh.p[:, r].T, [[0, 2, 0], [0, 3, 0], [0, 4, 0]], atol=1e-12)
    nodes, x = mesh.wheel_track_line(1.0)
    np.testing.assert_allclose(mesh.p[0, nodes], x)
    assert np.all(mesh.p[1, nodes] == 1.0) and np.all(mesh.p[2, nodes] == 0.0)
    with pytest.raises(InputError, match="not a mesh node"):
        mesh.node_at(0.25, 2.0)
    with pytest.raises(InputError, match="receiver"):
        mesh.receiver_nodes([50.0])


def test_skfem_mesh_is_valid(mesh):
    m = mesh.skfem_mesh()
    from skfem import Basis, ElementHex1

    b = Basis(m, ElementHex1())
    vol = b.dx.sum()
    box = (mesh.x[-1] - mesh.x[0]) * (mesh.y[-1] - mesh.y[0]) * (-mesh.z[0])
    assert vol == pytest.approx(box, rel=1e-12)
    assert np.all(b.dx > 0)  # positive Jacobians: the local order is skfem's


def test_quarter_model_and_estimate():
    spec = MeshSpec(f_max_hz=10.0, h_m=1.0, x_range_m=(0.0, 4.0), y_max_m=4.0, margin_m=2.0,
                    depth_m=4.0, symmetric_x=True)
    m = build_mesh(HOMOGENEOUS_LAMB, spec)
    assert m.x[0] == 0.0 and "x_min" not in m.absorbing_faces
    assert set(m.symmetry_faces) == {"x_min", "y_min"}
    est = estimate_memory(HOMOGENEOUS_LAMB, spec)
    assert est.n_nodes == m.n_nodes and est.n_elements == m.n_elements
    nx, ny, nz = m.shape
    assert est.n_dofs == 3 * m.n_nodes - nx * nz - ny * nz
    prod = estimate_memory(DUCARNE2017, PRODUCTION_SPEC)
    assert 2e5 < prod.n_dofs < 6e5 and prod.total_bytes < 12 * 1024**3


def test_deep_grading_option():
    base = MeshSpec(f_max_hz=30.0, h_m=0.5, x_range_m=(0.0, 4.0), y_max_m=4.0, margin_m=2.0,
                    depth_m=20.0, symmetric_x=True)
    from dataclasses import replace

    z0 = grid_coordinates(HOMOGENEOUS_LAMB, base)[2]
    z1 = grid_coordinates(HOMOGENEOUS_LAMB, replace(base, deep_grading_from_m=6.0))[2]
    assert len(z1) < len(z0)
    assert np.min(np.abs(z1 + 6.0)) < 1e-12
    assert np.diff(z1[z1 >= -6.0]).max() <= 100.0 / (8 * 30.0) + 1e-9  # rule above
    dz = np.diff(z1)
    assert dz.max() == pytest.approx(4 * 0.5)
    with pytest.raises(InputError, match="deep_grading_from_m"):
        MeshSpec(depth_m=10.0, deep_grading_from_m=12.0)


def _graded_sizes(length, start, cap, ratio):
    """The mesh.py rule for a graded stretch, written out afresh: the fewest elements
    start q, start q^2, ... (capped at ``cap``) with q <= ``ratio`` that fill ``length``,
    q then set so that they fill it exactly."""
    from scipy.optimize import brentq

    def sizes(n, q):
        return np.minimum(start * q ** np.arange(1, n + 1), cap)

    n = 1
    while sizes(n, ratio).sum() < length * (1 - 1e-12):
        n += 1
    if sizes(n, ratio).sum() <= length:
        return sizes(n, ratio)
    return sizes(n, brentq(lambda q: sizes(n, q).sum() - length, 1e-6, ratio, xtol=1e-15))


def _quarter_model_dofs(soil, spec):
    """DOFs of a quarter model from its spec (module docstring of highfi.mesh): nodes per
    axis = the uniform stretch (extent / h + 1) plus the graded margin's elements (x, y)
    or the elements of each layer's stretch in depth (z: grown from the size above by
    z_grading_ratio to c_S / (N f_max), capped at max_size_factor h; the first at most
    h; road layers take the smaller c_S of road and soil); 3 DOF per node, less the normal
    DOF on each symmetry plane (u_y on y = 0: nx nz nodes, u_x on x = 0: ny nz)."""
    h = spec.h_m
    cap = spec.max_size_factor * h
    # x, y: closed form of the margin's count: k elements h r^k below the cap (a geometric
    # sum), then cap-sized ones for the rest
    r = spec.grading_ratio
    k = math.floor(math.log(cap / h) / math.log(r))
    geometric = h * r * (r**k - 1) / (r - 1)
    n_margin = k + math.ceil((spec.margin_m - geometric) / cap - 1e-9)
    assert n_margin == _graded_sizes(spec.margin_m, h, cap, r).size
    x0, x1 = spec.x_range_m
    nx = round((x1 - x0) / h) + 1 + n_margin
    ny = round(spec.y_max_m / h) + 1 + n_margin
    # z: one stretch per layer between interfaces, from the surface down
    planes = sorted({0.0, spec.depth_m, *(
        d for d in soil.interface_depths_m + soil.road_interface_depths_m
        if 0 < d < spec.depth_m)})
    road = soil.road_interface_depths_m
    n_elements_z, prev = 0, None
    for top, bot in zip(planes[:-1], planes[1:], strict=True):
        mid = 0.5 * (top + bot)
        c_s = soil.layers[int(np.searchsorted(soil.interface_depths_m, mid))].c_s_m_s
        if road and mid < road[-1]:
            c_s = min(c_s, soil.road_layers[int(np.searchsorted(road, mid))].c_s_m_s)
        target = min(c_s / (spec.points_per_wavelength * spec.f_max_hz), cap)
        if prev is None:
            target = min(target, h)
            prev = target / spec.z_grading_ratio
        seg = _graded_sizes(bot - top, prev, target, spec.z_grading_ratio)
        n_elements_z += seg.size
        prev = seg[-1]
    nz = n_elements_z + 1
    return 3 * nx * ny * nz - nx * nz - ny * nz


def test_memory_estimate_against_measured_peaks():
    """The estimate of the Green's-function quarter models against peak RSS measured on
    this machine (docs/ground.md sections 6-7, README): ducarne2017, 235,857 DOF, 3.56 GB
    with a double and 2.48 GB with a single-precision PARDISO factor; example-site,
    487,890 DOF, 5.6 GB (single, the whole `surrogate retrain`). Within 10 %, and a single-
    precision factor estimated at 5/9 of a double one."""
    from highfi.green import production_green
    from highfi.soil import load_soil

    site = load_soil(REPO / "data" / "soils" / "example_site.toml")
    for soil, precision, measured_gb in ((DUCARNE2017, "double", 3.56),
                                         (DUCARNE2017, "single", 2.48),
                                         (site, "single", 5.6)):
        est = estimate_memory(soil, production_green(soil).quarter_mesh, precision)
        assert est.total_bytes / 1e9 == pytest.approx(measured_gb, rel=0.10), (soil.id, precision)
    q = production_green(DUCARNE2017).quarter_mesh
    d, s = estimate_memory(DUCARNE2017, q), estimate_memory(DUCARNE2017, q, "single")
    assert d.n_dofs == _quarter_model_dofs(DUCARNE2017, q) == 235857  # the docs' figure
    qs = production_green(site).quarter_mesh
    assert estimate_memory(site, qs).n_dofs == _quarter_model_dofs(site, qs) == 487890
    from highfi.ground import _dof_map

    assert int(np.count_nonzero(_dof_map(build_mesh(DUCARNE2017, q)) >= 0)) == d.n_dofs
    assert s.factor_bytes == pytest.approx(5 / 9 * d.factor_bytes, rel=1e-6)
    with pytest.raises(InputError, match="precision = 'half'"):
        estimate_memory(DUCARNE2017, q, "half")
