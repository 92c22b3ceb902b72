"""Batched (Warp, float32) dynamics of the 5-DoF exoskeleton: the twin of :mod:`.dynamics` for N worlds.

Public device interface (``@wp.func``, callable from other modules' kernels):

* ``exo_mass_matrix(p, q) -> mat55``            M(q), CRBA + armature
* ``exo_coriolis_matrix(p, q, qd) -> mat55``    C(q, q̇), Ṁ − 2C skew-symmetric
* ``exo_gravity(p, q) -> vec5``                 g(q), RNEA at rest
* ``exo_bias(p, q, qd) -> vec5``                C q̇ + g (RNEA)
* ``exo_inverse_dynamics(p, q, qd, qdd) -> vec5``  M q̈ + C q̇ + g (RNEA)
* ``exo_friction(p, qd_sea: vec3) -> vec3``     τ̂_f of the SEA joints
* ``exo_forward_dynamics(p, q, qd, th, thd, u, tau_e, tau_f) -> (vec5 q̈, vec3 θ̈)``  eqs. (jointsys), (seasys)
* ``exo_step(p, q, qd, th, thd, u, tau_e, tau_f, dt, method, model_friction) -> (q, qd, th, thd)``
* ``exo_energy(p, q, qd, th, thd) -> float``    stored energy (kinetic + springs + gravity)
* ``exo_solve(M, b) -> vec5``                   M⁻¹ b by Cholesky (M SPD)

``p`` is an :class:`ExoParamsWarp` built on the host by :func:`params_to_warp`. Formulas and frames are those
documented in :mod:`.dynamics` (float64 numpy); tests compare the two on the same inputs. Host side:
:class:`ExoBatch` holds N worlds' state and steps them with :func:`exo_step_kernel`.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .model import ExoParams

vec3 = wp.vec3  # 3-vector, float32
vec4 = wp.types.vector(4, wp.float32)
vec5 = wp.types.vector(5, wp.float32)
vec6 = wp.types.vector(6, wp.float32)
mat33 = wp.mat33
mat53 = wp.types.matrix((5, 3), wp.float32)  # one vec3 row per link
mat56 = wp.types.matrix((5, 6), wp.float32)  # one symmetric 3×3 (xx yy zz xy xz yz) row per link
mat55 = wp.types.matrix((5, 5), wp.float32)

SEMI_IMPLICIT = wp.constant(0)
RK4 = wp.constant(1)
METHOD_IDS = {"semi_implicit": 0, "rk4": 1}

wp.set_module_options({"enable_backward": False})


@wp.struct
class ExoParamsWarp:
    """Device copy of :class:`~.model.ExoParams` (float32); link k = body of joint J(k+1)."""

    R0: wp.array(dtype=wp.mat33)  # [5] parent → link rotation at q = 0
    p0: wp.array(dtype=wp.vec3)  # [5] link origin in the parent frame
    axis: wp.array(dtype=wp.vec3)  # [5] joint axis, link frame
    mass: wp.array(dtype=wp.float32)  # [5]
    com: wp.array(dtype=wp.vec3)  # [5] com, link frame
    inertia: wp.array(dtype=wp.mat33)  # [5] inertia about the com, link frame
    armature: vec5
    gravity: wp.vec3  # base frame
    K: wp.vec3  # SEA stiffness J3..J5
    B: wp.vec3  # SEA motor inertia J3..J5
    fric: wp.array(dtype=wp.vec4)  # [3] c0..c3 of tau_hat_f
    fric_smooth: wp.float32
    torque_limit: vec5


def params_to_warp(params: ExoParams, device=None) -> ExoParamsWarp:
    """Host helper: an :class:`ExoParamsWarp` on ``device`` (default: Warp's default device)."""
    f32 = np.float32
    p = ExoParamsWarp()
    p.R0 = wp.array(params.R0.astype(f32), dtype=wp.mat33, device=device)
    p.p0 = wp.array(params.p0.astype(f32), dtype=wp.vec3, device=device)
    p.axis = wp.array(params.axis.astype(f32), dtype=wp.vec3, device=device)
    p.mass = wp.array(params.mass.astype(f32), dtype=wp.float32, device=device)
    p.com = wp.array(params.com.astype(f32), dtype=wp.vec3, device=device)
    p.inertia = wp.array(params.inertia.astype(f32), dtype=wp.mat33, device=device)
    p.armature = vec5(*params.armature.astype(f32))
    p.gravity = wp.vec3(*params.gravity.astype(f32))
    p.K = wp.vec3(*params.K.astype(f32))
    p.B = wp.vec3(*params.B.astype(f32))
    p.fric = wp.array(params.friction_coeffs.astype(f32), dtype=wp.vec4, device=device)
    p.fric_smooth = f32(params.friction_smoothing)
    p.torque_limit = vec5(*params.torque_limit.astype(f32))
    return p


@wp.func
def _sym6(a: wp.mat33) -> vec6:
    return vec6(a[0, 0], a[1, 1], a[2, 2], a[0, 1], a[0, 2], a[1, 2])


@wp.func
def _mat_sym6(v: vec6) -> wp.mat33:
    return wp.mat33(v[0], v[3], v[4], v[3], v[1], v[5], v[4], v[5], v[2])


@wp.func
def _exo_fk(p: ExoParamsWarp, q: vec5):
    """Base-frame joint origins O, joint axes Z, coms X (rows of mat53) and com inertias (rows of mat56)."""
    R = wp.identity(n=3, dtype=wp.float32)
    o = wp.vec3(0.0)
    O = mat53()
    Z = mat53()
    X = mat53()
    I6 = mat56()
    for k in range(5):
        o = o + R @ p.p0[k]
        R = R @ p.R0[k] @ wp.quat_to_matrix(wp.quat_from_axis_angle(p.axis[k], q[k]))
        O[k] = o
        Z[k] = R @ p.axis[k]
        X[k] = o + R @ p.com[k]
        I6[k] = _sym6(R @ p.inertia[k] @ wp.transpose(R))
    return O, Z, X, I6


@wp.func
def exo_mass_matrix(p: ExoParamsWarp, q: vec5) -> mat55:
    """M(q) [5×5] by CRBA with composite inertias about the base origin, plus the J1/J2 armature."""
    O, Z, X, I6 = _exo_fk(p, q)
    M = mat55()
    mc = float(0.0)
    hc = wp.vec3(0.0)
    Ic = wp.mat33(0.0)
    eye = wp.identity(n=3, dtype=wp.float32)
    for jj in range(5):
        j = 4 - jj
        m = p.mass[j]
        x = X[j]
        mc = mc + m
        hc = hc + m * x
        Ic = Ic + _mat_sym6(I6[j]) + m * (wp.dot(x, x) * eye - wp.outer(x, x))
        z = Z[j]
        v = wp.cross(O[j], z)
        L = mc * v + wp.cross(z, hc)
        H = Ic @ z + wp.cross(hc, v)
        for i in range(5):
            if i <= j:
                mij = wp.dot(Z[i], H) + wp.dot(wp.cross(O[i], Z[i]), L)
                M[i, j] = mij
                M[j, i] = mij
    for i in range(5):
        M[i, i] = M[i, i] + p.armature[i]
    return M


@wp.func
def _exo_rnea(p: ExoParamsWarp, q: vec5, qd: vec5, qdd: vec5, gscale: float) -> vec5:
    """Recursive Newton–Euler in the base frame: M q̈ + C q̇ + gscale·g."""
    O, Z, X, I6 = _exo_fk(p, q)
    w = wp.vec3(0.0)
    wd = wp.vec3(0.0)
    a_o = -gscale * p.gravity
    o_prev = wp.vec3(0.0)
    F = mat53()
    N = mat53()
    for k in range(5):
        r = O[k] - o_prev
        a_o = a_o + wp.cross(wd, r) + wp.cross(w, wp.cross(w, r))
        z = Z[k]
        wd = wd + z * qdd[k] + wp.cross(w, z) * qd[k]
        w = w + z * qd[k]
        c = X[k] - O[k]
        a_c = a_o + wp.cross(wd, c) + wp.cross(w, wp.cross(w, c))
        Iw = _mat_sym6(I6[k])
        F[k] = p.mass[k] * a_c
        N[k] = Iw @ wd + wp.cross(w, Iw @ w)
        o_prev = O[k]
    tau = vec5()
    Fs = wp.vec3(0.0)
    N0 = wp.vec3(0.0)
    for jj in range(5):
        j = 4 - jj
        Fs = Fs + F[j]
        N0 = N0 + N[j] + wp.cross(X[j], F[j])
        tau[j] = wp.dot(Z[j], N0 - wp.cross(O[j], Fs)) + p.armature[j] * qdd[j]
    return tau


@wp.func
def exo_inverse_dynamics(p: ExoParamsWarp, q: vec5, qd: vec5, qdd: vec5) -> vec5:
    """M(q) q̈ + C(q, q̇) q̇ + g(q) (RNEA)."""
    return _exo_rnea(p, q, qd, qdd, 1.0)


@wp.func
def exo_bias(p: ExoParamsWarp, q: vec5, qd: vec5) -> vec5:
    """C(q, q̇) q̇ + g(q) (RNEA; MuJoCo's qfrc_bias)."""
    return _exo_rnea(p, q, qd, vec5(), 1.0)


@wp.func
def exo_gravity(p: ExoParamsWarp, q: vec5) -> vec5:
    """g(q): joint torque that holds the chain against gravity."""
    return _exo_rnea(p, q, vec5(), vec5(), 1.0)


@wp.func
def exo_coriolis_matrix(p: ExoParamsWarp, q: vec5, qd: vec5) -> mat55:
    """C(q, q̇) = Σₖ mₖJᵥₖᵀJ̇ᵥₖ + J_ωₖᵀ(IₖJ̇_ωₖ + [ωₖ]ₓIₖJ_ωₖ): C q̇ = RNEA's velocity term, Ṁ − 2C skew."""
    O, Z, X, I6 = _exo_fk(p, q)
    W = mat53()
    OD = mat53()
    w = wp.vec3(0.0)
    od = wp.vec3(0.0)
    o_prev = wp.vec3(0.0)
    for k in range(5):
        od = od + wp.cross(w, O[k] - o_prev)
        w = w + Z[k] * qd[k]
        W[k] = w
        OD[k] = od
        o_prev = O[k]
    C = mat55()
    for k in range(5):
        Iw = _mat_sym6(I6[k])
        x = X[k]
        wk = W[k]
        xd = OD[k] + wp.cross(wk, x - O[k])
        JV = mat53()
        JVD = mat53()
        JWT = mat53()  # rows: I ż_j + ω × (I z_j)
        for j in range(5):
            if j <= k:
                z = Z[j]
                zd = wp.cross(W[j], z)
                JV[j] = wp.cross(z, x - O[j])
                JVD[j] = wp.cross(zd, x - O[j]) + wp.cross(z, xd - OD[j])
                JWT[j] = Iw @ zd + wp.cross(wk, Iw @ z)
        for i in range(5):
            if i <= k:
                for j in range(5):
                    if j <= k:
                        C[i, j] = C[i, j] + p.mass[k] * wp.dot(JV[i], JVD[j]) + wp.dot(Z[i], JWT[j])
    return C


@wp.func
def exo_solve(M: mat55, b: vec5) -> vec5:
    """x = M⁻¹ b for symmetric positive-definite M (Cholesky, forward/back substitution)."""
    L = mat55()
    for j in range(5):
        s = M[j, j]
        for k in range(j):
            s = s - L[j, k] * L[j, k]
        d = wp.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, 5):
            t = M[i, j]
            for k in range(j):
                t = t - L[i, k] * L[j, k]
            L[i, j] = t / d
    y = vec5()
    for i in range(5):
        s = b[i]
        for k in range(i):
            s = s - L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = vec5()
    for ii in range(5):
        i = 4 - ii
        s = y[i]
        for k in range(i + 1, 5):
            s = s - L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@wp.func
def exo_friction(p: ExoParamsWarp, qd_sea: wp.vec3) -> wp.vec3:
    """τ̂_f = −tanh(v/ε)(c₀ + c₁|v| + c₂v² + c₃|v|³) on J3..J5 (configs/exo.yaml friction)."""
    out = wp.vec3(0.0)
    for j in range(3):
        v = qd_sea[j]
        a = wp.abs(v)
        c = p.fric[j]
        mag = c[0] + a * (c[1] + a * (c[2] + a * c[3]))
        out[j] = -wp.tanh(v / p.fric_smooth) * mag
    return out


@wp.func
def exo_forward_dynamics(p: ExoParamsWarp, q: vec5, qd: vec5, th: wp.vec3, thd: wp.vec3, u: vec5,
                         tau_e: vec5, tau_f: wp.vec3):
    """(q̈, θ̈) of eqs. (jointsys), (seasys): M q̈ = S₁u + S₂ᵀK(θ−S₂q) + τ_e + S₂ᵀτ_f − C q̇ − g,
    B θ̈ = S₂u − K(θ−S₂q)."""
    rhs = tau_e - exo_bias(p, q, qd)
    rhs[0] = rhs[0] + u[0]
    rhs[1] = rhs[1] + u[1]
    thdd = wp.vec3(0.0)
    for j in range(3):
        spring = p.K[j] * (th[j] - q[j + 2])
        rhs[j + 2] = rhs[j + 2] + spring + tau_f[j]
        thdd[j] = (u[j + 2] - spring) / p.B[j]
    qdd = exo_solve(exo_mass_matrix(p, q), rhs)
    return qdd, thdd


@wp.func
def _deriv(p: ExoParamsWarp, q: vec5, qd: vec5, th: wp.vec3, thd: wp.vec3, u: vec5, tau_e: vec5,
           tau_f: wp.vec3, model_friction: int):
    tf = tau_f
    if model_friction != 0:
        tf = tau_f + exo_friction(p, wp.vec3(qd[2], qd[3], qd[4]))
    return exo_forward_dynamics(p, q, qd, th, thd, u, tau_e, tf)


@wp.func
def exo_step(p: ExoParamsWarp, q: vec5, qd: vec5, th: wp.vec3, thd: wp.vec3, u: vec5, tau_e: vec5,
             tau_f: wp.vec3, dt: float, method: int, model_friction: int):
    """One step (inputs held): method 0 = semi-implicit Euler, 1 = RK4; returns (q, q̇, θ, θ̇).

    The RK4 stages run in a loop with a run-time bound, so the compiler inlines the dynamics (M, RNEA,
    Cholesky) once rather than five times: 3× faster cold CUDA compile of this module (docs/benchmarks.md)."""
    nstage = int(1)
    if method == RK4:
        nstage = 4
    h = 0.5 * dt
    # the stage's state (stage 1: the step's start), copies: a plain assignment would alias q, q̇, θ, θ̇ in Warp
    qs, qds, ths, thds = vec5(q), vec5(qd), wp.vec3(th), wp.vec3(thd)
    sq, sqd, sth, sthd = vec5(), vec5(), wp.vec3(), wp.vec3()  # Σ w_k (q̇_k, q̈_k, θ̇_k, θ̈_k), w = 1, 2, 2, 1
    a1, b1 = vec5(), wp.vec3()  # stage 1's (q̈, θ̈): semi-implicit Euler's
    for k in range(nstage):
        a, b = _deriv(p, qs, qds, ths, thds, u, tau_e, tau_f, model_friction)
        if k == 0:
            a1 = a
            b1 = b
        w = 2.0
        if k == 0 or k == 3:
            w = 1.0
        sq = sq + w * qds
        sqd = sqd + w * a
        sth = sth + w * thds
        sthd = sthd + w * b
        c = h
        if k == 2:
            c = dt
        qs = q + c * qds
        ths = th + c * thds
        qds = qd + c * a
        thds = thd + c * b
    if nstage == 4:
        s = dt / 6.0
        return q + s * sq, qd + s * sqd, th + s * sth, thd + s * sthd
    qd_n = qd + dt * a1
    thd_n = thd + dt * b1
    return q + dt * qd_n, qd_n, th + dt * thd_n, thd_n


@wp.func
def exo_energy(p: ExoParamsWarp, q: vec5, qd: vec5, th: wp.vec3, thd: wp.vec3) -> float:
    """½q̇ᵀMq̇ + ½θ̇ᵀBθ̇ + ½(θ−S₂q)ᵀK(θ−S₂q) − Σ mₖ gᵀxₖ (J)."""
    O, Z, X, I6 = _exo_fk(p, q)
    e = 0.5 * wp.dot(qd, exo_mass_matrix(p, q) @ qd)
    for j in range(3):
        d = th[j] - q[j + 2]
        e = e + 0.5 * p.B[j] * thd[j] * thd[j] + 0.5 * p.K[j] * d * d
    for k in range(5):
        e = e - p.mass[k] * wp.dot(p.gravity, X[k])
    return e


@wp.kernel
def exo_step_kernel(p: ExoParamsWarp, dt: float, method: int, model_friction: int, nsub: int,
                    q: wp.array(dtype=vec5), qd: wp.array(dtype=vec5), th: wp.array(dtype=wp.vec3),
                    thd: wp.array(dtype=wp.vec3), u: wp.array(dtype=vec5), tau_e: wp.array(dtype=vec5),
                    tau_f: wp.array(dtype=wp.vec3)):
    """nsub steps of every world in place, inputs held."""
    i = wp.tid()
    qi = q[i]
    qdi = qd[i]
    thi = th[i]
    thdi = thd[i]
    ui = u[i]
    tei = tau_e[i]
    tfi = tau_f[i]
    for _s in range(nsub):
        qi, qdi, thi, thdi = exo_step(p, qi, qdi, thi, thdi, ui, tei, tfi, dt, method, model_friction)
    q[i] = qi
    qd[i] = qdi
    th[i] = thi
    thd[i] = thdi


@wp.kernel
def exo_eval_kernel(p: ExoParamsWarp, q: wp.array(dtype=vec5), qd: wp.array(dtype=vec5),
                    M: wp.array(dtype=mat55), C: wp.array(dtype=mat55), g: wp.array(dtype=vec5),
                    b: wp.array(dtype=vec5)):
    """M, C, g of every world, and C q̇ + g (RNEA) when ``b`` has an entry per world: a caller that needs only the
    controller's model inputs M, C, g (hw.stack, the anomaly loop, bench/controller.py) passes an empty ``b``
    and saves one RNEA per world."""
    i = wp.tid()
    M[i] = exo_mass_matrix(p, q[i])
    C[i] = exo_coriolis_matrix(p, q[i], qd[i])
    g[i] = exo_gravity(p, q[i])
    if b.shape[0] > 0:
        b[i] = exo_bias(p, q[i], qd[i])


@wp.kernel
def exo_energy_kernel(p: ExoParamsWarp, q: wp.array(dtype=vec5), qd: wp.array(dtype=vec5),
                      th: wp.array(dtype=wp.vec3), thd: wp.array(dtype=wp.vec3), e: wp.array(dtype=wp.float32)):
    i = wp.tid()
    e[i] = exo_energy(p, q[i], qd[i], th[i], thd[i])


def evaluate(pw: ExoParamsWarp, q: np.ndarray, qd: np.ndarray, device=None):
    """Host convenience: (M [N,5,5], C [N,5,5], g [N,5], bias [N,5]) as numpy for q, q̇ [N,5]."""
    n = len(q)
    qa = wp.array(np.asarray(q, np.float32), dtype=vec5, device=device)
    qda = wp.array(np.asarray(qd, np.float32), dtype=vec5, device=device)
    M = wp.zeros(n, dtype=mat55, device=device)
    C = wp.zeros(n, dtype=mat55, device=device)
    g = wp.zeros(n, dtype=vec5, device=device)
    b = wp.zeros(n, dtype=vec5, device=device)
    wp.launch(exo_eval_kernel, dim=n, inputs=[pw, qa, qda, M, C, g, b], device=device)
    return M.numpy(), C.numpy(), g.numpy(), b.numpy()


class ExoBatch:
    """N exoskeleton worlds on one device: state arrays + inputs, stepped together (same params).

    Arrays (Warp, float32, one entry per world): ``q``, ``qd`` (vec5), ``theta``, ``theta_d`` (vec3) and the
    inputs ``u``, ``tau_e`` (vec5), ``tau_f`` (vec3). Write inputs in place (kernels or ``.assign``) and call
    :meth:`step`; the state is integrated at ``params.dt`` with ``params.method``.
    """

    def __init__(self, params: ExoParams, nworld: int, device=None):
        self.params = params
        self.nworld = int(nworld)
        self.device = wp.get_device(device)
        self.p = params_to_warp(params, self.device)
        self.method = METHOD_IDS[params.method]
        n, d = self.nworld, self.device
        self.q = wp.zeros(n, dtype=vec5, device=d)
        self.qd = wp.zeros(n, dtype=vec5, device=d)
        self.theta = wp.zeros(n, dtype=wp.vec3, device=d)
        self.theta_d = wp.zeros(n, dtype=wp.vec3, device=d)
        self.u = wp.zeros(n, dtype=vec5, device=d)
        self.tau_e = wp.zeros(n, dtype=vec5, device=d)
        self.tau_f = wp.zeros(n, dtype=wp.vec3, device=d)

    def set_state(self, q, qd, theta, theta_d) -> None:
        """Set all worlds from numpy [N,5], [N,5], [N,3], [N,3] (or one row broadcast to all)."""
        n = self.nworld
        for arr, val, w in ((self.q, q, 5), (self.qd, qd, 5), (self.theta, theta, 3), (self.theta_d, theta_d, 3)):
            arr.assign(np.broadcast_to(np.asarray(val, np.float32), (n, w)).copy())

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, θ, θ̇) as numpy float32 arrays."""
        return self.q.numpy(), self.qd.numpy(), self.theta.numpy(), self.theta_d.numpy()

    def step(self, nsteps: int = 1, model_friction: bool = False, dt: float | None = None,
             method: str | None = None) -> None:
        """Advance every world by ``nsteps`` integrator steps (one kernel launch)."""
        dt = self.params.dt if dt is None else dt
        m = self.method if method is None else METHOD_IDS[method]
        wp.launch(exo_step_kernel, dim=self.nworld,
                  inputs=[self.p, float(dt), int(m), int(model_friction), int(nsteps), self.q, self.qd,
                          self.theta, self.theta_d, self.u, self.tau_e, self.tau_f], device=self.device)

    def energy(self) -> np.ndarray:
        """Stored energy of every world (J)."""
        e = wp.zeros(self.nworld, dtype=wp.float32, device=self.device)
        wp.launch(exo_energy_kernel, dim=self.nworld, inputs=[self.p, self.q, self.qd, self.theta,
                                                              self.theta_d, e], device=self.device)
        return e.numpy()
