"""Ground FE model: assembly against scikit-fem, invariants, locking, absorbing boundaries,
Newmark, moving loads and a coarse Lamb's problem (small meshes, seconds each)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from highfi.errors import InputError
from highfi.ground import (
    GroundModel,
    NodalLoads,
    ReceiverResponse,
    _line_weights,
    assemble_dashpots,
    assemble_matrices,
    available_solvers,
    bloch_phase_speed_error,
    box_element_matrices,
    direct_moving_load,
    direct_moving_load_from,
    impulse_response,
    impulse_responses,
    model_from_mesh,
    newmark_period_ratio,
    newmark_steps,
    newmark_system,
    point_load_response,
    record_nodes,
)
from highfi.mesh import TEST_SPEC, MeshSpec, build_mesh, mesh_from_coordinates
from highfi.soil import DUCARNE2017, Layer, Soil


def homogeneous(nu=0.25, c_s=100.0, rho=2000.0, beta=0.0):
    mu = rho * c_s**2
    return Soil("hom", "homogeneous", (Layer("hs", math.inf, 2 * mu * (1 + nu), nu, rho, beta),))


@pytest.fixture(scope="module")
def mesh():
    return build_mesh(DUCARNE2017, TEST_SPEC)


# ------------------------------------------------------------------ assembly


def _skfem_matrices(mesh, volumetric):
    from skfem import Basis, BilinearForm, ElementHex1, ElementVector
    from skfem.helpers import ddot, div, dot, sym_grad

    m = mesh.skfem_mesh()
    e = ElementVector(ElementHex1())
    b = Basis(m, e)
    mats = mesh.materials

    def field(name, basis):
        vals = np.array([getattr(x, name) for x in mats])[mesh.element_material]
        return vals[:, None] * np.ones(basis.X.shape[1])[None, :]

    @BilinearForm
    def lam_form(u, v, w):
        return w.lam * div(u) * div(v)

    @BilinearForm
    def mu_form(u, v, w):
        return 2.0 * w.mu * ddot(sym_grad(u), sym_grad(v))

    @BilinearForm
    def mass_form(u, v, w):
        return w.rho * dot(u, v)

    if volumetric == "selective":
        b1 = Basis(m, e, quadrature=(np.full((3, 1), 0.5), np.array([1.0])))
    else:
        b1 = b
    K = lam_form.assemble(b1, lam=field("lame_lambda_pa", b1)) + mu_form.assemble(
        b, mu=field("shear_modulus_pa", b))
    M = mass_form.assemble(b, rho=field("density_kg_m3", b))
    # skfem's vector DOF numbering is 3 node + component, as ours
    assert np.array_equal(b.nodal_dofs, 3 * np.arange(m.nvertices) + np.arange(3)[:, None])
    return K, M


@pytest.mark.parametrize("volumetric", ["full", "selective"])
def test_fast_assembly_equals_skfem(mesh, volumetric):
    K, M, C = assemble_matrices(mesh, volumetric=volumetric, mass="consistent")
    Ks, Ms = _skfem_matrices(mesh, volumetric)
    assert abs(K - Ks).max() <= 1e-12 * abs(Ks).max()
    assert abs(M - Ms).max() <= 1e-12 * abs(Ms).max()
    # C = sum_l beta_l K_l
    beta = np.array([m.damping_beta_s for m in mesh.materials])
    assert C.nnz > 0 and abs(C).max() <= beta.max() * abs(K).max() * (1 + 1e-12)
    # the COO reference path gives the same matrices
    K2, M2, C2 = assemble_matrices(mesh, volumetric=volumetric, mass="consistent",
                                   method="coo")
    assert abs(K - K2).max() <= 1e-13 * abs(K).max()
    assert abs(C - C2).max() <= 1e-13 * abs(C).max()
    assert K.has_canonical_format


def test_damping_matrix_per_layer():
    """C = sum_l beta_l K_l with K_l the stiffness of layer l's elements alone."""
    from dataclasses import replace

    la = Layer("a", 1.0, 50e6, 0.3, 1900.0, 1e-3)
    lb = Layer("b", math.inf, 200e6, 0.49, 2000.0, 4e-4)
    xyz = ([0, 1, 2], [0, 1], [-2, -1.5, -1, -0.5, 0])

    def mats(a, b):
        return assemble_matrices(mesh_from_coordinates(Soil("s", "s", (a, b)), *xyz))

    K, _, C = mats(la, lb)
    _, _, Ka = mats(replace(la, damping_beta_s=1.0), replace(lb, damping_beta_s=0.0))
    _, _, Kb = mats(replace(la, damping_beta_s=0.0), replace(lb, damping_beta_s=1.0))
    assert abs(K - Ka - Kb).max() <= 1e-12 * abs(K).max()
    assert abs(C - 1e-3 * Ka - 4e-4 * Kb).max() <= 1e-12 * abs(C).max()
    assert abs(Ka).max() > 0 and abs(Kb).max() > 0


def test_rigid_body_modes_have_zero_stiffness(mesh):
    for vol in ("full", "selective"):
        K, _, _ = assemble_matrices(mesh, volumetric=vol)
        p = mesh.p
        modes = []
        for i in range(3):
            u = np.zeros((mesh.n_nodes, 3))
            u[:, i] = 1.0
            modes.append(u)
        for axis in range(3):  # rotations w x r
            w = np.zeros(3)
            w[axis] = 1.0
            modes.append(np.cross(w, p.T))
        for u in modes:
            u = u.ravel()
            r = K @ u
            assert np.linalg.norm(r) <= 1e-10 * abs(K).max() * np.linalg.norm(u)
        # and a non-rigid field (uniform strain) is resisted
        u = np.zeros((mesh.n_nodes, 3))
        u[:, 2] = p[2]
        assert np.linalg.norm(K @ u.ravel()) > 1e-3 * abs(K).max()


def test_absorbing_margin_adds_damping_only_in_the_margins(mesh):
    """MeshSpec.absorbing_beta_s: damped copies of the materials in the graded margins
    (beta rising as s^2 to the faces), K and M untouched, C changed only on DOFs of
    margin elements, and the extra damping is a stiffness-proportional form: no action on
    rigid translations, non-negative energy."""
    from dataclasses import replace

    from highfi.mesh import absorbing_position

    spec = replace(TEST_SPEC, absorbing_beta_s=0.01, absorbing_levels=4)
    damped = build_mesh(DUCARNE2017, spec)
    n0 = len(mesh.materials)
    assert len(damped.materials) == 5 * n0
    assert [m.damping_beta_s - b.damping_beta_s for m, b in
            zip(damped.materials[-n0:], mesh.materials, strict=True)] == pytest.approx([0.01] * n0)
    level = damped.element_material // n0
    assert np.array_equal(damped.element_material % n0, mesh.element_material)
    xc = mesh.p[0, mesh.t].mean(axis=0)
    yc = mesh.p[1, mesh.t].mean(axis=0)
    dc = -mesh.p[2, mesh.t].mean(axis=0)
    s = absorbing_position(spec, mesh.h_m, xc, yc, dc)
    inside = s == 0.0
    assert inside.any() and np.all(level[inside] == 0) and level.max() >= 1
    assert np.array_equal(level, np.rint(4 * s**2))
    assert absorbing_position(spec, mesh.h_m, [mesh.x[-1]], [0.0], [0.0])[0] == 1.0
    a, b = model_from_mesh(mesh), model_from_mesh(damped)
    assert abs(a.K - b.K).max() == 0 and abs(a.M - b.M).max() == 0
    dC = (b.C - a.C).tocsr()
    margin_nodes = np.unique(mesh.t[:, level > 0])
    margin_dofs = np.unique(np.concatenate([a.dofs(margin_nodes, c) for c in range(3)]))
    touched = np.flatnonzero(np.diff(dC.indptr) > 0)
    assert touched.size and np.all(np.isin(touched, margin_dofs))
    zdofs = a.dofs(np.arange(mesh.n_nodes), 2)
    u = np.zeros(a.n_dofs)
    u[zdofs[zdofs >= 0]] = 1.0  # a rigid vertical translation
    assert np.abs(dC @ u).max() < 1e-9 * abs(dC).max()
    w = np.random.default_rng(5).standard_normal(a.n_dofs)
    assert w @ (dC @ w) > 0


@pytest.mark.parametrize("mass", ["consistent", "lumped", "mixed"])
def test_total_mass(mesh, mass):
    _, M, _ = assemble_matrices(mesh, mass=mass)
    rho = np.array([m.density_kg_m3 for m in mesh.materials])[mesh.element_material]
    total = float(np.sum(rho * mesh.element_sizes.prod(axis=0)))
    ones = np.zeros((mesh.n_nodes, 3))
    ones[:, 0] = 1.0
    assert ones.ravel() @ (M @ ones.ravel()) == pytest.approx(total, rel=1e-12)
    if mass == "lumped":
        assert abs(M - sp.diags(M.diagonal())).max() == 0.0
    # positive definite: a dense Cholesky factor exists (3,465 dofs; eigsh(which="SA")
    # iterated from a random start and once did not converge within ARPACK's limit)
    factor = scipy.linalg.cholesky(M.toarray(), lower=True)
    assert np.all(np.diag(factor) > 0)


def test_element_matrices_symmetric_psd():
    for vol in ("full", "selective"):
        Kl, Km, Mu = box_element_matrices([0.5, 0.7, 0.3], vol)
        for A in (Kl, Km, Mu):
            assert np.allclose(A, A.T, atol=1e-14 * abs(A).max())
        ev = np.linalg.eigvalsh(Km)
        assert np.sum(ev < 1e-10 * ev.max()) == 6  # six rigid-body modes only
        assert np.linalg.eigvalsh(Kl).min() > -1e-12 * abs(Kl).max()


# ------------------------------------------------------------------ dashpots


def test_dashpot_coefficients_and_skfem(mesh):
    D = assemble_dashpots(mesh, ["bottom", "x_max", "y_max"])
    f = mesh.faces["bottom"]
    mat_ids = np.unique(mesh.element_material[f.element])
    assert mat_ids.size == 1  # the bottom (4 m) lies in soil layer 4
    soil_half = mesh.materials[int(mat_ids[0])]
    rho = soil_half.density_kg_m3
    area = f.area.sum()
    nodes = np.unique(f.nodes)
    for comp, c in ((2, soil_half.c_p_m_s), (0, soil_half.c_s_m_s), (1, soil_half.c_s_m_s)):
        e = np.zeros(3 * mesh.n_nodes)
        e[3 * nodes + comp] = 1.0
        # the dashpot force of a uniform unit velocity is rho c A (bottom face alone: the
        # side faces also touch the bottom edge nodes)
        Db = assemble_dashpots(mesh, ["bottom"])
        assert e @ (Db @ e) == pytest.approx(rho * c * area, rel=1e-12)
    # against scikit-fem FacetBasis for the x_max face (several materials over depth)
    from skfem import BilinearForm, ElementHex1, ElementVector, FacetBasis
    from skfem.helpers import dot

    m = mesh.skfem_mesh()
    x1 = mesh.x[-1]
    fb = FacetBasis(m, ElementVector(ElementHex1()),
                    facets=m.facets_satisfying(lambda x: np.isclose(x[0], x1)))
    mats = mesh.materials
    emat = mesh.element_material[fb.tind]
    rcp = np.array([q.density_kg_m3 * q.c_p_m_s for q in mats])[emat][:, None]
    rcs = np.array([q.density_kg_m3 * q.c_s_m_s for q in mats])[emat][:, None]
    nqp = fb.X.shape[-1]

    @BilinearForm
    def lysmer(u, v, w):
        un, vn = dot(u, w.n), dot(v, w.n)
        return w.cp * un * vn + w.cs * (dot(u, v) - un * vn)

    Ds = lysmer.assemble(fb, cp=rcp * np.ones(nqp), cs=rcs * np.ones(nqp))
    Dx = assemble_dashpots(mesh, ["x_max"])
    assert abs(Dx - Ds).max() <= 1e-12 * abs(Ds).max()
    assert abs(D - D.T).max() == 0.0


# ------------------------------------------------------------------ locking


def _sine_load_surface_deflection(nu, volumetric, h=0.5, wavelength=8.0):
    """Plane-strain half-space under p0 cos(kx): FE/exact surface deflection - 1."""
    E, p0 = 100e6, 1e3
    soil = Soil("t", "t", (Layer("hs", math.inf, E, nu, 2000.0, 0.0),))
    L = wavelength / 2
    x = np.linspace(0, L, int(round(L / h)) + 1)
    z = np.linspace(-2 * wavelength, 0, int(round(2 * wavelength / h)) + 1)
    m = mesh_from_coordinates(soil, x, [0.0, h], z)
    p, n = m.p, m.n_nodes
    keep = np.ones(3 * n, bool)
    keep[3 * np.flatnonzero(np.isclose(p[0], 0) | np.isclose(p[0], L))] = False  # symmetry
    keep[3 * np.arange(n) + 1] = False  # plane strain
    bot = np.flatnonzero(np.isclose(p[2], z[0]))
    keep[3 * bot] = keep[3 * bot + 2] = False
    dof_map = np.full(3 * n, -1)
    dof_map[keep] = np.arange(keep.sum())
    K, _, _ = assemble_matrices(m, volumetric=volumetric, dof_map=dof_map)
    k = 2 * np.pi / wavelength
    # consistent nodal loads of the pressure p0 cos(kx) (2-point Gauss in x per face)
    F = np.zeros(3 * n)
    f = m.faces["surface"]
    gp = np.array([-1.0, 1.0]) / math.sqrt(3.0)
    for q in range(f.nodes.shape[1]):
        xn = p[0, f.nodes[:, q]]
        x0, x1 = xn.min(), xn.max()
        for g in gp:
            xg = 0.5 * (x0 + x1) + 0.5 * (x1 - x0) * g
            w = 0.5 * (x1 - x0) * h * 0.5  # Gauss weight times the y-integral of N_y
            for kk in range(4):
                node = f.nodes[kk, q]
                nx_ = (xg - x0) / (x1 - x0) if np.isclose(p[0, node], x1) else (x1 - xg) / (
                    x1 - x0)
                F[3 * node + 2] -= p0 * math.cos(k * xg) * w * nx_
    u = np.zeros(3 * n)
    u[keep] = sla.spsolve(K.tocsc(), F[keep])
    w_fe = u[3 * m.node_at(0.0, 0.0, 0.0) + 2]
    w_exact = -2 * (1 - nu**2) * p0 / (E * k)  # Johnson, Contact Mechanics, eq. 2.34
    return w_fe / w_exact - 1.0


def test_no_volumetric_locking_static_closed_form():
    """nu = 0.49 (and 0.499): selective integration matches the closed form; full locks."""
    for nu in (1 / 3, 0.49, 0.499):
        assert abs(_sine_load_surface_deflection(nu, "selective")) < 0.01
    assert abs(_sine_load_surface_deflection(1 / 3, "full")) < 0.02
    e49 = _sine_load_surface_deflection(0.49, "full")
    e499 = _sine_load_surface_deflection(0.499, "full")
    assert e49 < -0.05 and e499 < -0.3  # too stiff: locking


def test_no_volumetric_locking_shear_wave_dispersion():
    """Bloch analysis against the exact c_S: at nu = 0.49 full integration gives shear
    waves 18 % too fast at 10 elements per wavelength; selective integration does not."""
    lo, hi = bloch_phase_speed_error(10, poisson_ratio=0.49, volumetric="full")
    assert hi > 0.15
    lo, hi = bloch_phase_speed_error(10, poisson_ratio=0.49, volumetric="selective")
    assert -0.012 < lo and hi < 0.002
    lo8, hi8 = bloch_phase_speed_error(8, poisson_ratio=0.49)
    assert -0.016 < lo8 and hi8 < 0.0  # the element-size rule N = 8 (docs/ground.md)
    # consistent mass is fast, lumped slow, mixed in between
    c = bloch_phase_speed_error(8, mass="consistent")
    lm = bloch_phase_speed_error(8, mass="lumped")
    assert c[0] > 0 and lm[1] < 0


# ------------------------------------------------------------------ Newmark


def _sdof_model(k=4.0 * math.pi**2, m=1.0, c=0.0):
    K = sp.csr_matrix(np.array([[k]]))
    M = sp.csr_matrix(np.array([[m]]))
    C = sp.csr_matrix(np.array([[c]]))
    return GroundModel(None, K, M, C, np.array([0]), np.array([0]), "consistent", "full")


def test_newmark_sdof_energy_and_period_elongation():
    model = _sdof_model()  # omega = 2 pi, T = 1 s
    omega = 2 * math.pi
    for dt in (0.05, 0.1):
        system = newmark_system(model, dt, "superlu")
        n = int(round(40 / dt))
        loads = NodalLoads(np.array([0]), np.array([[1.0]]))
        u = np.zeros(n)
        v = np.zeros(n)
        for i, uu, vv, _ in newmark_steps(system, loads, n, np.array([0])):
            u[i], v[i] = uu[0], vv[0]
        energy = 0.5 * v[1:] ** 2 + 0.5 * omega**2 * u[1:] ** 2
        assert np.ptp(energy) <= 1e-12 * energy.mean()  # exact conservation
        # period from upward zero crossings (linear interpolation)
        s = np.flatnonzero((u[:-1] < 0) & (u[1:] >= 0))
        tc = (s + (-u[s]) / (u[s + 1] - u[s])) * dt
        t_num = np.mean(np.diff(tc))
        assert t_num == pytest.approx(newmark_period_ratio(omega * dt), rel=2e-4)
        assert t_num > 1.0 + (omega * dt) ** 2 / 12 * 0.9  # elongation ~ (w dt)^2 / 12


def test_newmark_fe_energy_conservation(mesh):
    """Undamped, non-absorbing FE model: total energy constant after the load stops."""
    soil = homogeneous(nu=0.3)
    m = build_mesh(soil, TEST_SPEC)
    model = model_from_mesh(m, absorbing=False)
    system = newmark_system(model, 0.005)
    node = m.node_at(0.0, 1.0, 0.0)
    dof = model.dofs([node], 2)
    loads = NodalLoads(dof, -1e3 * np.ones((5, 1)))
    energies = []
    for i, u, v, _ in newmark_steps(system, loads, 60):
        if i >= 5:
            energies.append(0.5 * v @ (model.M @ v) + 0.5 * u @ (model.K @ u))
    energies = np.asarray(energies)
    assert np.ptp(energies) <= 1e-9 * energies.mean()


def test_shift_invariance_and_superposition(mesh):
    """Response to loads F_k on a node = sum_k F_k G[n - k] (the Green's function basis)."""
    model = model_from_mesh(mesh)
    system = newmark_system(model, 0.01)
    node = mesh.node_at(0.0, 1.0, 0.0)
    rec = mesh.receiver_nodes([2, 3])
    n = 40
    G = impulse_response(system, node, n, rec)
    rng = np.random.default_rng(1)
    F = rng.standard_normal(n)
    dof = model.dofs([node], 2)
    U, V, A = record_nodes(system, NodalLoads(dof, F[:, None]), n, rec)
    conv = np.zeros_like(U)
    for k in range(n):
        conv[..., k:] += F[k] * G[0][..., : n - k]
    assert np.max(np.abs(U - conv)) <= 1e-9 * np.max(np.abs(U))


# ------------------------------------------------------------------ absorbing boundary


def _column(comp, soil, n_el=80, h=0.25, absorbing=True, dt=0.002, n_steps=300):
    """1D column (1 x 1 element section, lateral rollers), surface traction pulse."""
    z = np.linspace(-n_el * h, 0.0, n_el + 1)
    m = mesh_from_coordinates(soil, [0.0, h], [0.0, h], z)
    keep = np.zeros(3 * m.n_nodes, bool)
    keep[comp::3] = True  # only the component of the wave: a 1D plane wave
    dof_map = np.full(keep.size, -1)
    dof_map[keep] = np.arange(keep.sum())
    K, M, C = assemble_matrices(m, dof_map=dof_map)
    if absorbing:
        C = C + assemble_dashpots(m, ["bottom"], dof_map=dof_map)
    model = GroundModel(m, K, M, C.tocsr(), dof_map, np.flatnonzero(keep), "mixed", "selective")
    system = newmark_system(model, dt)
    top = np.unique(m.faces["surface"].nodes)
    # Hann pulse of duration 0.05 s (content < ~60 Hz: >= 6 elements per wavelength)
    tt = np.arange(n_steps) * dt
    T = 0.05
    p = np.where(tt < T, np.sin(np.pi * tt / T) ** 2, 0.0) * 1e3
    loads = NodalLoads(model.dofs(top, comp), np.outer(p, np.full(len(top), h * h / 4)))
    U, V, _ = record_nodes(system, loads, n_steps, top[:1])
    return tt, V[comp, 0], p


@pytest.mark.parametrize(("comp", "wave"), [(2, "P"), (0, "S")])
def test_lysmer_absorbs_normally_incident_wave(comp, wave):
    soil = homogeneous(nu=1 / 3, c_s=100.0)  # c_P = 200 m/s
    lay = soil.layers[0]
    c = lay.c_p_m_s if wave == "P" else lay.c_s_m_s
    depth = 80 * 0.25
    tt, v, p = _column(comp, soil, n_steps=int((2.2 * depth / c + 0.1) / 0.002))
    # while loading, the surface moves with v = p / (rho c) (impedance of the half-space)
    peak = np.max(np.abs(v[tt < 0.06]))
    assert peak == pytest.approx(1e3 / (lay.density_kg_m3 * c), rel=0.03)
    # echo window around the return time 2 L / c
    t_back = 2 * depth / c
    win = (tt > t_back - 0.02) & (tt < t_back + 0.1)
    refl = np.max(np.abs(v[win])) / peak
    assert refl < 0.03, refl
    _, v_free, _ = _column(comp, soil, absorbing=False, n_steps=int((2.2 * depth / c + 0.1)
                                                                     / 0.002))
    refl_free = np.max(np.abs(v_free[win])) / peak
    assert refl_free > 0.5  # without dashpots the wave comes back (the test is sensitive)


# ------------------------------------------------------------------ moving loads


def test_line_weights():
    xn = np.array([0.0, 1.0, 2.0, 4.0])
    idx, w = _line_weights(xn, 1.25, 0.0)
    assert list(idx) == [1, 2] and np.allclose(w, [0.75, 0.25])
    idx, w = _line_weights(xn, 1.0, 0.0)
    assert w.sum() == pytest.approx(1.0) and w[list(idx).index(1)] == pytest.approx(1.0)
    # a patch: weights sum to one and the first moment is the load position
    idx, w = _line_weights(xn, 1.6, 0.6)
    assert w.sum() == pytest.approx(1.0)
    assert (w * xn[idx]).sum() == pytest.approx(1.6)
    idx, w = _line_weights(xn, 5.0, 0.0)
    assert w.size == 0


def _rigid_modes(model):
    """The kept-DOF rigid motions the half model's symmetry plane y = 0 (u_y = 0) allows:
    x and z translations and the rotation about y (u_x = z, u_z = -x): (n_dofs, 3)."""
    x, _, z = model.mesh.p
    one, zero = np.ones_like(x), np.zeros_like(x)
    modes = [(one, zero, zero), (zero, zero, one), (z, zero, -x)]
    return np.stack([np.stack(u, axis=1).ravel()[model.free_dofs] for u in modes], axis=1)


def test_direct_moving_load_held_load_approaches_the_static_solution():
    """Two axle loads ramped in and then held still: the late response must be the static
    solution of the same K and load vector, reached at the decay rate of the slowest mode.

    What "static" means here: the model has no Dirichlet boundary (Lysmer dashpots on the
    x, y_max and bottom faces, u_y = 0 on the symmetry plane only), so K is singular, with
    the three rigid motions R of :func:`_rigid_modes` as null space, and R^T F != 0: K u =
    F has no solution. The long-time limit of M a + C v + K u = F under a constant F is a
    deformation u_s plus a rigid drift at constant velocity R w resisted by the dashpots
    (C R = C_dashpots R, the material damping beta K does not act on R):

        R^T C R w = R^T F,    K u_s = F - C R w,    R^T u_s = 0 (a normalisation),

    solved here with spsolve on the bordered matrix [[K, R], [R^T, 0]]. F is built by
    hand (-F_axle / 2 on the z DOF of the wheel-track node under each axle, nodes at
    integer x), not by highfi.ground's load spreading. At receivers on the surface line
    x = 1 m the rigid part is a translation common to all receivers (x and z; none in
    y): the displacement must equal u_s up to such a translation, the velocity R w.

    Bounds: the slowest non-rigid mode of (M s^2 + C s + K) phi = 0 (sparse eigs of the
    first-order form, independent of the time stepping) is overdamped, s = -3.53 /s on
    this mesh (the next -6.9 /s). The 0.3 s ramp leaves a transient of at most 10 % (4 %
    measured) of the static deformation and 20 % (19 %) of the drift velocity at 0.5 s;
    2.49 s later e^(-3.53 x 2.49) = 1.5e-4 of it remains: 1.5e-5 and 3e-5 (measured
    5.8e-6 and 1.6e-5), asserted 3e-5 and 1e-4. That the misfit is this decaying mode
    and not a plateau (a wrong limit) is checked by its decay from 1.5 s to 2.5 s against
    that eigenvalue's factor per Newmark step, (1 + s dt/2) / (1 - s dt/2), within 3 %
    (measured 0.3 %; the -6.9 /s mode is down by e^-5 at 1.5 s)."""
    soil = homogeneous(nu=0.3, beta=2e-3)
    m = build_mesh(soil, TEST_SPEC)
    model = model_from_mesh(m)
    K, M, C, n = model.K, model.M, model.C, model.n_dofs
    R = _rigid_modes(model)
    assert np.abs(K @ R).max() < 1e-12 * abs(K).max()
    axles = ((1.0, 2e4), (-1.0, 3e4))  # (x m, N, both wheels)
    F = np.zeros(n)
    for xa, fa in axles:
        F[model.dofs([m.node_at(xa, 1.0, 0.0)], 2)] -= 0.5 * fa
    assert abs((R.T @ F)[1]) == pytest.approx(0.5 * 5e4)  # no static equilibrium
    w = np.linalg.solve(R.T @ (C @ R), R.T @ F)
    bordered = sp.bmat([[K, sp.csr_matrix(R)], [sp.csr_matrix(R.T), None]], format="csc")
    u_s = sla.spsolve(bordered, np.r_[F - C @ (R @ w), np.zeros(3)])[:n]
    assert np.abs(K @ u_s - F + C @ (R @ w)).max() < 1e-9 * np.abs(F).max()
    # slowest decaying mode: first-order form A z = s B z, z = (u, v)
    eye = sp.identity(n, format="csr")
    A = sp.bmat([[None, eye], [-K, -C]], format="csc")
    B = sp.bmat([[eye, None], [None, M]], format="csc")
    s = sla.eigs(A, k=8, M=B, sigma=-0.5, v0=np.ones(2 * n), return_eigenvectors=False)
    decaying = s[s.real < -1e-6]
    s_slow = decaying[np.argmax(decaying.real)]
    assert abs(s_slow.imag) < 1e-6 and 1.0 < -s_slow.real < 10.0, s  # measured -3.534
    assert np.sum(np.abs(s) < 1e-6) == 3  # the three rigid positions

    dt, nt = 0.01, 300
    t = np.arange(nt) * dt
    x_m = np.array([np.full(nt, xa) for xa, _ in axles])
    f_n = np.array([np.full(nt, fa) for _, fa in axles])
    rec_y, rec_x = [1, 2, 3, 4], 1.0
    res = direct_moving_load(newmark_system(model, dt, "superlu"), t, x_m, f_n, 1.0,
                             receivers_y_m=rec_y, receiver_x_m=rec_x, ramp_s=0.3)
    rec = m.receiver_nodes(rec_y, rec_x)
    rec_dofs = np.stack([model.dofs(rec, c) for c in range(3)])  # (3, n_rec)

    def at_receivers(vec):
        return np.where(rec_dofs >= 0, vec[np.maximum(rec_dofs, 0)], 0.0)

    us_r, drift_r = at_receivers(u_s), at_receivers(R @ w)
    assert np.ptp(drift_r, axis=1) == pytest.approx([0, 0, 0], abs=1e-15)
    assert np.ptp(us_r[2]) > 0.5 * np.abs(us_r).max()  # a deformation, not a translation

    def misfit(k):
        d = res.displacement_m[..., k] - us_r
        d[[0, 2]] -= d[[0, 2]].mean(axis=1, keepdims=True)  # rigid translation removed
        return np.abs(d).max() / np.abs(us_r).max()

    def velocity_misfit(k):
        return np.abs(res.velocity_m_s[..., k] - drift_r).max() / np.abs(drift_r).max()

    assert misfit(nt - 1) < 3e-5, misfit(nt - 1)
    assert velocity_misfit(nt - 1) < 1e-4, velocity_misfit(nt - 1)
    sd = s_slow.real * dt
    per_step = (1 + sd / 2) / (1 - sd / 2)
    k1, k2 = 150, 250
    for f in (misfit, velocity_misfit):
        assert f(k2) / f(k1) == pytest.approx(per_step ** (k2 - k1), rel=0.03)


def test_direct_moving_load_outputs_and_options():
    """A slow moving pair of loads: output shapes, the AxleLoads entry point, the
    ramp-in and the refused inputs (the physics of the static limit: the test above)."""
    soil = homogeneous(nu=0.3, beta=2e-3)
    m = build_mesh(soil, TEST_SPEC)
    model = model_from_mesh(m)
    nt = 80
    t = np.arange(nt) * 0.01
    x = np.vstack([np.linspace(-1.0, 1.0, nt), np.linspace(-2.0, 0.0, nt)])
    F = np.vstack([np.full(nt, 2e4), np.full(nt, 3e4)])
    res = direct_moving_load(model, t, x, F, 1.0, receivers_y_m=[2, 3, 4])
    assert isinstance(res, ReceiverResponse)
    assert res.displacement_m.shape == (3, 3, nt) == res.velocity_m_s.shape
    assert np.all(np.isfinite(res.acceleration_m_s2))
    # downward loads push the surface down near the road
    assert res.displacement_m[2, 0, -1] < 0
    # the recorded u and v are the same samples of the Newmark state (its trapezoidal
    # rule holds by construction: this checks the recording, not the physics)
    u, v = res.displacement_m, res.velocity_m_s
    assert np.allclose(np.diff(u, axis=-1), 0.5 * 0.01 * (v[..., 1:] + v[..., :-1]),
                       atol=1e-12 * np.abs(u).max())

    class Loads:  # duck-typed highfi.vehicle.AxleLoads
        t_s, x_m, force_n, wheel_track_y_m = t, x, F, 1.0

    res2 = direct_moving_load_from(model, Loads(), receivers_y_m=[2, 3, 4])
    assert np.array_equal(res2.velocity_m_s, res.velocity_m_s)
    # ramp: zero force at t = 0, full force after ramp_s; the sudden-load transient shrinks
    from highfi.ground import ramp_in

    Fr = ramp_in(t, F, 0.3)
    assert np.all(Fr[:, 0] == 0) and np.array_equal(Fr[:, t >= 0.3], F[:, t >= 0.3])
    res3 = direct_moving_load(model, t, x, F, 1.0, receivers_y_m=[2, 3, 4], ramp_s=0.3)
    early = t < 0.1
    assert (np.abs(res3.velocity_m_s[2, 0, early]).max()
            < 0.2 * np.abs(res.velocity_m_s[2, 0, early]).max())
    with pytest.raises(InputError, match="uniform"):
        direct_moving_load(model, np.r_[t[:-1], t[-1] + 0.5], x, F)
    with pytest.raises(InputError, match=">= 0"):
        direct_moving_load(model, t, x, -F)


def test_moving_load_equals_green_superposition(mesh):
    """Direct moving-load run = superposition of nodal impulse responses (DESIGN 3.6)."""
    model = model_from_mesh(mesh)
    system = newmark_system(model, 0.01)
    nt = 24
    t = np.arange(nt) * 0.01
    x = np.linspace(-0.9, 0.8, nt)[None, :]
    F = (1e4 * (1 + 0.3 * np.sin(2 * np.pi * 3 * t)))[None, :]
    rec_y = [2, 3]
    res = direct_moving_load(system, t, x, F, 1.0, receivers_y_m=rec_y)
    nodes, xn = mesh.wheel_track_line(1.0)
    rec = mesh.receiver_nodes(rec_y)
    total = np.zeros_like(res.velocity_m_s)
    used = set()
    for n in range(nt):
        idx, w = _line_weights(xn, x[0, n], 0.0)
        used.update(idx.tolist())
    green = {i: impulse_response(system, int(nodes[i]), nt, rec)[1] for i in used}
    for n in range(nt):
        idx, w = _line_weights(xn, x[0, n], 0.0)
        for i, wi in zip(idx, w, strict=True):
            total[..., n:] += -0.5 * F[0, n] * wi * green[i][..., : nt - n]
    assert np.max(np.abs(total - res.velocity_m_s)) <= 1e-9 * np.max(np.abs(total))


def test_solvers_agree(mesh):
    model = model_from_mesh(mesh)
    b = np.random.default_rng(2).standard_normal(model.n_dofs)
    sols = {}
    for s in available_solvers():
        sols[s] = newmark_system(model, 0.005, s).factor.solve(b)
    ref = sols["superlu"]
    for s, x in sols.items():
        assert np.linalg.norm(x - ref) <= 1e-9 * np.linalg.norm(ref), s


def test_solvers_agree_on_many_right_hand_sides(mesh):
    """A block of right-hand sides solves to the same columns as one at a time."""
    model = model_from_mesh(mesh)
    b = np.random.default_rng(3).standard_normal((model.n_dofs, 4))
    for s in available_solvers():
        fac = newmark_system(model, 0.005, s).factor
        x = fac.solve(b)
        assert x.shape == b.shape, s
        for j in range(4):
            assert np.allclose(x[:, j], fac.solve(np.ascontiguousarray(b[:, j])),
                               rtol=1e-12, atol=1e-20), (s, j)


def test_single_precision_pardiso_solves_to_float32_accuracy(mesh):
    """precision="single" (PARDISO iparm[27] = 1): float64 in and out, the residual of the
    well-conditioned Newmark matrix at float32 level (a few 1e-7 relative; asserted 1e-5),
    for one and for several right-hand sides; the double-only solvers refuse it."""
    pytest.importorskip("pypardiso")
    model = model_from_mesh(mesh)
    dt = 0.005
    keff = model.K + (2 / dt) * model.C + (4 / dt**2) * model.M
    b = np.random.default_rng(4).standard_normal((model.n_dofs, 3))
    single = newmark_system(model, dt, "pardiso", precision="single").factor
    double = newmark_system(model, dt, "pardiso").factor
    for rhs in (b[:, 0].copy(), b):
        x = single.solve(rhs)
        assert x.dtype == np.float64 and x.shape == rhs.shape
        res = np.linalg.norm(keff @ x - rhs) / np.linalg.norm(rhs)
        assert res < 1e-5, res
        err = np.linalg.norm(x - double.solve(rhs)) / np.linalg.norm(x)
        assert 1e-10 < err < 1e-5, err  # single, not silently double
    assert single.precision == "single" and double.precision == "double"
    assert newmark_system(model, dt, "pardiso", precision="auto").factor.precision == "single"
    assert newmark_system(model, dt, "superlu", precision="auto").factor.precision == "double"
    with pytest.raises(InputError, match="precision"):
        newmark_system(model, dt, "superlu", precision="single")


def test_multi_column_impulses_equal_single_runs_and_reciprocity(mesh):
    """impulse_responses (one multi-right-hand-side run) equals separate runs, and the
    discrete transfer is reciprocal: the response at DOF a to an impulse at DOF b equals
    the response at b to an impulse at a (K, M, C symmetric; the premise of the x
    component by reciprocity in highfi.green)."""
    model = model_from_mesh(mesh)
    system = newmark_system(model, 0.005)
    a = model.dofs([mesh.node_at(0.0, 3.0, 0.0)], 0)[0]          # x at a receiver
    b = model.dofs([mesh.node_at(2.0, 1.0, 0.0)], 2)[0]          # z at a path node
    c = model.dofs([mesh.node_at(-1.0, 1.0, 0.0)], 2)[0]
    r = impulse_responses(system, [a, b], 60, [a, b, c])
    for k, dof in enumerate((a, b)):
        single = np.stack([v for _, _, v, _ in newmark_steps(
            system, NodalLoads(np.array([dof]), np.eye(1, 60)[0][:, None]), 60,
            np.array([a, b, c]))], axis=-1)
        assert np.allclose(r[k], single, rtol=0, atol=1e-10 * np.abs(single).max())
    assert np.abs(r[0, 1]).max() > 0
    assert np.allclose(r[0, 1], r[1, 0], rtol=1e-8, atol=1e-8 * np.abs(r[0, 1]).max())
    one = impulse_responses(system, [a], 60, [a, b, c])  # a single case is still a block
    assert np.allclose(one[0], r[0], rtol=0, atol=1e-10 * np.abs(r[0]).max())


def test_antisymmetric_plane_keeps_the_normal_component():
    spec = MeshSpec(f_max_hz=10.0, h_m=1.0, x_range_m=(0.0, 3.0), y_max_m=3.0, margin_m=0.0,
                    depth_m=3.0, symmetric_x=True)
    m = build_mesh(homogeneous(), spec)
    sym = model_from_mesh(m)
    anti = model_from_mesh(m, antisymmetric_faces=("x_min",))
    node = m.node_at(0.0, 2.0, 0.0)
    assert sym.dofs([node], 0)[0] < 0 and sym.dofs([node], 2)[0] >= 0
    assert anti.dofs([node], 0)[0] >= 0
    assert anti.dofs([node], 1)[0] < 0 and anti.dofs([node], 2)[0] < 0
    with pytest.raises(InputError, match="antisymmetric_faces"):
        model_from_mesh(m, antisymmetric_faces=("x_max",))


def test_point_load_symmetry_factor():
    soil = homogeneous()
    spec = MeshSpec(f_max_hz=10.0, h_m=1.0, x_range_m=(0.0, 3.0), y_max_m=3.0, margin_m=0.0,
                    depth_m=3.0, symmetric_x=True)
    m = build_mesh(soil, spec)
    model = model_from_mesh(m)
    origin = m.node_at(0.0, 0.0, 0.0)
    rec = m.receiver_nodes([1, 2])
    u4, _, _ = point_load_response(model, origin, -np.ones(5), 0.01, rec)
    u1, _, _ = point_load_response(model, origin, -np.ones(5), 0.01, rec, symmetry_factor=1.0)
    assert np.allclose(4 * u4, u1)
    assert np.all(u4[0, :, :] == 0.0)  # u_x on the x = 0 symmetry plane is removed


# ------------------------------------------------------------------ Lamb's problem


@pytest.mark.slow
def test_coarse_lamb_problem():
    """Quarter model of a homogeneous half-space (nu = 1/4, c_S = 100 m/s), vertical Ricker
    point load (10 Hz) at the origin, v_z at 3, 5, 7 m against the closed form (highfi.lamb).

    Tolerances for this coarse mesh (h = 0.5 m: 8 elements per shear wavelength at 25 Hz,
    2.5 f_p, where the Ricker spectrum is down to 3 %; 4 elements per Rayleigh wavelength
    at 3 f_p) and dt = 2.5 ms: the Bloch phase-speed error is <= 1.5 % at 25 Hz and
    <= 0.3 % at f_p, i.e. < 1 ms over 7 m, and Newmark lengthens the 10 Hz period by
    0.2 %: the pulse peak must come within one step of the exact time. The amplitude is
    limited by the singular point load on a 0.5 m mesh (the load is spread over one
    element, a source of size h / lambda_R ~ 1/18 at f_p) and by the Lysmer faces 3-4 m
    beyond the receivers: measured 4.5-5 %, asserted 15 %. Correlation of the pulse
    > 0.98 (measured >= 0.994). The full check (4-24 m, finer mesh) is a benchmark.
    """
    pytest.importorskip("highfi.lamb")
    from highfi.ground import lamb_fe_run

    run = lamb_fe_run(h_m=0.5, peak_frequency_hz=10.0, distances_m=(3.0, 5.0, 7.0),
                      extent_m=8.0, margin_m=3.0, depth_m=7.0, dt_s=0.0025, duration_s=0.3)
    ref = run.reference()
    dt = run.t_s[1] - run.t_s[0]
    c_r = 0.9194 * 100.0
    for i, r in enumerate(run.distances_m):
        fe, rf = run.velocity_z_m_s[i], ref[i]
        w = run.t_s < 0.15 + r / c_r + 0.08  # the direct pulse, before any echo
        pk_fe, pk_rf = np.max(np.abs(fe[w])), np.max(np.abs(rf[w]))
        assert abs(pk_fe / pk_rf - 1.0) < 0.15, (r, pk_fe / pk_rf)
        t_fe = run.t_s[np.argmax(np.abs(fe[w]))]
        t_rf = run.t_s[np.argmax(np.abs(rf[w]))]
        assert abs(t_fe - t_rf) <= 1.01 * dt, (r, t_fe, t_rf)
        assert np.corrcoef(fe[w], rf[w])[0, 1] > 0.98


@pytest.mark.slow
def test_absorbing_margin_removes_the_echo_of_the_graded_elements():
    """Lamb's problem on a small quarter model whose 6 m margins grade to 4 h = 2 m: the
    graded elements and the Lysmer faces send part of the Rayleigh pulse back, and the
    record (0.6 s) is long enough for it to reach the receivers. The damped margin
    (MeshSpec.absorbing_beta_s, the production 0.01 s) must cut that echo, measured as the
    largest FE - exact difference after the direct pulse, by a factor of 3 or more
    (measured 22 % -> 5.0 % of the Rayleigh peak), and leave the direct pulse as it was
    (peaks within 1 %; measured 0.45 %)."""
    from highfi.ground import lamb_fe_run

    kw = dict(h_m=0.5, peak_frequency_hz=10.0, distances_m=(3.0, 6.0), extent_m=8.0,
              margin_m=6.0, depth_m=10.0, deep_grading_from_m=5.0, dt_s=0.0025,
              duration_s=0.6)
    echo, peak = {}, {}
    for beta in (0.0, 0.01):
        run = lamb_fe_run(absorbing_beta_s=beta, **kw)
        ref = run.reference()
        direct = run.t_s < 0.15 + run.distances_m[:, None] / (0.9194 * 100.0) + 0.1
        pk = np.array([np.abs(r[w]).max() for r, w in zip(ref, direct, strict=True)])
        echo[beta] = max(np.abs(f - r)[~w].max() / p for f, r, w, p in
                         zip(run.velocity_z_m_s, ref, direct, pk, strict=True))
        peak[beta] = np.array([np.abs(f[w]).max() for f, w in
                               zip(run.velocity_z_m_s, direct, strict=True)])
    assert echo[0.01] < echo[0.0] / 3, echo
    np.testing.assert_allclose(peak[0.01], peak[0.0], rtol=0.01)
