"""Planar multibody model of a two-axle vehicle crossing a hump (seed 2.1, Fig. 2, Table 1).

The seed's 7-DoF model of the Volvo FL6: longitudinal position (driven at constant speed),
car-body bounce and pitch, front and rear axle bounce, front and rear wheel spin (driven:
rolling without slip). Position and spins are imposed, so 4 dynamic DoF remain:

    q = [z_b, theta, z_f, z_r]   body bounce (m, up), pitch (rad, nose up), axle bounce (m, up)

all measured from static equilibrium, so gravity is balanced by the static forces and
the springs are linear in q. With a = CG distance behind the front axle, b = wheelbase - a:

    m_b z_b''  = -S_f - S_r                 S_i = k_s,i (body_i - z_i) + c_s,i (body_i' - z_i')
    I theta''  = -a S_f + b S_r             body_f = z_b + a theta,  body_r = z_b - b theta
    m_i z_i''  =  S_i + (P_i - P_i,static)  P_i = max(0, P_i,static + k_t,i (w_i - z_i)
                                                      + c_t,i (w_i' - z_i'))

P_i is the contact force of axle i (both wheels), w_i the effective road profile under it
(highfi.tyre): the contact never pulls, so a wheel may leave the ground. Without that
max() the model is linear; ``simulate_linear`` solves it in the frequency domain, as the
reference that shows what the lift-off changes. The longitudinal contact force and the
wheel-spin inertia do not enter the vertical loads at imposed speed.

Assumptions not in the seed (DESIGN.md 3.1), exposed as parameters: wheelbase 5.0 m (the
seed's rear event follows the front one by about 0.6 s at 30 km/h), CG 3.0 m behind the
front axle (front static share 40 %), tyre radius 0.5 m, wheel tracks at +-1.0 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy  # scipy.signal etc. load at first use: 0.6 s less at the app's start
import scipy.fft as sfft
import scipy.linalg as sla

from highfi.blas import one_blas_thread
from highfi.errors import InputError, check_choice, check_range
from highfi.road import Hump
from highfi.tyre import EffectiveProfile, effective_profile, flat_contact_length_m

G = 9.81  # m/s^2

SPEED_RANGE_M_S = (0.5, 40.0)  # 1.8-144 km/h: a quasi-static crawl to motorway speed
TYRE_FACTOR_RANGE = (0.1, 20.0)
# Time integrators of :func:`simulate`: scipy's adaptive DOP853 on the right-hand side, or
# the exact solution of the piecewise-linear model for an input linear over each sub-step
# (first-order hold), mode by mode between contact switches (:func:`_integrate_foh`).
INTEGRATORS = ("dop853", "foh")
# The default from code version 0.4.0 (0.3.0 and earlier: "dop853"): 25 times closer to a
# tight DOP853 run than DOP853 at the production rtol, and 3.7 times faster
# (benchmarks/vehicle_integrator.py); it is what the shipped ducarne2017 set is made with.
DEFAULT_INTEGRATOR = "foh"
FOH_SUBSTEPS_PER_CELL = 8  # foh: the axles move at most 1/8 of the profile's grid a sub-step
_FOH_CHUNK = 4096  # foh: sub-steps propagated at once between two checks of the contact


@dataclass(frozen=True)
class Axle:
    """One axle with its suspension and tyres, values per axle (both wheels together)."""

    mass_kg: float
    suspension_stiffness_n_m: float
    suspension_damping_n_s_m: float
    tyre_stiffness_n_m: float
    tyre_damping_n_s_m: float = 0.0
    tyre_radius_m: float = 0.5


@dataclass(frozen=True)
class Vehicle:
    """A two-axle vehicle: data, so that other vehicles are presets and not code."""

    id: str
    name: str
    body_mass_kg: float
    body_pitch_inertia_kg_m2: float
    wheelbase_m: float
    cg_behind_front_m: float
    front: Axle
    rear: Axle
    wheel_track_y_m: float = 1.0

    def __post_init__(self) -> None:
        check_range("body mass", self.body_mass_kg, 1.0, 1e6, "kg", lo_open=True)
        check_range("wheelbase", self.wheelbase_m, 0.5, 30.0, "m")
        check_range("cg_behind_front", self.cg_behind_front_m, 0.0, self.wheelbase_m, "m",
                    lo_open=True, hi_open=True)

    @property
    def total_mass_kg(self) -> float:
        return self.body_mass_kg + self.front.mass_kg + self.rear.mass_kg

    @property
    def static_axle_loads_n(self) -> tuple[float, float]:
        """(front, rear) static contact force of each axle (N), both wheels together."""
        a, L = self.cg_behind_front_m, self.wheelbase_m
        front = self.body_mass_kg * G * (L - a) / L + self.front.mass_kg * G
        rear = self.body_mass_kg * G * a / L + self.rear.mass_kg * G
        return front, rear

    @property
    def axles(self) -> tuple[Axle, Axle]:
        return self.front, self.rear

    def with_tyre_factor(self, factor: float) -> Vehicle:
        """The same vehicle with both tyre stiffnesses multiplied by ``factor`` (-)."""
        f = check_range("tyre factor", factor, *TYRE_FACTOR_RANGE, "(-, x Table 1 value)")
        return replace(
            self,
            front=replace(self.front, tyre_stiffness_n_m=self.front.tyre_stiffness_n_m * f),
            rear=replace(self.rear, tyre_stiffness_n_m=self.rear.tyre_stiffness_n_m * f),
        )

    def without_damping(self) -> Vehicle:
        return replace(
            self,
            front=replace(self.front, suspension_damping_n_s_m=0.0, tyre_damping_n_s_m=0.0),
            rear=replace(self.rear, suspension_damping_n_s_m=0.0, tyre_damping_n_s_m=0.0),
        )


# Seed Table 1 (from Lombaert 2001); geometry: the DESIGN.md 3.1 assumptions.
VOLVO_FL6 = Vehicle(
    id="volvo-fl6",
    name="Volvo FL6 truck (seed Table 1)",
    body_mass_kg=9000.0,
    body_pitch_inertia_kg_m2=35_000.0,
    wheelbase_m=5.0,
    cg_behind_front_m=3.0,
    front=Axle(400.0, 0.32e6, 10_050.0, 1.50e6),
    rear=Axle(600.0, 0.61e6, 16_000.0, 3.00e6),
)

# Illustrative, NOT sourced: a loaded two-axle city bus of 18 t scaled from the FL6 with
# typical bus geometry (wheelbase 6 m, 35 % front share). Replace with measured data.
CITY_BUS = Vehicle(
    id="city-bus",
    name="Two-axle city bus, 18 t (illustrative values, not sourced)",
    body_mass_kg=16_800.0,
    body_pitch_inertia_kg_m2=120_000.0,
    wheelbase_m=6.0,
    cg_behind_front_m=3.9,
    front=Axle(500.0, 0.50e6, 15_000.0, 1.80e6),
    rear=Axle(700.0, 0.90e6, 25_000.0, 3.60e6),
)

PRESETS: dict[str, Vehicle] = {v.id: v for v in (VOLVO_FL6, CITY_BUS)}


def get_vehicle(vehicle_id: str) -> Vehicle:
    if vehicle_id not in PRESETS:
        raise InputError(
            f"vehicle = {vehicle_id!r} is not known; allowed values: {', '.join(PRESETS)}"
        )
    return PRESETS[vehicle_id]


@dataclass(frozen=True)
class AxleLoads:
    """Contact forces and positions of each axle on a uniform time grid.

    ``t_s`` (nt,) s from 0; ``x_m`` (n_axles, nt) contact position along the road (m),
    front axle first; ``force_n`` (n_axles, nt) vertical contact force per axle, both
    wheels together (N, pressing down; >= 0 except from :func:`simulate_linear`); ``q``
    (4, nt) the dynamic DoF [z_b (m), theta (rad), z_f (m), z_r (m)] from static
    equilibrium; ``road_m`` (n_axles, nt) the effective profile under each axle (m).
    """

    t_s: np.ndarray
    x_m: np.ndarray
    force_n: np.ndarray
    axle_names: tuple[str, ...]
    wheel_track_y_m: float
    q: np.ndarray
    road_m: np.ndarray

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])


def mass_matrix(v: Vehicle) -> np.ndarray:
    return np.diag([v.body_mass_kg, v.body_pitch_inertia_kg_m2, v.front.mass_kg, v.rear.mass_kg])


def _rhs_factory(v: Vehicle, prof: tuple[EffectiveProfile, EffectiveProfile], speed: float,
                 x0_front: float):
    """Right-hand side of the equations of motion and the contact forces, both usable on
    one state (rhs) or vectorised over many (forces)."""
    m_b, inertia = v.body_mass_kg, v.body_pitch_inertia_kg_m2
    a = v.cg_behind_front_m
    b = v.wheelbase_m - a
    p_static = v.static_axle_loads_n
    arms = (a, -b)
    offsets = (0.0, -v.wheelbase_m)
    masses = (v.front.mass_kg, v.rear.mass_kg)

    def forces(t, y):
        """Suspension forces S_i and contact forces P_i (N) for t scalar or (nt,)."""
        z_b, th, dz_b, dth = y[0], y[1], y[4], y[5]
        susp, tyre = [], []
        for i, axle in enumerate(v.axles):
            z, dz = y[2 + i], y[6 + i]
            x = x0_front + offsets[i] + speed * t
            w = np.interp(x, prof[i].x_m, prof[i].w_m, left=0.0, right=0.0)
            dw = np.interp(x, prof[i].x_m, prof[i].dw_dx, left=0.0, right=0.0) * speed
            susp.append(axle.suspension_stiffness_n_m * (z_b + arms[i] * th - z)
                        + axle.suspension_damping_n_s_m * (dz_b + arms[i] * dth - dz))
            p = (p_static[i] + axle.tyre_stiffness_n_m * (w - z)
                 + axle.tyre_damping_n_s_m * (dw - dz))
            tyre.append(np.maximum(p, 0.0))
        return susp, tyre

    # Scalar fast path for the integrator: plain floats, and direct indexing of the
    # uniform profile grid instead of np.interp (the integrator calls this ~10^4 times).
    grids = []
    for i in range(2):
        xg, wg, sg = prof[i].x_m, prof[i].w_m, prof[i].dw_dx
        grids.append((float(xg[0]), float(xg[1] - xg[0]), len(xg), wg.tolist(), sg.tolist()))
    k_s = [ax.suspension_stiffness_n_m for ax in v.axles]
    c_s = [ax.suspension_damping_n_s_m for ax in v.axles]
    k_t = [ax.tyre_stiffness_n_m for ax in v.axles]
    c_t = [ax.tyre_damping_n_s_m for ax in v.axles]

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        z_b, th, z_f, z_r, dz_b, dth, dz_f, dz_r = y.tolist()
        s, p = [0.0, 0.0], [0.0, 0.0]
        for i, (z, dz) in enumerate(((z_f, dz_f), (z_r, dz_r))):
            x0g, dxg, ng, wg, sg = grids[i]
            u = (x0_front + offsets[i] + speed * t - x0g) / dxg
            j = int(math.floor(u))
            if 0 <= j < ng - 1:
                f = u - j
                w = wg[j] + f * (wg[j + 1] - wg[j])
                dw = (sg[j] + f * (sg[j + 1] - sg[j])) * speed
            else:
                w = dw = 0.0
            s[i] = k_s[i] * (z_b + arms[i] * th - z) + c_s[i] * (dz_b + arms[i] * dth - dz)
            p[i] = max(p_static[i] + k_t[i] * (w - z) + c_t[i] * (dw - dz), 0.0)
        return np.array([
            dz_b, dth, dz_f, dz_r,
            (-s[0] - s[1]) / m_b,
            (-a * s[0] + b * s[1]) / inertia,
            (s[0] + p[0] - p_static[0]) / masses[0],
            (s[1] + p[1] - p_static[1]) / masses[1],
        ])

    return rhs, forces


def _segments(t_end: float, profiles, x0_front: float, wheelbase: float, speed: float):
    """Split [0, t_end] into (t_a, t_b, on_obstacle) pieces by when an axle is on its
    effective profile's support (with a small margin)."""
    intervals = []
    for prof, offset in zip(profiles, (0.0, -wheelbase), strict=True):
        lo, hi = prof.x_m[0], prof.x_m[-1]
        intervals.append(((lo - x0_front - offset) / speed, (hi - x0_front - offset) / speed))
    intervals.sort()
    merged: list[list[float]] = []
    for a, b in intervals:
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    cuts, t = [], 0.0
    for a, b in merged:
        a, b = max(a, 0.0), min(b, t_end)
        if b <= a:
            continue
        if a > t:
            cuts.append((t, a, False))
        cuts.append((a, b, True))
        t = b
    if t < t_end:
        cuts.append((t, t_end, False))
    return cuts


def _crossing(vehicle: Vehicle, hump: Hump, speed_m_s: float, tyre_factor: float,
              contact: str, duration_s: float, dt_s: float, front_at_hump_s: float):
    """Checked set-up shared by :func:`simulate` and :func:`simulate_linear`: (vehicle with
    the tyre factor, effective profile of each axle, speed, front-axle x at t = 0, output
    times, their step)."""
    speed = check_range("speed", speed_m_s, *SPEED_RANGE_M_S, "m/s")
    duration = check_range("duration", duration_s, 0.05, 120.0, "s")
    dt = check_range("dt", dt_s, 1e-5, 0.05, "s")
    t_hump = check_range("front_at_hump", front_at_hump_s, -1e3, 1e3, "s")
    v = vehicle.with_tyre_factor(tyre_factor)
    profiles = tuple(
        effective_profile(hump, axle.tyre_radius_m, p / axle.tyre_stiffness_n_m, contact)
        for axle, p in zip(v.axles, v.static_axle_loads_n, strict=True)
    )
    t = np.arange(int(round(duration / dt)) + 1) * dt
    return v, profiles, speed, -speed * t_hump, t, dt


def _mode_matrices(v: Vehicle, in_contact: tuple[bool, bool]):
    """A (8, 8), B (8, 5) of y' = A y + B u, y = [q, q'], u = [w_f, w_r, w_f', w_r', 1],
    while the axles with ``in_contact[i]`` touch the road and the others fly (their contact
    force is zero: P_i - P_i,static = -P_i,static, the last column of B)."""
    m, c, k, b_k, b_c = _linear_matrices(v)
    g = np.zeros(4)
    for i, axle in enumerate(v.axles):
        if not in_contact[i]:
            k[2 + i, 2 + i] -= axle.tyre_stiffness_n_m
            c[2 + i, 2 + i] -= axle.tyre_damping_n_s_m
            b_k[2 + i, i] = b_c[2 + i, i] = 0.0
            g[2 + i] = -v.static_axle_loads_n[i]
    m_inv = np.diag(1.0 / np.diag(m))
    a = np.zeros((8, 8))
    a[:4, 4:] = np.eye(4)
    a[4:, :4] = -m_inv @ k
    a[4:, 4:] = -m_inv @ c
    b = np.zeros((8, 5))
    b[4:, 0:2] = m_inv @ b_k
    b[4:, 2:4] = m_inv @ b_c
    b[4:, 4] = m_inv @ g
    return a, b


def _foh_step(a: np.ndarray, b: np.ndarray, h: float):
    """(Phi, G0, G1) with y(h) = Phi y(0) + G0 u(0) + G1 u(h), exact for y' = A y + B u
    and u linear over [0, h] (one matrix exponential of the augmented system)."""
    n, r = b.shape
    aug = np.zeros((n + 2 * r, n + 2 * r))
    aug[:n, :n] = a * h
    aug[:n, n:n + r] = b * h
    aug[n:n + r, n + r:] = np.eye(r)
    e = sla.expm(aug)
    return e[:n, :n], e[:n, n:n + r] - e[:n, n + r:], e[:n, n + r:]


def _linear_recurrence(phi_schur, y0: np.ndarray, f: np.ndarray) -> np.ndarray:
    """y_{j+1} = Phi y_j + f_j for j = 0..n-1: the states y_1..y_n (n, 8).

    ``phi_schur`` = (T, Z), the complex Schur form Phi = Z T Z^H: the triangular recurrence
    is solved one component at a time from the last, each a first-order filter (lfilter);
    exact also where Phi is defective (a flying wheel leaves a rigid-body mode)."""
    t_mat, z = phi_schur
    ft = (f @ z.conj()).T  # (8, n): Z^H f_j
    d, n = ft.shape
    eta = np.empty((d, n + 1), dtype=complex)  # eta_0..eta_n, one row per component
    eta[:, 0] = z.conj().T @ y0
    for i in range(d - 1, -1, -1):
        x = ft[i] + t_mat[i, i + 1:] @ eta[i + 1:, :-1]  # coupling to the rows solved
        lam = t_mat[i, i]
        eta[i, 1:] = scipy.signal.lfilter([1.0], [1.0, -lam], x, zi=[lam * eta[i, 0]])[0]
    return (z @ eta[:, 1:]).real.T


def _integrate_foh(v: Vehicle, profiles, speed: float, x0_front: float, t: np.ndarray,
                   y0: np.ndarray) -> np.ndarray:
    """The states (8, nt) at the times ``t`` (uniform from 0): the exact solution of the
    piecewise-linear model for the profile input sampled every sub-step and linear in
    between, switching the contact mode where an axle's contact force crosses zero.

    While an axle is on its profile, the output step dt is cut into n sub-steps so that the
    axles move at most 1/``FOH_SUBSTEPS_PER_CELL`` of the profile grid in one (the input's
    sampling error is O(h^2); 1/8 puts it below that of the DOP853 run). On the flat road
    the input is constant and one step is dt. A chunk of steps is propagated in the current
    mode at once; at the first step where a contact force has the wrong sign, the crossing
    is placed by linear interpolation of that force within the step, the state is
    propagated exactly to it, and the rest of the step is done in the new mode."""
    dt = float(t[1] - t[0])
    dx = min(float(p.x_m[1] - p.x_m[0]) for p in profiles)
    n_sub = max(1, math.ceil(dt * speed * FOH_SUBSTEPS_PER_CELL / dx))
    offsets = (0.0, -v.wheelbase_m)
    # output step j (t_j -> t_j+1) is "on the obstacle" if an axle is on its profile in it
    on = np.zeros(t.size - 1, dtype=bool)
    for prof, offset in zip(profiles, offsets, strict=True):
        x = x0_front + offset + speed * t
        on |= (x[1:] >= prof.x_m[0]) & (x[:-1] <= prof.x_m[-1])
    cuts = np.flatnonzero(np.diff(on.astype(np.int8))) + 1
    runs = np.split(np.arange(t.size - 1), cuts)
    p_static = np.asarray(v.static_axle_loads_n)
    k_t = np.array([ax.tyre_stiffness_n_m for ax in v.axles])
    c_t = np.array([ax.tyre_damping_n_s_m for ax in v.axles])

    def law(y, uu):
        """The contact force before the max(0, .) of each axle, (..., 2) N."""
        return p_static + k_t * (uu[..., 0:2] - y[..., 2:4]) + c_t * (uu[..., 2:4] - y[..., 6:8])

    systems: dict = {}
    steps: dict = {}

    def step_of(mode, h):
        if mode not in systems:
            systems[mode] = _mode_matrices(v, mode)
        if (mode, h) not in steps:
            phi, g0, g1 = _foh_step(*systems[mode], h)
            steps[mode, h] = (g0, g1, sla.schur(phi, output="complex"))
        return steps[mode, h]

    y_out = np.empty((t.size, 8))
    y_out[0] = y = np.asarray(y0, dtype=float)
    for run in runs:
        m = n_sub if on[run[0]] else 1
        h = dt / m
        tau = t[run[0]] + np.arange(run.size * m + 1) * h
        u = np.zeros((tau.size, 5))
        u[:, 4] = 1.0
        if m > 1:
            for i, offset in enumerate(offsets):
                x = x0_front + offset + speed * tau
                u[:, i] = np.interp(x, profiles[i].x_m, profiles[i].w_m, left=0.0, right=0.0)
                u[:, 2 + i] = speed * np.interp(x, profiles[i].x_m, profiles[i].dw_dx,
                                                left=0.0, right=0.0)
        ys = np.empty((tau.size, 8))
        ys[0] = y
        k, n = 0, tau.size
        mode = tuple(bool(e > 0) for e in law(y, u[0]))
        while k < n - 1:
            g0, g1, schur = step_of(mode, h)
            stop = min(n - 1, k + _FOH_CHUNK)
            chunk = _linear_recurrence(schur, ys[k], u[k:stop] @ g0.T + u[k + 1:stop + 1] @ g1.T)
            e = law(chunk, u[k + 1:stop + 1])
            wrong = np.flatnonzero(((e > 0) != np.array(mode)).any(axis=1))
            if wrong.size == 0:
                ys[k + 1:stop + 1] = chunk
                k = stop
                continue
            s = int(wrong[0])  # step k + s -> k + s + 1 crosses a switch
            ys[k + 1:k + 1 + s] = chunk[:s]
            k += s
            e0, e1 = law(ys[k], u[k]), e[s]
            frac = [(e0[i] / (e0[i] - e1[i]), i) for i in range(2)
                    if (e1[i] > 0) != mode[i] and e0[i] != e1[i]]
            r, i = min(frac) if frac else (1.0, 0)
            r = min(max(r, 0.0), 1.0) * h
            u_r = u[k] + (u[k + 1] - u[k]) * (r / h)
            ya = ys[k]
            if r > 0.0:
                phi_r, g0_r, g1_r = _foh_step(*systems[mode], r)
                ya = phi_r @ ya + g0_r @ u[k] + g1_r @ u_r
            mode = (not mode[0], mode[1]) if i == 0 else (mode[0], not mode[1])
            if mode not in systems:
                systems[mode] = _mode_matrices(v, mode)
            phi_n, g0_n, g1_n = _foh_step(*systems[mode], h - r)
            k += 1
            ys[k] = phi_n @ ya + g0_n @ u_r + g1_n @ u[k]
            mode = tuple(bool(e > 0) for e in law(ys[k], u[k]))
        y_out[run + 1] = ys[m::m]
        y = ys[-1]
    return y_out.T


@one_blas_thread
def simulate(
    vehicle: Vehicle,
    hump: Hump,
    speed_m_s: float,
    *,
    tyre_factor: float = 1.0,
    contact: str = "radial",
    duration_s: float = 5.0,
    dt_s: float = 0.005,
    front_at_hump_s: float = 1.0,
    q0: np.ndarray | None = None,
    rtol: float | None = None,
    integrator: str = DEFAULT_INTEGRATOR,
) -> AxleLoads:
    """Drive ``vehicle`` over ``hump`` at constant ``speed_m_s`` and return its axle loads.

    The front axle passes the hump centre (x = 0) at ``front_at_hump_s``; the vehicle starts
    in static equilibrium (or from the state ``q0`` = [q, dq/dt], 8 values) and the output
    is sampled every ``dt_s`` over ``duration_s``. The tyre stiffness is multiplied by
    ``tyre_factor``; ``contact`` is "radial" (enveloping) or "point".

    ``integrator``: "foh" (the default from code version 0.4.0: the exact solution of the
    piecewise-linear model for the profile sampled every sub-step, :func:`_integrate_foh`;
    it takes no ``rtol``) or "dop853" (scipy's adaptive Runge-Kutta to ``rtol``, 1e-5 if
    None, the default up to 0.3.0). Against DOP853 at rtol 1e-11, foh's contact forces are
    within 2e-4 of the static load and DOP853's at rtol 1e-5 within 4e-3, and foh is about
    3.7 times faster (benchmarks/vehicle_integrator.py).
    """
    integrator = check_choice("integrator", integrator, INTEGRATORS)
    if rtol is not None and integrator != "dop853":
        raise InputError(f"rtol = {rtol:g} is a tolerance of the dop853 integrator; "
                         f"integrator = {integrator!r} is exact for its sub-steps and takes "
                         "none (pass integrator='dop853' for a tolerance-controlled run)")
    rtol = 1e-5 if rtol is None else float(rtol)
    v, profiles, speed, x0_front, t, dt = _crossing(vehicle, hump, speed_m_s, tyre_factor,
                                                    contact, duration_s, dt_s, front_at_hump_s)
    statics = v.static_axle_loads_n
    rhs, forces = _rhs_factory(v, profiles, speed, x0_front)
    n = t.size
    y0 = np.zeros(8) if q0 is None else np.asarray(q0, dtype=float)
    if y0.shape != (8,):
        raise InputError(f"q0 must have 8 values ([q, dq/dt]); got shape {y0.shape}")
    if integrator == "foh":
        y = _integrate_foh(v, profiles, speed, x0_front, t, y0)
        return _axle_loads(v, profiles, speed, x0_front, t, y, forces)
    # The road input is only piecewise smooth: while an axle is on the obstacle the step is
    # bounded by the time the tyre takes to cross a tenth of its contact patch, so that no
    # profile feature is stepped over; on the flat road the motion is a free vibration.
    contact_len = min(flat_contact_length_m(a.tyre_radius_m, p / a.tyre_stiffness_n_m)
                      for a, p in zip(v.axles, statics, strict=True))
    fine_step = max(min(dt, 0.1 * max(contact_len, 0.01) / speed), 1e-5)
    y = np.empty((8, n))
    y_start = y0
    for t_a, t_b, on_obstacle in _segments(t[-1], profiles, x0_front, v.wheelbase_m, speed):
        sol = scipy.integrate.solve_ivp(rhs, (t_a, t_b), y_start, method="DOP853", rtol=rtol,
                                        atol=1e-10, max_step=fine_step if on_obstacle
                                        else np.inf, dense_output=True)
        if not sol.success:  # pragma: no cover - the ODE is smooth between profile kinks
            raise RuntimeError(f"vehicle integration failed: {sol.message}")
        k = (t >= t_a) & (t <= t_b)
        if k.any():  # a short segment may fall between two output samples
            y[:, k] = sol.sol(t[k])
        y_start = sol.y[:, -1]
    return _axle_loads(v, profiles, speed, x0_front, t, y, forces)


def _axle_loads(v: Vehicle, profiles, speed: float, x0_front: float, t: np.ndarray,
                y: np.ndarray, forces) -> AxleLoads:
    """The axle loads of the states ``y`` (8, nt) at the times ``t``."""
    force = np.vstack(forces(t, y)[1])
    x = np.vstack([x0_front + speed * t, x0_front - v.wheelbase_m + speed * t])
    road = np.vstack([profiles[i].height(x[i]) for i in range(2)])
    return AxleLoads(t, x, force, ("front", "rear"), v.wheel_track_y_m, y[:4], road)


def _linear_matrices(v: Vehicle):
    """M, C, K of the 4 DoF with both tyres in contact, and the road-input matrices B_k,
    B_c (4, 2): M q'' + C q' + K q = B_k w + B_c w' (w: effective profile under each axle)."""
    a = v.cg_behind_front_m
    arms = (a, a - v.wheelbase_m)
    k = np.zeros((4, 4))
    c = np.zeros((4, 4))
    b_k = np.zeros((4, 2))
    b_c = np.zeros((4, 2))
    for i, axle in enumerate(v.axles):
        e = np.zeros(4)
        e[[0, 1, 2 + i]] = 1.0, arms[i], -1.0  # suspension stretch = e . q
        k += axle.suspension_stiffness_n_m * np.outer(e, e)
        c += axle.suspension_damping_n_s_m * np.outer(e, e)
        k[2 + i, 2 + i] += axle.tyre_stiffness_n_m
        c[2 + i, 2 + i] += axle.tyre_damping_n_s_m
        b_k[2 + i, i] = axle.tyre_stiffness_n_m
        b_c[2 + i, i] = axle.tyre_damping_n_s_m
    return mass_matrix(v), c, k, b_k, b_c


def frequency_response(vehicle: Vehicle, omega_rad_s) -> tuple[np.ndarray, np.ndarray]:
    """Linear (both tyres always in contact) response to the effective profile.

    Returns ``(q_per_w, p_per_w)`` at the angular frequencies ``omega_rad_s`` (nw,):
    ``q_per_w[k, :, j]`` the DoF (4) per unit profile height under axle j (m/m, rad/m) and
    ``p_per_w[k, i, j]`` the dynamic contact force of axle i per unit profile height under
    axle j (N/m), P_i - P_i,static = (k_t,i + i w c_t,i) (w_i - z_i).
    """
    w = np.atleast_1d(np.asarray(omega_rad_s, dtype=float))
    m, c, k, b_k, b_c = _linear_matrices(vehicle)
    dyn = -(w**2)[:, None, None] * m + 1j * w[:, None, None] * c + k
    q = np.linalg.solve(dyn, b_k + 1j * w[:, None, None] * b_c)
    k_t = np.array([a.tyre_stiffness_n_m for a in vehicle.axles])
    c_t = np.array([a.tyre_damping_n_s_m for a in vehicle.axles])
    p = (k_t + 1j * w[:, None] * c_t)[:, :, None] * (np.eye(2) - q[:, 2:4, :])
    return q, p


@one_blas_thread
def simulate_linear(
    vehicle: Vehicle,
    hump: Hump,
    speed_m_s: float,
    *,
    tyre_factor: float = 1.0,
    contact: str = "radial",
    duration_s: float = 5.0,
    dt_s: float = 0.005,
    front_at_hump_s: float = 1.0,
) -> AxleLoads:
    """:func:`simulate` with the contact allowed to pull: the linear model, solved in the
    frequency domain (:func:`frequency_response`) from rest in static equilibrium.

    Equal to :func:`simulate` while both wheels keep contact; where ``simulate`` lifts a
    wheel off, the forces here go negative. The reference the non-linearity is measured
    against. The input is zero-padded to at least 4 times the record (and 20 s), so what
    the periodic transform wraps around is the motion left after that long.
    """
    v, profiles, speed, x0_front, t, dt = _crossing(vehicle, hump, speed_m_s, tyre_factor,
                                                    contact, duration_s, dt_s, front_at_hump_s)
    x = np.vstack([x0_front + speed * t, x0_front - v.wheelbase_m + speed * t])
    road = np.vstack([profiles[i].height(x[i]) for i in range(2)])
    n_fft = sfft.next_fast_len(max(4 * t.size, int(20.0 / dt)), real=True)
    omega = 2 * np.pi * np.fft.rfftfreq(n_fft, dt)
    q_w, p_w = frequency_response(v, omega)
    road_hat = sfft.rfft(road, n=n_fft, axis=-1)
    q = sfft.irfft(np.einsum("kdj,jk->dk", q_w, road_hat), n=n_fft, axis=-1)[:, :t.size]
    dp = sfft.irfft(np.einsum("kij,jk->ik", p_w, road_hat), n=n_fft, axis=-1)[:, :t.size]
    force = np.asarray(v.static_axle_loads_n)[:, None] + dp
    return AxleLoads(t, x, force, ("front", "rear"), v.wheel_track_y_m, q, road)


def mechanical_energy_j(vehicle: Vehicle, q: np.ndarray, dq: np.ndarray,
                        road: np.ndarray | None = None) -> np.ndarray:
    """Kinetic + elastic energy (J) of the deviation from static equilibrium.

    ``q``, ``dq`` of shape (4, nt); ``road`` the effective profile under each axle (2, nt),
    zero by default. Valid while both tyres keep contact.
    """
    v = vehicle
    a = v.cg_behind_front_m
    b = v.wheelbase_m - a
    w = np.zeros((2, q.shape[1])) if road is None else road
    kin = 0.5 * (mass_matrix(v).diagonal()[:, None] * dq**2).sum(axis=0)
    s_f = q[0] + a * q[1] - q[2]
    s_r = q[0] - b * q[1] - q[3]
    el = 0.5 * (v.front.suspension_stiffness_n_m * s_f**2 + v.rear.suspension_stiffness_n_m * s_r**2
                + v.front.tyre_stiffness_n_m * (q[2] - w[0]) ** 2
                + v.rear.tyre_stiffness_n_m * (q[3] - w[1]) ** 2)
    return kin + el


def linearised_frequencies_hz(vehicle: Vehicle, eps: float = 1e-6) -> np.ndarray:
    """Undamped natural frequencies (Hz, ascending) from the Jacobian of the model's own
    equations of motion on a flat road (numerical linearisation, not a hand-built matrix)."""
    v = vehicle.without_damping()
    flat = tuple(
        EffectiveProfile(np.array([-1e9, 1e9]), np.zeros(2), np.zeros(2), "point") for _ in range(2)
    )
    rhs, _ = _rhs_factory(v, flat, 1.0, 0.0)
    jac = np.empty((4, 4))
    for j in range(4):
        y = np.zeros(8)
        y[j] = eps
        jac[:, j] = (rhs(0.0, y)[4:] - rhs(0.0, -y)[4:]) / (2 * eps)
    eig = np.linalg.eigvals(-jac)
    return np.sort(np.sqrt(np.abs(eig.real))) / (2 * math.pi)


def damped_modes(vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Damped natural angular frequencies (rad/s, ascending) and decay rates (1/s) of the
    linear model with both tyres in contact: the roots lambda = -decay + i omega of
    det(lambda^2 M + lambda C + K) = 0 with omega > 0, one per degree of freedom (body
    bounce and pitch, front and rear wheel hop for the 4-DoF truck). A free oscillation of
    mode k goes as exp(-decay_k t) cos(omega_k t)."""
    m, c, k, _, _ = _linear_matrices(vehicle)
    n = len(m)
    state = np.block([[np.zeros((n, n)), np.eye(n)],
                      [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    lam = np.linalg.eigvals(state)
    lam = lam[lam.imag > 0]
    if len(lam) != n:
        raise ValueError(f"vehicle {vehicle.id!r}: {n - len(lam)} of its {n} modes are "
                         "overdamped; the modal description needs oscillating modes")
    lam = lam[np.argsort(lam.imag)]
    return lam.imag.copy(), -lam.real
