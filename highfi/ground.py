"""3D finite-element ground model: assembly, absorbing boundaries, Newmark, moving loads.

Model (see docs/ground.md for the measurements behind each choice)
------------------------------------------------------------------
* Trilinear hexahedra (Hex1) on the tensor-product mesh of :mod:`highfi.mesh`; isotropic
  elasticity with per-layer Lame parameters. Every element is an axis-aligned box, so the
  24x24 element matrices are computed once per distinct (hx, hy, hz) in closed form
  (exact 2x2x2 Gauss integration = products of 1D integrals), accumulated with numpy in
  the 27-point offset storage of the node grid and read out as SciPy CSR (a COO scatter
  is kept as reference); ``tests/test_ground.py`` checks this against scikit-fem's generic
  assembly to ~1e-13.
* Volumetric locking: with ``volumetric="selective"`` (default) the lambda div(u) div(v)
  term is integrated with the 1-point rule (selective reduced integration, Hughes 1980; on
  a box the centre value of div(N_a) is its element mean: a mean-dilatation treatment of
  the lambda part), the mu term with 2x2x2.
  At nu = 0.49 (the seed's saturated layers) full integration locks: Bloch analysis gives
  shear waves up to 20 % too fast at 10 elements per wavelength, and a half-space under a
  sinusoidal surface pressure (16 elements per load wavelength) deflects 11 % too little
  (42 % at nu = 0.499); selective integration is within 0.33 % of the closed form and
  gives the same shear dispersion at any nu (tests/test_ground.py, docs/ground.md).
* Mass: ``mass="mixed"`` (default) = (1 - a) consistent + a row-sum lumped, a = 0.5;
  ``"consistent"`` and ``"lumped"`` as options.
* Damping: C = sum over layers beta_layer K_layer (stiffness-proportional, seed) plus the
  Lysmer-Kuhlemeyer dashpots: traction -rho c_P v_n on the normal and -rho c_S v_t on the
  tangential components, on the x faces (x_min only in the half model), the y_max face
  and the bottom; integrated with the consistent boundary mass of the face (option
  ``dashpots="lumped"``).
* Symmetry: u_y = 0 on y = 0 (and u_x = 0 on x = 0 for the quarter model) by removing
  those DOFs.
* Time integration: Newmark average acceleration (beta = 1/4, gamma = 1/2), constant dt,
  K_eff = K + (2/dt) C + (4/dt^2) M factorised once (PARDISO or SuperLU), one solve per
  step. The system starts at rest under zero load at t = -dt; sample n is the state at
  t_n = n dt under the loads F_0..F_n. The recursion is linear and shift invariant, so the
  response to a load history is exactly the discrete convolution of the load samples with
  the response to a unit load at sample 0 (the Green's functions of DESIGN 3.6).

Sign and units: SI, z up, a wheel load F >= 0 pushes down (-z). A half-model wheel line
carries F_axle / 2 (the other wheel is the mirror image through y = 0).
"""

from __future__ import annotations

import ctypes
import math
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from highfi.errors import InputError, check_choice, check_range
from highfi.mesh import HEX_BITS, GroundMesh, MeshSpec, build_mesh, require_memory
from highfi.soil import Soil

__all__ = [
    "box_element_matrices",
    "assemble_matrices",
    "assemble_dashpots",
    "GroundModel",
    "build_model",
    "model_from_mesh",
    "impulse_responses",
    "factorize",
    "available_solvers",
    "resolve_solver",
    "NewmarkSystem",
    "newmark_system",
    "NodalLoads",
    "newmark_steps",
    "record_nodes",
    "ReceiverResponse",
    "direct_moving_load",
    "direct_moving_load_from",
    "wheel_track_loads",
    "SPREADINGS",
    "DEFAULT_SPREADING",
    "keys_cubic",
    "spreading_weights",
    "ramp_in",
    "point_load_response",
    "impulse_response",
    "bloch_phase_speed_error",
    "newmark_period_ratio",
    "LambRun",
    "lamb_fe_run",
]

MASS_CHOICES = ("mixed", "consistent", "lumped")
VOLUMETRIC_CHOICES = ("selective", "full")
SOLVER_CHOICES = ("auto", "pardiso", "superlu", "umfpack")

# ---------------------------------------------------------------- element matrices

_M1 = np.array([[1.0 / 3.0, 1.0 / 6.0], [1.0 / 6.0, 1.0 / 3.0]])  # int phi_p phi_q / h
_D1 = np.array([[1.0, -1.0], [-1.0, 1.0]])  # h * int phi_p' phi_q'
_C1 = np.array([[-0.5, -0.5], [0.5, 0.5]])  # int phi_p'(x) phi_q(x) dx


def _g_matrices(h: np.ndarray) -> np.ndarray:
    """G[i, j, a, b] = int d_i N_a d_j N_b dV for boxes h (ng, 3): shape (ng, 3, 3, 8, 8)."""
    h = np.atleast_2d(h)
    ng = h.shape[0]
    A = HEX_BITS[:, None, :]  # (8, 1, 3) bits of a
    B = HEX_BITS[None, :, :]
    G = np.empty((ng, 3, 3, 8, 8))
    for i in range(3):
        for j in range(3):
            f = np.ones((ng, 8, 8))
            for d in range(3):
                a, b = A[..., d], B[..., d]
                hd = h[:, d][:, None, None]
                if d == i == j:
                    f = f * (_D1[a, b][None] / hd)
                elif d == i:
                    f = f * _C1[a, b][None]
                elif d == j:
                    f = f * _C1.T[a, b][None]
                else:
                    f = f * (_M1[a, b][None] * hd)
            G[:, i, j] = f
    return G


def box_element_matrices(h, volumetric: str = "selective"):
    """Element matrices of axis-aligned Hex1 boxes with edges h = (hx, hy, hz).

    Returns ``(K_lambda, K_mu, M_unit)`` each (ng, 24, 24) (or (24, 24) for one box), local
    DOF 3 a + i (node a in skfem's MeshHex order, component i), such that the element
    stiffness is ``lam * K_lambda + mu * K_mu`` and the consistent mass ``rho * M_unit``.
    ``volumetric="selective"`` integrates the lambda term with the 1-point rule.
    """
    check_choice("volumetric", volumetric, VOLUMETRIC_CHOICES)
    h = np.asarray(h, dtype=float)
    single = h.ndim == 1
    h = np.atleast_2d(h)
    ng = h.shape[0]
    G = _g_matrices(h)
    vol = h.prod(axis=1)
    if volumetric == "selective":
        s = (2 * HEX_BITS - 1).astype(float)  # (8, 3)
        g = s[None, :, :] / (4.0 * h[:, None, :])  # (ng, 8, 3): d_i N_a at the centre
        Gl = vol[:, None, None, None, None] * np.einsum("gai,gbj->gijab", g, g)
    else:
        Gl = G
    Kl = np.zeros((ng, 24, 24))
    Km = np.zeros((ng, 24, 24))
    lap = G[:, 0, 0] + G[:, 1, 1] + G[:, 2, 2]
    for i in range(3):
        for j in range(3):
            Kl[:, i::3, j::3] = Gl[:, i, j]
            Km[:, i::3, j::3] = G[:, j, i] + (lap if i == j else 0.0)
    m1 = np.ones((ng, 8, 8))
    for d in range(3):
        m1 = m1 * (_M1[HEX_BITS[:, None, d], HEX_BITS[None, :, d]][None] * h[:, d][:, None, None])
    Mu = np.zeros((ng, 24, 24))
    for i in range(3):
        Mu[:, i::3, i::3] = m1
    if single:
        return Kl[0], Km[0], Mu[0]
    return Kl, Km, Mu


# ---------------------------------------------------------------- global assembly

def _element_groups(sizes: np.ndarray):
    """Unique (hx, hy, hz) rows (to 1e-10 relative) and the inverse index."""
    scale = np.max(sizes)
    key = np.round(sizes.T / scale, 10)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    # representative exact sizes: first element of each group
    first = np.zeros(len(uniq), dtype=np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    return sizes[:, first].T, inv.ravel()


def _coo_to_csr(rows, cols, data, n) -> sp.csr_matrix:
    A = sp.coo_matrix((data, (rows, cols)), shape=(n, n)).tocsr()
    A.sum_duplicates()
    A.sort_indices()
    return A


def _element_dofs(t: np.ndarray) -> np.ndarray:
    """(24, nel) global DOF 3 node + component, local order 3 a + i."""
    return (3 * t[:, None, :] + np.arange(3)[None, :, None]).reshape(24, -1)


def _scatter_indices(edofs: np.ndarray, dof_map: np.ndarray | None, n_full: int):
    """COO row/col (int32) of all element entries, restricted to kept DOFs."""
    e = edofs if dof_map is None else dof_map[edofs]
    rows = np.repeat(e, 24, axis=0).T.ravel()  # (nel, 24*24) rows fastest over b
    cols = np.tile(e, (24, 1)).T.ravel()
    keep = None
    if dof_map is not None:
        keep = (rows >= 0) & (cols >= 0)
        rows, cols = rows[keep], cols[keep]
    n = n_full if dof_map is None else int(dof_map.max()) + 1
    return rows.astype(np.int32), cols.astype(np.int32), keep, n


def _structure(mesh: GroundMesh, dof_map: np.ndarray | None):
    """CSR structure of a Hex1 tensor-product mesh matrix on the kept DOFs.

    Node i couples with the 27 nodes i + (dx, dy, dz), |d| <= 1, inside the grid. Rows are
    ordered (node, component); within a row the columns ascend (offset, component), so the
    structure is canonical. Returns (mask, indices, indptr, nbr) with ``mask`` the boolean
    (n_nodes, 3, 27, 3) selection of the dense offset storage."""
    nx, ny, nz = mesh.shape
    n_nodes = mesh.n_nodes
    ii = np.arange(n_nodes)
    ix, iy, iz = ii % nx, (ii // nx) % ny, ii // (nx * ny)
    off = np.array([(dx, dy, dz) for dz in (-1, 0, 1) for dy in (-1, 0, 1)
                    for dx in (-1, 0, 1)])  # k = (dx+1) + 3 (dy+1) + 9 (dz+1)
    jx, jy, jz = (ix[:, None] + off[None, :, 0], iy[:, None] + off[None, :, 1],
                  iz[:, None] + off[None, :, 2])
    valid = (jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny) & (jz >= 0) & (jz < nz)
    nbr = np.where(valid, jx + nx * (jy + ny * jz), 0)
    full = np.arange(3 * n_nodes) if dof_map is None else dof_map
    keep = (full >= 0).reshape(n_nodes, 3)
    col = full[3 * nbr[:, :, None] + np.arange(3)[None, None, :]]  # (n, 27, 3)
    mask = valid[:, None, :, None] & keep[:, :, None, None] & (col >= 0)[:, None, :, :]
    indices = np.broadcast_to(col[:, None, :, :], mask.shape)[mask].astype(np.int32)
    counts = mask.sum(axis=(2, 3)).ravel()[keep.ravel()]
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    if indptr[-1] < 2**31:
        indptr = indptr.astype(np.int32)
    return mask, indices, indptr


def _offset_index(a: int, b: int) -> int:
    d = HEX_BITS[b] - HEX_BITS[a]
    return int((d[0] + 1) + 3 * (d[1] + 1) + 9 * (d[2] + 1))


def _assemble_structured(mesh: GroundMesh, tables, combo, structure) -> list[sp.csr_matrix]:
    """Assemble matrices from element tables ``T (n_combo, 24, 24)`` indexed by ``combo``.

    The node of local node a of element (ex, ey, ez) is the grid node (ex, ey, ez) + bits(a):
    for each (a, b) the element blocks are added into the offset storage with one strided
    slice of the node grid (no index arrays)."""
    mask, indices, indptr = structure
    nx, ny, nz = mesh.shape
    n = len(indptr) - 1
    out = []
    for T in tables:
        D = np.zeros((27, nz, ny, nx, 3, 3))
        for a in range(8):
            bx, by, bz = HEX_BITS[a]
            for b in range(8):
                blk = T[:, 3 * a:3 * a + 3, 3 * b:3 * b + 3][combo]
                D[_offset_index(a, b), bz:bz + nz - 1, by:by + ny - 1, bx:bx + nx - 1] += (
                    blk.reshape(nz - 1, ny - 1, nx - 1, 3, 3))
        data = D.reshape(27, -1, 3, 3).transpose(1, 2, 0, 3)[mask]
        del D
        out.append(sp.csr_matrix((data, indices, indptr), shape=(n, n)))
    return out


def _element_tables(mesh: GroundMesh, volumetric: str, mass: str, lumped_fraction: float):
    mats = mesh.materials
    em = mesh.element_material

    def prop(name):
        return np.array([getattr(m, name) for m in mats])[em]

    lam, mu = prop("lame_lambda_pa"), prop("shear_modulus_pa")
    rho, beta = prop("density_kg_m3"), prop("damping_beta_s")
    hg, inv = _element_groups(mesh.element_sizes)
    Kl, Km, Mu = box_element_matrices(hg, volumetric)
    if mass != "consistent":
        a = 1.0 if mass == "lumped" else lumped_fraction
        diag = Mu.sum(axis=2)
        Mu = (1.0 - a) * Mu
        idx = np.arange(24)
        Mu[:, idx, idx] += a * diag
    return lam, mu, rho, beta, Kl, Km, Mu, inv


def assemble_matrices(mesh: GroundMesh, *, volumetric: str = "selective",
                      mass: str = "mixed", lumped_fraction: float = 0.5,
                      dof_map: np.ndarray | None = None, method: str = "structured"):
    """Fast assembly of K, M and the material damping C = sum beta_l K_l.

    ``dof_map`` maps global DOFs (3 node + component) to kept DOFs (-1 = removed); None
    keeps all. ``method="structured"`` (default) accumulates the element blocks in the
    27-point offset storage of the tensor grid and reads the CSR arrays out directly (one
    canonical pattern shared by K, M and C, explicit zeros kept); ``"coo"`` scatters into
    a COO matrix (reference). Returns (K, M, C) as CSR matrices.
    """
    check_choice("volumetric", volumetric, VOLUMETRIC_CHOICES)
    check_choice("mass", mass, MASS_CHOICES)
    check_choice("method", method, ("structured", "coo"))
    check_range("lumped_fraction", lumped_fraction, 0.0, 1.0, "")
    lam, mu, rho, beta, Kl, Km, Mu, inv = _element_tables(mesh, volumetric, mass,
                                                          lumped_fraction)
    if method == "structured":
        structure = _structure(mesh, dof_map)
        # distinct (size group, material) pairs: one 24x24 table each
        key = inv * (len(mesh.materials) + 1) + mesh.element_material
        ukey, first, combo = np.unique(key, return_index=True, return_inverse=True)
        g, mi = inv[first], mesh.element_material[first]
        Kt = lam[first][:, None, None] * Kl[g] + mu[first][:, None, None] * Km[g]
        tables = [Kt, rho[first][:, None, None] * Mu[g]]
        if np.any(beta > 0):
            tables.append(beta[first][:, None, None] * Kt)
        mats = _assemble_structured(mesh, tables, combo.ravel(), structure)
        del mi, ukey
        if len(mats) == 2:
            K, M = mats
            C = sp.csr_matrix((np.zeros_like(K.data), K.indices, K.indptr), shape=K.shape)
        else:
            K, M, C = mats
        return K, M, C
    n_full = 3 * mesh.n_nodes
    rows, cols, keep, n = _scatter_indices(_element_dofs(mesh.t), dof_map, n_full)

    def data(coef_l, coef_m=None, table_m=None, table_l=None):
        d = coef_l[:, None] * table_l.reshape(-1, 576)[inv]
        if coef_m is not None:
            d += coef_m[:, None] * table_m.reshape(-1, 576)[inv]
        d = d.ravel()
        return d if keep is None else d[keep]

    K = _coo_to_csr(rows, cols, data(lam, mu, Km, Kl), n)
    M = _coo_to_csr(rows, cols, data(rho, table_l=Mu), n)
    if np.any(beta > 0):
        C = _coo_to_csr(rows, cols, data(beta * lam, beta * mu, Km, Kl), n)
    else:
        C = sp.csr_matrix((n, n))
    return K, M, C


def _add_into_pattern(A: sp.csr_matrix, B: sp.csr_matrix) -> sp.csr_matrix:
    """A + B keeping A's pattern (B's pattern must be contained in A's)."""
    B = B.tocoo()
    n = A.shape[1]
    row_of = np.repeat(np.arange(A.shape[0], dtype=np.int64), np.diff(A.indptr))
    keys = row_of * n + A.indices
    q = B.row.astype(np.int64) * n + B.col
    pos = np.searchsorted(keys, q)
    if np.any(pos >= keys.size) or np.any(keys[np.minimum(pos, keys.size - 1)] != q):
        return (A + B).tocsr()
    data = A.data.copy()
    np.add.at(data, pos, B.data)
    return sp.csr_matrix((data, A.indices, A.indptr), shape=A.shape)


def assemble_dashpots(mesh: GroundMesh, faces: Iterable[str] | None = None, *,
                      lumping: str = "consistent", dof_map: np.ndarray | None = None
                      ) -> sp.csr_matrix:
    """Lysmer-Kuhlemeyer dashpot matrix of the absorbing faces.

    On a face with outward normal n: traction = -rho c_P (v.n) n - rho c_S (v - (v.n) n),
    with rho, c_P, c_S of the element behind the face. The matrix is
    ``int_face (rho c_P (u.n)(w.n) + rho c_S u_t.w_t) dA`` (consistent or row-lumped).
    """
    check_choice("dashpots", lumping, ("consistent", "lumped"))
    faces = mesh.absorbing_faces if faces is None else tuple(faces)
    mats = mesh.materials
    cp = np.array([m.c_p_m_s * m.density_kg_m3 for m in mats])
    cs = np.array([m.c_s_m_s * m.density_kg_m3 for m in mats])
    rows_l, cols_l, data_l = [], [], []
    b = np.array([[0, 0], [1, 0], [0, 1], [1, 1]])  # k = b1 + 2 b2
    for name in faces:
        f = mesh.faces[name]
        mat = mesh.element_material[f.element]
        m4 = (_M1[b[:, None, 0], b[None, :, 0]][None] * f.sizes[0][:, None, None]
              * _M1[b[:, None, 1], b[None, :, 1]][None] * f.sizes[1][:, None, None])
        if lumping == "lumped":
            m4 = np.einsum("fab->fa", m4)[:, :, None] * np.eye(4)[None]
        for comp in range(3):
            coef = cp[mat] if comp == f.normal_axis else cs[mat]
            d = (coef[:, None, None] * m4).reshape(-1, 16)
            dofs = 3 * f.nodes.T + comp  # (nf, 4)
            rows_l.append(np.repeat(dofs, 4, axis=1).ravel())
            cols_l.append(np.tile(dofs, (1, 4)).ravel())
            data_l.append(d.ravel())
    n_full = 3 * mesh.n_nodes
    rows = np.concatenate(rows_l) if rows_l else np.zeros(0, np.int64)
    cols = np.concatenate(cols_l) if cols_l else np.zeros(0, np.int64)
    data = np.concatenate(data_l) if data_l else np.zeros(0)
    n = n_full
    if dof_map is not None:
        rows, cols = dof_map[rows], dof_map[cols]
        keep = (rows >= 0) & (cols >= 0)
        rows, cols, data = rows[keep], cols[keep], data[keep]
        n = int(dof_map.max()) + 1
    return _coo_to_csr(rows, cols, data, n)


# ---------------------------------------------------------------- model

@dataclass(frozen=True, eq=False)
class GroundModel:
    """Assembled ground model on the kept (non-symmetry) DOFs.

    ``C`` includes the material damping and the dashpots. ``dof_map[3 node + comp]`` is the
    kept-DOF index or -1 (symmetry plane); ``free_dofs`` is its inverse.
    """

    mesh: GroundMesh
    K: sp.csr_matrix
    M: sp.csr_matrix
    C: sp.csr_matrix
    dof_map: np.ndarray
    free_dofs: np.ndarray
    mass: str
    volumetric: str
    timings_s: dict = field(default_factory=dict)

    @property
    def n_dofs(self) -> int:
        return self.K.shape[0]

    def dofs(self, nodes, component: int) -> np.ndarray:
        """Kept-DOF indices of ``component`` (0 x, 1 y, 2 z) at ``nodes`` (-1 = removed)."""
        return self.dof_map[3 * np.asarray(nodes, dtype=np.int64) + int(component)]


def _dof_map(mesh: GroundMesh, antisymmetric_faces: tuple[str, ...] = ()) -> np.ndarray:
    """Kept-DOF numbering: on a symmetry face the normal displacement is removed, on an
    antisymmetric one (``antisymmetric_faces``, a subset of the symmetry faces) the two
    tangential ones (a load along the normal through the plane: u_n even, u_t odd)."""
    unknown = set(antisymmetric_faces) - set(mesh.symmetry_faces)
    if unknown:
        raise InputError(f"antisymmetric_faces {sorted(unknown)} are not symmetry planes of "
                         f"this mesh ({', '.join(mesh.symmetry_faces)})")
    keep = np.ones(3 * mesh.n_nodes, dtype=bool)
    for name in mesh.symmetry_faces:
        f = mesh.faces[name]
        nodes = 3 * np.unique(f.nodes)
        if name in antisymmetric_faces:
            for c in range(3):
                if c != f.normal_axis:
                    keep[nodes + c] = False
        else:
            keep[nodes + f.normal_axis] = False
    dof_map = np.full(keep.size, -1, dtype=np.int64)
    dof_map[keep] = np.arange(int(keep.sum()))
    return dof_map


def model_from_mesh(mesh: GroundMesh, *, mass: str = "mixed", lumped_fraction: float = 0.5,
                    volumetric: str = "selective", dashpots: str = "consistent",
                    absorbing: bool = True,
                    antisymmetric_faces: tuple[str, ...] = ()) -> GroundModel:
    """Assemble K, M, C (material + dashpots) with the symmetry DOFs removed
    (``antisymmetric_faces``: see :func:`_dof_map`)."""
    t0 = time.perf_counter()
    dof_map = _dof_map(mesh, tuple(antisymmetric_faces))
    K, M, C = assemble_matrices(mesh, volumetric=volumetric, mass=mass,
                                lumped_fraction=lumped_fraction, dof_map=dof_map)
    if absorbing:
        C = _add_into_pattern(C, assemble_dashpots(mesh, lumping=dashpots, dof_map=dof_map))
    free = np.flatnonzero(dof_map >= 0)
    return GroundModel(mesh, K, M, C, dof_map, free, mass, volumetric,
                       {"assembly": time.perf_counter() - t0})


def build_model(soil: Soil, spec: MeshSpec, *, max_memory_bytes: float | None = None,
                **kwargs) -> GroundModel:
    """Mesh and assemble; refuse (InputError) if the estimated peak memory is too high."""
    require_memory(soil, spec, max_memory_bytes)
    return model_from_mesh(build_mesh(soil, spec), **kwargs)


# ---------------------------------------------------------------- sparse direct solvers

class _PardisoFactor:
    """MKL PARDISO (through pypardiso's library handle), factorised once.

    Calls the solve phase (33) directly on cached 1-based index arrays, so a step costs
    only the triangular solves (pypardiso's ``solve`` re-checks/hashes the matrix).

    ``precision="single"`` factorises and solves in float32 (``iparm[27] = 1``): half the
    factor memory, 1.6x faster solves on the production quarter model (docs/ground.md
    section 6). Right-hand sides and solutions stay float64 at the interface; each solve
    then carries a relative error of a few 1e-6 (K_eff of a Newmark step is mass-dominated
    and well conditioned)."""

    name = "pardiso"

    def __init__(self, A: sp.spmatrix, mtype: int = 2, precision: str = "double"):
        import pypardiso

        check_choice("precision", precision, ("double", "single"))
        self.precision = precision
        self._dtype = np.float32 if precision == "single" else np.float64

        self._ps = pypardiso.PyPardisoSolver(mtype=mtype)
        self._fn = self._ps._mkl_pardiso
        A = sp.csr_matrix(A)
        if mtype in (2, -2):
            A = sp.triu(A, format="csr")
        A.sort_indices()
        self.n = A.shape[0]
        self.mtype = mtype
        self._a = np.ascontiguousarray(A.data, dtype=self._dtype)
        self._ia = (A.indptr + 1).astype(np.int32)
        self._ja = (A.indices + 1).astype(np.int32)
        # Explicit parameters (iparm[0] = 1). With iparm[0] = 0 ("all defaults", what
        # pypardiso uses) PARDISO runs two steps of iterative refinement on every solve,
        # which made each solve 2-3x slower here; for this SPD matrix the direct solution
        # has a residual of ~3e-15 without refinement (tests/test_ground.py).
        ip = self._ps.iparm
        ip[:] = 0
        ip[0] = 1    # use the values below
        ip[1] = 2    # METIS nested-dissection ordering
        ip[7] = 0    # no iterative refinement (only on perturbed pivots)
        ip[9] = 8    # pivot perturbation 1e-8
        ip[17] = -1  # report the number of factor non-zeros
        ip[27] = 1 if precision == "single" else 0
        self._iparm = ip
        self._pt = self._ps.pt
        self._perm = np.zeros(0, dtype=np.int32)
        self._x = np.zeros(self.n, dtype=self._dtype)
        self._call(12, np.zeros(self.n, dtype=self._dtype))
        self.factor_nnz = int(self._iparm[17])
        self.peak_memory_kb = int(max(self._iparm[14], self._iparm[15] + self._iparm[16]))

    def _call(self, phase: int, b: np.ndarray, nrhs: int = 1,
              x: np.ndarray | None = None) -> np.ndarray:
        err = ctypes.c_int32(0)
        i32 = ctypes.POINTER(ctypes.c_int32)
        f64 = ctypes.POINTER(ctypes.c_double)  # float32 buffers when iparm[27] = 1
        x = self._x if x is None else x
        self._fn(self._pt.ctypes.data_as(ctypes.POINTER(self._ps._pt_type[0])),
                 ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(1)),
                 ctypes.byref(ctypes.c_int32(self.mtype)), ctypes.byref(ctypes.c_int32(phase)),
                 ctypes.byref(ctypes.c_int32(self.n)), self._a.ctypes.data_as(f64),
                 self._ia.ctypes.data_as(i32), self._ja.ctypes.data_as(i32),
                 self._perm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(nrhs)),
                 self._iparm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(0)),
                 b.ctypes.data_as(f64), x.ctypes.data_as(f64), ctypes.byref(err))
        if err.value != 0:
            raise RuntimeError(f"PARDISO phase {phase} failed with error {err.value}")
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with A x = b, for b of shape (n,) or (n, k) (k right-hand sides at once);
        float64 in and out in either precision."""
        if b.ndim == 2:
            bt = np.ascontiguousarray(b.T, dtype=self._dtype)  # column-major (n, k)
            xt = np.empty_like(bt)
            self._call(33, bt, nrhs=bt.shape[0], x=xt)
            return xt.T.astype(np.float64, copy=False)
        b = np.ascontiguousarray(b, dtype=self._dtype)
        return self._call(33, b).astype(np.float64)  # a copy in either precision

    def __del__(self):
        try:
            self._call(-1, np.zeros(self.n, dtype=self._dtype))
        except Exception:  # noqa: BLE001  (interpreter shutdown)
            pass


class _SuperLUFactor:
    name = "superlu"
    precision = "double"

    def __init__(self, A: sp.spmatrix, permc_spec: str = "MMD_AT_PLUS_A"):
        from scipy.sparse.linalg import splu

        self._lu = splu(sp.csc_matrix(A), permc_spec=permc_spec, diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True})
        self.factor_nnz = int(self._lu.L.nnz + self._lu.U.nnz)

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(b, dtype=np.float64))


class _UmfpackFactor:
    name = "umfpack"
    precision = "double"

    def __init__(self, A: sp.spmatrix):
        import scikits.umfpack  # noqa: F401  (only to fail early if absent)
        from scipy.sparse.linalg import factorized, use_solver

        use_solver(useUmfpack=True)
        self._solve = factorized(sp.csc_matrix(A))
        self.factor_nnz = -1

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._solve(np.asarray(b, dtype=np.float64))


def available_solvers() -> tuple[str, ...]:
    out = []
    try:
        import pypardiso  # noqa: F401

        out.append("pardiso")
    except Exception:  # noqa: BLE001  (missing MKL raises OSError/ImportError)
        pass
    out.append("superlu")
    try:
        import scikits.umfpack  # noqa: F401

        out.append("umfpack")
    except ImportError:
        pass
    return tuple(out)


def resolve_solver(solver: str = "auto", precision: str = "double") -> tuple[str, str]:
    """(solver, precision) that :func:`factorize` will use: "auto" solver is the first of
    :func:`available_solvers`; "auto" precision is single with PARDISO, else double.
    Raises InputError for single precision without PARDISO."""
    check_choice("solver", solver, SOLVER_CHOICES)
    if solver == "auto":
        solver = available_solvers()[0]
    check_choice("precision", precision, ("double", "single", "auto"))
    if precision == "auto":
        precision = "single" if solver == "pardiso" else "double"
    if solver != "pardiso" and precision != "double":
        raise InputError(f"precision = 'single' needs solver = 'pardiso' (got {solver!r}, "
                         "which solves in double precision only)")
    return solver, precision


def factorize(A: sp.spmatrix, solver: str = "auto", **options):
    """Factorise a sparse matrix once; return an object with ``solve(b)``.

    ``auto``: PARDISO if pypardiso is installed (fastest measured, docs/ground.md),
    else SuperLU. Options: ``mtype`` (PARDISO: default 2, real symmetric positive
    definite, given the upper triangle only, as PARDISO requires for symmetric types;
    11 = unsymmetric, twice the memory and 2.6x the factorisation time. An earlier probe
    crashed with mtype 2, most likely by passing the full matrix), ``permc_spec``
    (SuperLU), ``precision`` ("double"; "single": PARDISO only; "auto": single with
    PARDISO, else double). The factor's ``precision`` attribute says which was used."""
    solver, precision = resolve_solver(solver, options.pop("precision", "double"))
    if solver == "pardiso":
        return _PardisoFactor(A, precision=precision, **options)
    if solver == "umfpack":
        return _UmfpackFactor(A)
    return _SuperLUFactor(A, **options)


# ---------------------------------------------------------------- Newmark

@dataclass(eq=False)
class NewmarkSystem:
    """Newmark average-acceleration system of a model with a fixed time step."""

    model: GroundModel
    dt_s: float
    factor: object
    timings_s: dict = field(default_factory=dict)

    @property
    def solver(self) -> str:
        return self.factor.name


def newmark_system(model: GroundModel, dt_s: float, solver: str = "auto",
                   **solver_options) -> NewmarkSystem:
    """Form K_eff = K + (2/dt) C + (4/dt^2) M and factorise it once."""
    dt = check_range("dt_s", dt_s, 0.0, 1.0, "s", lo_open=True)
    t0 = time.perf_counter()
    K, C, M = model.K, model.C, model.M
    if all(np.array_equal(K.indptr, X.indptr) and np.array_equal(K.indices, X.indices)
           for X in (C, M)):
        keff = sp.csr_matrix((K.data + (2.0 / dt) * C.data + (4.0 / dt**2) * M.data,
                              K.indices, K.indptr), shape=K.shape)
    else:
        keff = (K + (2.0 / dt) * C + (4.0 / dt**2) * M).tocsr()
    t1 = time.perf_counter()
    fac = factorize(keff, solver, **solver_options)
    t2 = time.perf_counter()
    del keff
    return NewmarkSystem(model, dt, fac, {"form_keff": t1 - t0, "factorize": t2 - t1})


@dataclass(frozen=True, eq=False)
class NodalLoads:
    """Loads on fixed kept DOFs: ``values[n, k]`` is the force (N) on ``dofs[k]`` at t_n."""

    dofs: np.ndarray
    values: np.ndarray


LoadSpec = Callable[[int], object] | NodalLoads


def _load_vector(loads: LoadSpec, n: int, ndof: int, buf: np.ndarray) -> np.ndarray:
    buf[:] = 0.0
    if isinstance(loads, NodalLoads):
        if n < loads.values.shape[0]:
            np.add.at(buf, loads.dofs, loads.values[n])
        return buf
    out = loads(n)
    if out is None:
        return buf
    if isinstance(out, tuple):
        idx, val = out
        np.add.at(buf, np.asarray(idx, dtype=np.int64), np.asarray(val, dtype=float))
        return buf
    out = np.asarray(out, dtype=float)
    if out.shape != (ndof,):
        raise InputError(f"load vector shape {out.shape} must be ({ndof},) (kept DOFs)")
    return out


def newmark_steps(system: NewmarkSystem, loads: LoadSpec, n_steps: int,
                  output_dofs: np.ndarray | None = None, *,
                  progress: Callable[[int, int], None] | None = None,
                  columns: int | None = None
                  ) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Yield ``(n, u, v, a)`` at ``output_dofs`` for n = 0..n_steps-1 (t_n = n dt).

    ``loads``: a :class:`NodalLoads`, or a callable ``f(n)`` returning a full kept-DOF force
    vector, a tuple ``(dofs, values)`` or None (no load). ``output_dofs``: kept-DOF indices
    (-1 gives zeros, e.g. a symmetry-plane component); None yields the full vectors (views,
    copy them to keep). Only the requested DOFs are ever stored by the callers of this
    generator. ``progress(n, n_steps)`` is called after each step.

    ``columns`` (an int, 1 included) runs that many independent load cases at once (one
    multi-right-hand-side solve per step): ``loads`` is then a callable returning an
    (n_dofs, columns) array or None, and u, v, a are (n_dofs, columns) (rows
    ``output_dofs``). None (default): one load case, 1D vectors.
    """
    n_steps = int(check_range("n_steps", n_steps, 1, 1e8, ""))
    if columns is not None:
        columns = int(check_range("columns", columns, 1, 1e5, ""))
    m = system.model
    dt = system.dt_s
    ndof = m.n_dofs
    c0, c1, c2 = 4.0 / dt**2, 2.0 / dt, 4.0 / dt
    shape = (ndof,) if columns is None else (ndof, columns)
    u = np.zeros(shape)
    v = np.zeros(shape)
    a = np.zeros(shape)
    buf = np.zeros(ndof) if columns is None else None
    zeros = None if columns is None else np.zeros(shape)
    if output_dofs is not None:
        od = np.asarray(output_dofs, dtype=np.int64)
        valid = od >= 0
        odv = np.where(valid, od, 0)
    has_c = m.C.nnz > 0
    for n in range(n_steps):
        if columns is None:
            f = _load_vector(loads, n, ndof, buf)
        else:
            f = loads(n)
            f = zeros if f is None else f
        rhs = f + m.M @ (c0 * u + c2 * v + a)
        if has_c:
            rhs += m.C @ (c1 * u + v)
        u_new = system.factor.solve(rhs)
        a_new = c0 * (u_new - u) - c2 * v - a
        v += 0.5 * dt * (a + a_new)
        u, a = u_new, a_new
        if progress is not None:
            progress(n + 1, n_steps)
        if output_dofs is None:
            yield n, u, v, a
        else:
            vd = valid if columns is None else valid[:, None]
            yield (n, np.where(vd, u[odv], 0.0), np.where(vd, v[odv], 0.0),
                   np.where(vd, a[odv], 0.0))


def record_nodes(system: NewmarkSystem, loads: LoadSpec, n_steps: int, nodes, *,
                 progress: Callable[[int, int], None] | None = None):
    """Run and record (u, v, a), each shaped (3, len(nodes), n_steps), at ``nodes``."""
    nodes = np.asarray(nodes, dtype=np.int64)
    out_dofs = np.concatenate([system.model.dofs(nodes, c) for c in range(3)])
    k = len(nodes)
    U = np.zeros((3, k, n_steps))
    V = np.zeros_like(U)
    A = np.zeros_like(U)
    for n, u, v, a in newmark_steps(system, loads, n_steps, out_dofs, progress=progress):
        U[:, :, n] = u.reshape(3, k)
        V[:, :, n] = v.reshape(3, k)
        A[:, :, n] = a.reshape(3, k)
    return U, V, A


# ---------------------------------------------------------------- moving loads

@dataclass(frozen=True, eq=False)
class ReceiverResponse:
    """Receiver histories; arrays (3, n_receivers, nt), components x, y, z (SI)."""

    t_s: np.ndarray
    distances_m: np.ndarray
    displacement_m: np.ndarray
    velocity_m_s: np.ndarray
    acceleration_m_s2: np.ndarray


SPREADINGS = ("cubic", "linear")
DEFAULT_SPREADING = "cubic"


def keys_cubic(s: np.ndarray) -> np.ndarray:
    """Keys' cubic convolution kernel (a = -1/2): 1 at 0, 0 at the other integers, support
    |s| < 2. Its weights sum to 1 and reproduce polynomials up to degree 2 exactly."""
    s = np.abs(np.asarray(s, dtype=float))
    return np.where(s <= 1.0, (1.5 * s - 2.5) * s * s + 1.0,
                    np.where(s < 2.0, ((-0.5 * s + 2.5) * s - 4.0) * s + 2.0, 0.0))


def spreading_weights(u: np.ndarray, n_nodes: int, spreading: str = DEFAULT_SPREADING
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Nodal weights of unit loads at fractional node positions ``u`` (n,) on a uniform
    line of ``n_nodes`` nodes (u = 0 at the first node): (node index (n, k), weight (n, k)),
    k = 2 ("linear") or 4 ("cubic"). Positions off the line get no weight.

    "linear": the linear shape functions of the segment holding the load, what the FE
    model's own interpolation gives. "cubic": Keys' kernel on the four nearest nodes
    (:func:`keys_cubic`); it reproduces a field quadratic along the line, where the linear
    weights reproduce only a linear one, so the field of a moving load does not jump in
    slope at every node it passes (docs/ground.md section 11). A segment whose four-node
    stencil leaves the line (the first and last) falls back to the linear weights.
    """
    check_choice("spreading", spreading, SPREADINGS)
    u = np.asarray(u, dtype=float)
    on = (u >= 0) & (u <= n_nodes - 1)
    i = np.clip(np.floor(u).astype(np.int64), 0, max(n_nodes - 2, 0))
    w = u - i
    if spreading == "linear" or n_nodes < 4:
        idx = np.stack([i, i + 1], axis=-1)
        wts = np.stack([1.0 - w, w], axis=-1)
    else:
        idx = i[:, None] + np.arange(-1, 3)
        wts = keys_cubic(w[:, None] - np.arange(-1, 3))
        edge = (i == 0) | (i == n_nodes - 2)
        wts[edge] = np.column_stack([np.zeros(edge.sum()), 1.0 - w[edge], w[edge],
                                     np.zeros(edge.sum())])
        idx = np.clip(idx, 0, n_nodes - 1)
    wts = np.where(on[:, None], wts, 0.0)
    return idx, wts


def _line_weights(xn: np.ndarray, xp: float, patch: float,
                  spreading: str = DEFAULT_SPREADING) -> tuple[np.ndarray, np.ndarray]:
    """Nodal weights (summing to 1) of a unit load at xp on the node line xn.

    Point load: :func:`spreading_weights` ("linear": the linear shape functions of the
    segment containing xp; "cubic": Keys' kernel over four nodes, on the line's uniform
    stretch). Patch (length ``patch`` > 0, uniform pressure): exact integral of the hat
    functions over the patch (midpoint rule per overlapped segment, exact for linear
    functions). Parts outside the line are dropped (the weights then sum to less than 1)."""
    if patch <= 0.0:
        if xp < xn[0] or xp > xn[-1]:
            return np.zeros(0, np.int64), np.zeros(0)
        i = int(np.clip(np.searchsorted(xn, xp, side="right") - 1, 0, len(xn) - 2))
        if spreading == "cubic" and 1 <= i <= len(xn) - 3:
            step = np.diff(xn[i - 1:i + 3])
            if np.allclose(step, step[0], rtol=1e-9):  # a uniform stretch of the line
                return (np.arange(i - 1, i + 3),
                        keys_cubic((xp - xn[i - 1]) / step[0] - np.arange(4)))
        w = (xp - xn[i]) / (xn[i + 1] - xn[i])
        return np.array([i, i + 1]), np.array([1.0 - w, w])
    lo, hi = xp - 0.5 * patch, xp + 0.5 * patch
    lo_c, hi_c = max(lo, xn[0]), min(hi, xn[-1])
    if hi_c <= lo_c:
        return np.zeros(0, np.int64), np.zeros(0)
    i0 = int(np.clip(np.searchsorted(xn, lo_c, side="right") - 1, 0, len(xn) - 2))
    i1 = int(np.clip(np.searchsorted(xn, hi_c, side="left"), 1, len(xn) - 1))
    idx, wts = [], []
    for i in range(i0, i1):
        a, b = max(lo_c, xn[i]), min(hi_c, xn[i + 1])
        if b <= a:
            continue
        mid = 0.5 * (a + b)
        w = (mid - xn[i]) / (xn[i + 1] - xn[i])
        idx += [i, i + 1]
        wts += [(b - a) * (1.0 - w) / patch, (b - a) * w / patch]
    return np.asarray(idx, np.int64), np.asarray(wts)


def wheel_track_loads(model: GroundModel, x_m: np.ndarray, force_n: np.ndarray,
                      wheel_track_y_m: float = 1.0, *, patch_length_m: float = 0.0,
                      half_model_factor: float = 0.5,
                      spreading: str = DEFAULT_SPREADING,
                      line_range_m: tuple[float, float] | None = None) -> Callable[[int], tuple]:
    """Load callable for :func:`newmark_steps`: axles at x_m[k, n] with force_n[k, n].

    Each axle force (both wheels, >= 0, pushing down) is multiplied by
    ``half_model_factor`` (0.5: one wheel on the half model) and spread on the wheel-track
    node line along x with ``spreading`` (:func:`spreading_weights`; a uniform contact
    patch, if given, with the linear shape functions). ``line_range_m``: use only the
    wheel-track nodes within (x_lo, x_hi), as the Green's-function path does (its first
    and last segment take the linear weights, and loads beyond it are dropped); None: the
    whole line. Positions off the line contribute nothing (a warning is issued once).
    """
    x_m = np.atleast_2d(np.asarray(x_m, dtype=float))
    force_n = np.atleast_2d(np.asarray(force_n, dtype=float))
    if x_m.shape != force_n.shape:
        raise InputError(f"x_m shape {x_m.shape} and force_n shape {force_n.shape} differ")
    nodes, xn = model.mesh.wheel_track_line(wheel_track_y_m)
    if line_range_m is not None:
        keep = (xn >= line_range_m[0] - 1e-9) & (xn <= line_range_m[1] + 1e-9)
        if keep.sum() < 2:
            raise InputError(f"line_range_m = {line_range_m} m holds {keep.sum()} wheel-track "
                             "nodes; at least 2 are needed")
        nodes, xn = nodes[keep], xn[keep]
    zdofs = model.dofs(nodes, 2)
    check_range("patch_length_m", patch_length_m, 0.0, 5.0, "m")
    check_choice("spreading", spreading, SPREADINGS)
    warned = [False]

    def f(n: int):
        if n >= x_m.shape[1]:
            return None
        idx_all, val_all = [], []
        for k in range(x_m.shape[0]):
            F = force_n[k, n]
            if F == 0.0:
                continue
            idx, w = _line_weights(xn, x_m[k, n], patch_length_m, spreading)
            if w.sum() < 1.0 - 1e-12 and not warned[0]:
                warnings.warn(f"axle {k} at x = {x_m[k, n]:g} m is (partly) off the mesh "
                              f"x range [{xn[0]:g}, {xn[-1]:g}] m: that load is dropped",
                              stacklevel=2)
                warned[0] = True
            idx_all.append(zdofs[idx])
            val_all.append(-half_model_factor * F * w)
        if not idx_all:
            return None
        return np.concatenate(idx_all), np.concatenate(val_all)

    return f


def _as_system(model_or_system, dt: float, solver: str) -> NewmarkSystem:
    if isinstance(model_or_system, NewmarkSystem):
        if not math.isclose(model_or_system.dt_s, dt, rel_tol=1e-9):
            raise InputError(f"time step of the loads dt = {dt:g} s differs from the "
                             f"factorised system's dt = {model_or_system.dt_s:g} s")
        return model_or_system
    return newmark_system(model_or_system, dt, solver)


def _uniform_dt(t_s: np.ndarray) -> float:
    t_s = np.asarray(t_s, dtype=float)
    if t_s.ndim != 1 or t_s.size < 2:
        raise InputError("t_s must be a 1D time grid with at least 2 samples")
    d = np.diff(t_s)
    dt = float(d.mean())
    if dt <= 0 or np.max(np.abs(d - dt)) > 1e-6 * dt:
        raise InputError("t_s must be a uniform, increasing time grid (constant dt)")
    return dt


def ramp_in(t_s: np.ndarray, force_n: np.ndarray, ramp_s: float) -> np.ndarray:
    """Force histories multiplied by a raised-cosine ramp from 0 at t_s[0] to 1 at ramp_s.

    The FE model starts at rest and unloaded (at t = -dt): a static axle load present at
    t = 0 is felt as a sudden load and sends a spurious transient. Ramping it in over a
    fraction of a second (while the vehicle is still far from the hump) avoids that; apply
    the same ramp on the Green's-function path so both stay identical."""
    ramp_s = check_range("ramp_s", ramp_s, 0.0, 1e3, "s")
    t = np.asarray(t_s, dtype=float) - float(np.asarray(t_s)[0])
    if ramp_s == 0.0:
        return np.asarray(force_n, dtype=float)
    w = np.where(t < ramp_s, 0.5 * (1.0 - np.cos(np.pi * np.clip(t / ramp_s, 0, 1))), 1.0)
    return np.asarray(force_n, dtype=float) * w


def direct_moving_load(model, t_s, x_m, force_n, wheel_track_y_m: float = 1.0,
                       receivers_y_m: Iterable[float] = range(2, 25), *,
                       receiver_x_m: float = 0.0, patch_length_m: float = 0.0,
                       ramp_s: float = 0.0, solver: str = "auto",
                       spreading: str = DEFAULT_SPREADING,
                       line_range_m: tuple[float, float] | None = None,
                       progress: Callable[[int, int], None] | None = None
                       ) -> ReceiverResponse:
    """Direct FE run of moving axle loads; the reference for the Green's-function path.

    ``model``: a :class:`GroundModel` (factorised here with dt of ``t_s``) or a
    :class:`NewmarkSystem` with that dt. ``t_s`` (nt,) uniform; ``x_m``, ``force_n``
    (n_axles, nt): contact position along the road and vertical force per axle (both
    wheels, N, >= 0). Each axle loads the half model with F/2 at y = wheel_track_y_m.
    Receivers: surface nodes at (receiver_x_m, y, 0). The model starts at rest without load
    (at t = -dt): ``ramp_s`` > 0 ramps the forces in (:func:`ramp_in`) to avoid the
    transient of a suddenly applied static weight. ``spreading``: how a load between two
    nodes of the wheel track is spread on them (:func:`spreading_weights`);
    ``line_range_m``: the stretch of the wheel track that carries loads
    (:func:`wheel_track_loads`).
    """
    dt = _uniform_dt(t_s)
    t_s = np.asarray(t_s, dtype=float)
    force_n = np.atleast_2d(np.asarray(force_n, dtype=float))
    if force_n.shape[-1] != t_s.size:
        raise InputError(f"force_n has {force_n.shape[-1]} samples, t_s has {t_s.size}")
    if np.any(force_n < 0):
        raise InputError("force_n must be >= 0 N (a wheel load pushes down, never pulls)")
    force_n = ramp_in(t_s, force_n, ramp_s)
    system = _as_system(model, dt, solver)
    mesh = system.model.mesh
    if mesh.spec.symmetric_x:
        raise InputError("direct_moving_load needs the half model (MeshSpec.symmetric_x = "
                         "False): a quarter model would mirror the loads through x = 0")
    dist = np.asarray(list(receivers_y_m), dtype=float)
    rec = mesh.receiver_nodes(dist, receiver_x_m)
    loads = wheel_track_loads(system.model, x_m, force_n, wheel_track_y_m,
                              patch_length_m=patch_length_m, spreading=spreading,
                              line_range_m=line_range_m)
    U, V, A = record_nodes(system, loads, t_s.size, rec, progress=progress)
    return ReceiverResponse(t_s.copy(), dist, U, V, A)


def direct_moving_load_from(model, axle_loads, receivers_y_m=range(2, 25), **kwargs):
    """:func:`direct_moving_load` from an object with t_s, x_m, force_n, wheel_track_y_m
    (duck-typed ``highfi.vehicle.AxleLoads``)."""
    return direct_moving_load(model, axle_loads.t_s, axle_loads.x_m, axle_loads.force_n,
                              axle_loads.wheel_track_y_m, receivers_y_m, **kwargs)


def point_load_response(model, node: int, force_n: np.ndarray, dt_s: float, record,
                        *, component: int = 2, symmetry_factor: float | None = None,
                        solver: str = "auto", progress=None):
    """Response to a nodal point load history at ``node`` (Lamb's problem, impulses).

    ``force_n`` (nt,) is the total load of the full space in N along +``component``
    (pass a negative value for a downward load). It is divided by the number of symmetry
    images of the node (``symmetry_factor``: default 2 per symmetry plane the node lies on;
    a node at the origin of the quarter model carries F/4). ``record``: node indices.
    Returns (u, v, a), each (3, len(record), nt).
    """
    system = _as_system(model, dt_s, solver)
    m = system.model
    if symmetry_factor is None:
        symmetry_factor = 1.0
        p = m.mesh.p[:, node]
        if abs(p[1]) < 1e-12:
            symmetry_factor *= 2.0
        if m.mesh.spec.symmetric_x and abs(p[0]) < 1e-12:
            symmetry_factor *= 2.0
    dof = int(m.dofs([node], component)[0])
    if dof < 0:
        raise InputError(f"component {component} at node {node} lies on a symmetry plane "
                         "(it is removed); load another component or node")
    vals = np.asarray(force_n, dtype=float)[:, None] / symmetry_factor
    loads = NodalLoads(np.array([dof]), vals)
    return record_nodes(system, loads, len(vals), record, progress=progress)


def impulse_response(system: NewmarkSystem, node: int, n_steps: int, record, *,
                     component: int = 2, progress=None):
    """Response to a unit force (1 N on the model as meshed, +``component``) at sample 0.

    In a quarter model (``symmetric_x``) with the node on x = 0, 1 N on the model is 2 N on
    the half model (the mirror image through x = 0 carries the other newton).

    By linearity and shift invariance of the recursion, the response to force samples F_k
    on this node is ``sum_k F_k G[n - k]`` (the Green's function of DESIGN 3.6).
    Returns (u, v, a), each (3, len(record), n_steps)."""
    dof = int(system.model.dofs([node], component)[0])
    if dof < 0:
        raise InputError(f"component {component} at node {node} is a removed symmetry DOF")
    vals = np.zeros((1, 1))
    vals[0, 0] = 1.0
    return record_nodes(system, NodalLoads(np.array([dof]), vals), n_steps, record,
                        progress=progress)


def impulse_responses(system: NewmarkSystem, dofs, n_steps: int, record_dofs, *,
                      progress=None) -> np.ndarray:
    """Velocities at ``record_dofs`` (kept-DOF indices) for a unit force (1 N at sample 0)
    on each of ``dofs`` in turn, all cases in one multi-right-hand-side run:
    (len(dofs), len(record_dofs), n_steps)."""
    dofs = np.asarray(dofs, dtype=np.int64)
    if np.any(dofs < 0):
        raise InputError("impulse_responses: a loaded DOF is a removed symmetry DOF")
    k = dofs.size
    first = np.zeros((system.model.n_dofs, k))
    first[dofs, np.arange(k)] = 1.0
    out = np.zeros((k, len(record_dofs), n_steps))
    for n, _, v, _ in newmark_steps(system, lambda n: first if n == 0 else None, n_steps,
                                    np.asarray(record_dofs, dtype=np.int64),
                                    progress=progress, columns=k):
        out[:, :, n] = v.T
    return out


# ---------------------------------------------------------------- analysis helpers

def bloch_phase_speed_error(points_per_wavelength: float, *, poisson_ratio: float = 1 / 3,
                            mass: str = "mixed", lumped_fraction: float = 0.5,
                            volumetric: str = "selective", wave: str = "S",
                            n_angles: int = 9) -> tuple[float, float]:
    """(min, max) relative phase-speed error of plane waves on the infinite cubic Hex1 mesh.

    Bloch analysis: K(k) = sum_ab K_e[a, b] exp(i k.(x_b - x_a)) (same for M), 3x3
    eigenproblem, over propagation directions in one octant. ``points_per_wavelength`` =
    wavelength / h of the S (or P) wave at that frequency."""
    from scipy.linalg import eigh

    nu = poisson_ratio
    mu, rho = 1.0, 1.0
    lam = 2 * mu * nu / (1 - 2 * nu)
    Kl, Km, Mu = box_element_matrices(np.ones(3), volumetric)
    Ke = lam * Kl + mu * Km
    a = {"consistent": 0.0, "lumped": 1.0, "mixed": lumped_fraction}[mass]
    Me = rho * ((1 - a) * Mu + a * np.diag(Mu.sum(axis=1)))
    c = math.sqrt(mu / rho) if wave == "S" else math.sqrt((lam + 2 * mu) / rho)
    k = 2 * math.pi / points_per_wavelength
    X = HEX_BITS.astype(float)
    errs = []
    for th in np.linspace(0, math.pi / 2, n_angles):
        for ph in np.linspace(0, math.pi / 2, n_angles):
            d = np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph),
                          math.cos(th)])
            phase = np.exp(1j * k * ((X[None, :, :] - X[:, None, :]) @ d))  # (8, 8)
            P = np.kron(phase, np.ones((3, 3)))
            Kk = (Ke * P).reshape(8, 3, 8, 3).sum(axis=(0, 2))
            Mk = (Me * P).reshape(8, 3, 8, 3).sum(axis=(0, 2))
            w = np.sqrt(np.maximum(np.sort(eigh(Kk, Mk, eigvals_only=True).real), 0.0))
            sel = w[:2] if wave == "S" else w[2:]
            errs.extend(sel / (k * c) - 1.0)
    return float(np.min(errs)), float(np.max(errs))


def newmark_period_ratio(omega_dt: float) -> float:
    """Numerical / exact period of an undamped SDOF under average-acceleration Newmark.

    Closed form: the amplification matrix has eigenvalues exp(+-i Omega dt) with
    tan(Omega dt / 2) = omega dt / 2, so T_num / T = omega dt / (2 atan(omega dt / 2))."""
    return omega_dt / (2.0 * math.atan(0.5 * omega_dt))


# ---------------------------------------------------------------- Lamb's problem


@dataclass(frozen=True, eq=False)
class LambRun:
    """FE surface velocities of Lamb's problem (quarter model) and what defines them.

    ``velocity_z_m_s`` (n_distances, nt) is the FE vertical velocity (z up) under the total
    vertical load ``-load_n`` (downward, ``load_n`` >= 0 in the peak sense of the pulse).
    The closed form with the same load is ``-highfi.lamb.lamb_vertical_velocity``.
    """

    t_s: np.ndarray
    distances_m: np.ndarray
    velocity_z_m_s: np.ndarray
    load_n: np.ndarray
    youngs_modulus_pa: float
    poisson_ratio: float
    density_kg_m3: float
    n_dofs: int
    h_m: float
    timings_s: dict

    def reference(self) -> np.ndarray:
        """Closed-form vertical velocity (z up) at the same distances (highfi.lamb)."""
        from highfi.lamb import lamb_vertical_velocity

        return np.array([-lamb_vertical_velocity(self.t_s, float(r), self.load_n,
                                                 self.youngs_modulus_pa, self.poisson_ratio,
                                                 self.density_kg_m3)
                         for r in self.distances_m])


def lamb_fe_run(*, h_m: float = 0.5, peak_frequency_hz: float = 8.0,
                distances_m=(4.0, 6.0, 8.0), dt_s: float = 0.002, duration_s: float = 0.4,
                c_s_m_s: float = 100.0, poisson_ratio: float = 0.25,
                density_kg_m3: float = 2000.0, extent_m: float | None = None,
                x_extent_m: float | None = None,
                margin_m: float = 4.0, depth_m: float | None = None,
                max_size_factor: float = 4.0, absorbing_beta_s: float = 0.0,
                absorbing_width_m: float | None = None,
                deep_grading_from_m: float | None = None, mass: str = "mixed",
                volumetric: str = "selective", solver: str = "auto",
                load_amplitude_n: float = 1e3, progress=None,
                max_memory_bytes: float | None = 20 * 2**30) -> LambRun:
    """Lamb's problem on the quarter model: Ricker force at the origin, surface v_z.

    Homogeneous undamped half-space, symmetry on x = 0 and y = 0, Lysmer dashpots on the
    other faces; receivers on the y axis (x = 0). The total load ``-F ricker(t)`` is applied
    as F/4 on the quarter model's origin node. ``extent_m``: uniform y range (and x range
    unless ``x_extent_m`` is given; the receivers lie on the y axis, so x may be shorter)."""
    from highfi.lamb import ricker
    from highfi.soil import Layer

    mu = density_kg_m3 * c_s_m_s**2
    E = 2.0 * mu * (1.0 + poisson_ratio)
    soil = Soil("lamb", "Lamb half-space",
                (Layer("half-space", math.inf, E, poisson_ratio, density_kg_m3, 0.0),))
    dist = np.asarray(distances_m, dtype=float)
    extent = float(extent_m if extent_m is not None else dist.max() + 2.0)
    depth = float(depth_m if depth_m is not None else extent)
    x_extent = float(x_extent_m if x_extent_m is not None else extent)
    spec = MeshSpec(f_max_hz=2.5 * peak_frequency_hz, h_m=h_m, x_range_m=(0.0, x_extent),
                    y_max_m=extent, margin_m=margin_m, depth_m=depth, symmetric_x=True,
                    deep_grading_from_m=deep_grading_from_m, max_size_factor=max_size_factor,
                    absorbing_beta_s=absorbing_beta_s, absorbing_width_m=absorbing_width_m)
    require_memory(soil, spec, max_memory_bytes, f"Lamb's problem with h_m = {h_m:g} m")
    t0 = time.perf_counter()
    mesh = build_mesh(soil, spec)
    model = model_from_mesh(mesh, mass=mass, volumetric=volumetric)
    t1 = time.perf_counter()
    system = newmark_system(model, dt_s, solver)
    t2 = time.perf_counter()
    nt = int(round(duration_s / dt_s)) + 1
    t = np.arange(nt) * dt_s
    load = load_amplitude_n * ricker(t, peak_frequency_hz)
    rec = mesh.receiver_nodes(dist, 0.0)
    _, v, _ = point_load_response(system, mesh.node_at(0.0, 0.0, 0.0), -load, dt_s, rec,
                                  component=2, progress=progress)
    t3 = time.perf_counter()
    return LambRun(t, dist, v[2], load, E, poisson_ratio, density_kg_m3, model.n_dofs, h_m,
                   {"assembly": t1 - t0, "factorize": t2 - t1, "steps": t3 - t2,
                    "per_step": (t3 - t2) / nt})
