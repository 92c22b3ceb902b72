"""Batched torque refiner: ``opt_all`` for N independent worlds in one Warp kernel (graph-capturable).

Algorithm — ADMM in OSQP's form on the condensed QP (:class:`qp.CondensedQP`, variables v = u_d dt),
``min 1/2 v^T H v + h^T v  s.t.  l <= A v <= u``, ``A = [Lk; I]`` (T rows, then U rows), a fixed number of
iterations, one thread per world, all state in registers / thread-local memory:

    x~ = (H + sigma I + A^T rho A)^-1 (sigma v - h + A^T (rho z - y))
    v  = alpha x~ + (1 - alpha) v,   z^ = alpha A x~ + (1 - alpha) z
    z  = clip(z^ + y / rho, l, u),   y  = y + rho (z^ - z)

Why this choice: the only matrix to invert, ``K = H + sigma I + A^T rho A``, splits into a part shared by all
worlds and a small per-world part. With Q, R diagonal every joint j decouples except through the anomaly term:
``K = K0 + w_s B^T B`` with ``K0_j = (Q_j + rho_tau) L^T L + (R_j/dt^2 + sigma + rho_u) I``. ``L^T L = U diag(lam)
U^T`` is diagonalised once (U, lam shared, N x N), so ``K0^-1`` costs two N x N products per joint for ANY rho —
which lets each world adapt its own rho (OSQP's rule, every ``adapt_every`` iterations) without a per-world
factorisation of the N n x N n matrix. The rank-N anomaly term goes through Woodbury:
``K^-1 r = a - K0^-1 B^T S^-1 (w_s B a)``, ``a = K0^-1 r``, ``S = I + w_s B K0^-1 B^T`` (N x N, Cholesky per world
when g or rho change). Products with L, L^T, B, B^T are prefix / suffix sums. Per iteration ~1.1k FMA, no
branch divergence but the rare rho update, no global-memory traffic besides the inputs and outputs.
(Projected gradient / accelerated dual methods need H^-1 per world as well and converge slower on the
T-box rows, which are not simple bounds in v.)

The answer is made exactly feasible like the proxsuite one (:func:`qp.repair`): clip into dt U, forward
simulate, clip into T. Non-finite inputs are not handled here (issue 6, item 5).

:class:`BatchedTorqueRefiner` has the shape of newton's ``ControllerBase`` (typed ``Inputs`` / ``Outputs``,
``input()``, ``output()``, ``step(inputs=, outputs=, dt=)``, ``is_graphable()``) without importing newton.
"""

# no `from __future__ import annotations`: Warp resolves the kernels' closure types from real annotations

import functools

import numpy as np
import warp as wp

from .qp import RefinerConfig, lower_ones

_NPARAM = 10  # alpha, rho_tau/rho, rho_u/rho, sigma, w_s, dt, grad_sign, rho0, rho_min, rho_max


@functools.lru_cache(maxsize=None)
def _build_kernel(N: int, n: int, iters: int, adapt_every: int, dtype: str, max_unroll: int):
    """The ADMM kernel for a horizon N, n joints and a fixed iteration count (cached per shape).

    ``max_unroll``: Warp unrolls constant loops up to this count. Unrolled, the small per-world vectors live in
    registers (what a GPU wants); on the CPU device the unrolled kernel takes minutes to compile, so CPU builds
    use dynamic loops (1).
    """
    fp = wp.float32 if dtype == "float32" else wp.float64
    NN = N * n
    vec = wp.types.vector(NN, fp)  # step-major: index k * n + j
    vecN = wp.types.vector(N, fp)
    vecn = wp.types.vector(n, fp)
    matN = wp.types.matrix((N, N), fp)
    pvec = wp.types.vector(_NPARAM, fp)
    ADAPT = adapt_every if 0 < adapt_every < iters else iters + 1

    @wp.func
    def k0inv(r: vec, d: vec, U: matN) -> vec:
        """K0^-1 r, joint by joint: U diag(d_j) U^T r_j."""
        out = vec()
        for j in range(n):
            t = vecN()
            for l in range(N):
                acc = fp(0.0)
                for k in range(N):
                    acc += U[k, l] * r[k * n + j]
                t[l] = acc * d[l * n + j]
            for k in range(N):
                acc = fp(0.0)
                for l in range(N):
                    acc += U[k, l] * t[l]
                out[k * n + j] = acc
        return out

    @wp.func
    def make_d(rho: fp, prm: pvec, Q: vecn, Rdt: vecn, lam: vecN) -> vec:
        """d[l, j] = 1 / ((Q_j + rho_tau) lam_l + R_j/dt^2 + sigma + rho_u): K0_j's eigenvalues, inverted."""
        d = vec()
        for l in range(N):
            for j in range(n):
                d[l * n + j] = fp(1.0) / ((Q[j] + prm[1] * rho) * lam[l] + Rdt[j] + prm[3] + prm[2] * rho)
        return d

    @wp.func
    def make_chol(d: vec, g: vec, U: matN, w: fp) -> matN:
        """Cholesky factor (lower) of S = I + w B K0^-1 B^T = I + w L M0 L^T, M0[k,m] = sum_j g_kj P_j[k,m] g_mj."""
        M = matN()
        for k in range(N):
            for m in range(k, N):
                acc = fp(0.0)
                for j in range(n):
                    pkm = fp(0.0)
                    for l in range(N):
                        pkm += U[k, l] * U[m, l] * d[l * n + j]
                    acc += g[k * n + j] * pkm * g[m * n + j]
                M[k, m] = acc
                M[m, k] = acc
        for k in range(1, N):  # 2D prefix sums: (L M0 L^T)[a, b] = sum_{k<=a, m<=b} M0[k, m]
            for m in range(N):
                M[k, m] = M[k, m] + M[k - 1, m]
        for k in range(N):
            for m in range(1, N):
                M[k, m] = M[k, m] + M[k, m - 1]
        C = matN()
        for a in range(N):
            for b in range(a + 1):
                acc = w * M[a, b]
                if a == b:
                    acc += fp(1.0)
                for k in range(b):
                    acc -= C[a, k] * C[b, k]
                if a == b:
                    C[a, a] = wp.sqrt(acc)
                else:
                    C[a, b] = acc / C[b, b]
        return C

    @wp.func
    def chol_solve(C: matN, b: vecN) -> vecN:
        y = vecN()
        for a in range(N):
            acc = b[a]
            for k in range(a):
                acc -= C[a, k] * y[k]
            y[a] = acc / C[a, a]
        x = vecN()
        for a in range(N - 1, -1, -1):
            acc = y[a]
            for k in range(a + 1, N):
                acc -= C[k, a] * x[k]
            x[a] = acc / C[a, a]
        return x

    @wp.kernel(module="unique", enable_backward=False, module_options={"max_unroll": max_unroll})
    def refine(
        tau_r: wp.array3d(dtype=fp),  # (nworld, N, n) tau_r^{t+1..t+N}
        s: wp.array(dtype=fp),  # (nworld,) s^t
        grad: wp.array3d(dtype=fp),  # (nworld, N, n) df_a/dtau_e per step
        tau_prev: wp.array2d(dtype=fp),  # (nworld, n) tau_d^t
        tau_min: wp.array2d(dtype=fp),
        tau_max: wp.array2d(dtype=fp),
        u_min: wp.array2d(dtype=fp),
        u_max: wp.array2d(dtype=fp),
        prm: pvec,
        Q: vecn,
        Rdt: vecn,  # R / dt^2
        lam: vecN,
        U: matN,
        lookahead: int,
        # outputs
        tau_d: wp.array2d(dtype=fp),
        tau_d_seq: wp.array3d(dtype=fp),
        u_d_seq: wp.array3d(dtype=fp),
        s_seq: wp.array2d(dtype=fp),
    ):
        tid = wp.tid()
        alpha, w, dt, sgn = prm[0], prm[4], prm[5], prm[6]
        one = fp(1.0)
        t0 = vecn()
        lt = vecn()
        ut = vecn()
        lv = vecn()
        uv = vecn()
        for j in range(n):
            t0[j] = wp.min(wp.max(tau_prev[tid, j], tau_min[tid, j]), tau_max[tid, j])
            lt[j] = tau_min[tid, j] - t0[j]
            ut[j] = tau_max[tid, j] - t0[j]
            lv[j] = u_min[tid, j] * dt
            uv[j] = u_max[tid, j] * dt
        g = vec()
        for k in range(N):
            for j in range(n):
                g[k * n + j] = sgn * grad[tid, k, j]
        s0 = s[tid]
        h = vec()  # h = Lk^T Qb (tau0 - tau_r) + w s0 B^T 1
        for j in range(n):
            acc = fp(0.0)
            for k in range(N - 1, -1, -1):
                acc += t0[j] - tau_r[tid, k, j]
                h[k * n + j] = Q[j] * acc + w * s0 * fp(N - k) * g[k * n + j]

        rho = prm[7]
        rt = prm[1] * rho
        rv = prm[2] * rho
        d = make_d(rho, prm, Q, Rdt, lam)
        C = make_chol(d, g, U, w)
        v = vec()
        zt = vec()
        zv = vec()
        yt = vec()
        yv = vec()
        for it in range(iters):
            r = vec()
            for j in range(n):
                acc = fp(0.0)
                for k in range(N - 1, -1, -1):
                    i = k * n + j
                    acc += rt * zt[i] - yt[i]
                    r[i] = prm[3] * v[i] - h[i] + acc + rv * zv[i] - yv[i]
            a = k0inv(r, d, U)
            b = vecN()
            acc = fp(0.0)
            for k in range(N):
                for j in range(n):
                    acc += g[k * n + j] * a[k * n + j]
                b[k] = w * acc
            c = chol_solve(C, b)
            q = vec()
            acc = fp(0.0)
            for k in range(N - 1, -1, -1):
                acc += c[k]
                for j in range(n):
                    q[k * n + j] = g[k * n + j] * acc
            corr = k0inv(q, d, U)
            for j in range(n):
                pre = fp(0.0)
                for k in range(N):
                    i = k * n + j
                    x = a[i] - corr[i]
                    pre += x
                    v[i] = alpha * x + (one - alpha) * v[i]
                    ht = alpha * pre + (one - alpha) * zt[i]
                    zn = wp.min(wp.max(ht + yt[i] / rt, lt[j]), ut[j])
                    yt[i] = yt[i] + rt * (ht - zn)
                    zt[i] = zn
                    hv = alpha * x + (one - alpha) * zv[i]
                    zn = wp.min(wp.max(hv + yv[i] / rv, lv[j]), uv[j])
                    yv[i] = yv[i] + rv * (hv - zn)
                    zv[i] = zn
            if (it + 1) % ADAPT == 0:
                # OSQP's rule: rho *= sqrt((|r_prim| / |A v, z|) / (|r_dual| / |H v, A^T y, h|)), inf-norms
                rp = fp(0.0)
                npn = fp(1e-20)
                rd = fp(0.0)
                nd = fp(1e-20)
                sv = vecN()  # (B v)_i = sum_{k<=i} g_k . v_k
                acc = fp(0.0)
                for k in range(N):
                    for j in range(n):
                        acc += g[k * n + j] * v[k * n + j]
                    sv[k] = acc
                for j in range(n):
                    pre = fp(0.0)
                    for k in range(N):
                        i = k * n + j
                        pre += v[i]
                        rp = wp.max(rp, wp.max(wp.abs(pre - zt[i]), wp.abs(v[i] - zv[i])))
                        big = wp.max(wp.max(wp.abs(pre), wp.abs(v[i])), wp.max(wp.abs(zt[i]), wp.abs(zv[i])))
                        npn = wp.max(npn, big)
                for j in range(n):
                    tq = vecN()  # prefix sums of v_j (= tau - tau0), for H v = Q Lk^T Lk v + ...
                    pre = fp(0.0)
                    for k in range(N):
                        pre += v[k * n + j]
                        tq[k] = pre
                    sq = fp(0.0)
                    sy = fp(0.0)
                    ss = fp(0.0)
                    for k in range(N - 1, -1, -1):
                        i = k * n + j
                        sq += tq[k]
                        sy += yt[i]
                        ss += sv[k]
                        hv = Q[j] * sq + Rdt[j] * v[i] + w * g[i] * ss
                        aty = sy + yv[i]
                        rd = wp.max(rd, wp.abs(hv + h[i] + aty))
                        nd = wp.max(nd, wp.max(wp.max(wp.abs(hv), wp.abs(aty)), wp.abs(h[i])))
                ratio = wp.sqrt((rp / npn + fp(1e-30)) / (rd / nd + fp(1e-30)))
                if ratio > fp(5.0) or ratio < fp(0.2):
                    rho = wp.min(wp.max(rho * ratio, prm[8]), prm[9])
                    rt = prm[1] * rho
                    rv = prm[2] * rho
                    d = make_d(rho, prm, Q, Rdt, lam)
                    C = make_chol(d, g, U, w)

        # repair (qp.repair): tau = clip(tau0 + cumsum(clip(v, dt U)), T), u = diff / dt, s along the dynamics
        sk = s0
        for j in range(n):
            tau_d[tid, j] = t0[j]
        prev = vecn()
        for j in range(n):
            prev[j] = t0[j]
        cum = vecn()
        for k in range(N):
            for j in range(n):
                i = k * n + j
                cum[j] = cum[j] + wp.min(wp.max(v[i], lv[j]), uv[j])
                tk = wp.min(wp.max(t0[j] + cum[j], tau_min[tid, j]), tau_max[tid, j])
                inc = tk - prev[j]
                sk += g[i] * inc
                tau_d_seq[tid, k, j] = tk
                u_d_seq[tid, k, j] = wp.min(wp.max(inc / dt, u_min[tid, j]), u_max[tid, j])
                if k + 1 == lookahead:
                    tau_d[tid, j] = tk
                prev[j] = tk
            s_seq[tid, k] = sk

    return refine, fp, pvec, vecn, vecN, matN


class BatchedTorqueRefiner:
    """``opt_all`` for ``nworld`` independent instances (sweeps, training); one kernel launch per step.

    Q, R, dt, N_p and the look-ahead are shared (baked); tau_r, s, g, tau_prev and the T / U limits are per
    world (``Inputs``). ``step`` allocates nothing and never synchronises, so it can be captured in a CUDA graph.

    Args:
        nworld: number of worlds.
        cfg: refiner config (``RefinerConfig.load()`` when None); ``cfg.warp`` holds dtype, iterations, rho, ...
        device: Warp device (default: Warp's default device).
        iterations, adapt_every: override ``cfg.warp.iterations`` / ``cfg.warp.adapt_every`` (0 = fixed rho).
        max_unroll: Warp's loop-unroll limit for the kernel (default 16 on CUDA, 1 on CPU; see _build_kernel).
    """

    class Inputs:
        """Per-world inputs; arrays of the solver's dtype (``BatchedTorqueRefiner.dtype``)."""

        tau_r: wp.array3d
        """(nworld, N, n) reference torques tau_r^{t+1..t+N} [N m] (wearer side)."""
        s: wp.array
        """(nworld,) current anomaly score s^t."""
        grad_s: wp.array3d
        """(nworld, N, n) df_a/dtau_e for each step of the horizon (times cfg.grad_sign)."""
        tau_prev: wp.array2d
        """(nworld, n) tau_d^t, the previous desired torque [N m]; clamped into T."""
        tau_min: wp.array2d
        """(nworld, n) T lower bound [N m] (input() fills it from the config; likewise the next three)."""
        tau_max: wp.array2d
        """(nworld, n) T upper bound [N m]."""
        u_min: wp.array2d
        """(nworld, n) U lower bound [N m/s], <= 0."""
        u_max: wp.array2d
        """(nworld, n) U upper bound [N m/s], >= 0."""

    class Outputs:
        tau_d: wp.array2d
        """(nworld, n) applied torque: tau_d at the look-ahead point [N m] (robot side: -tau_d)."""
        tau_d_seq: wp.array3d
        """(nworld, N, n) refined tau_d^{t+1..t+N} [N m]."""
        u_d_seq: wp.array3d
        """(nworld, N, n) u_d^{t..t+N-1} [N m/s]."""
        s_seq: wp.array2d
        """(nworld, N) linearised anomaly score s^{t+1..t+N}."""

    def __init__(self, nworld: int, cfg: RefinerConfig | None = None, device=None,
                 iterations: int | None = None, adapt_every: int | None = None,
                 max_unroll: int | None = None):  # fmt: skip
        self.cfg = cfg = cfg if cfg is not None else RefinerConfig.load()
        ws = cfg.warp
        self.nworld, self.N, self.n = int(nworld), cfg.horizon, cfg.n_joints
        self.iterations = int(iterations if iterations is not None else ws.iterations)
        self.adapt_every = int(adapt_every if adapt_every is not None else ws.adapt_every)
        self.device = wp.get_device(device)
        self.max_unroll = unroll = max_unroll if max_unroll is not None else (16 if self.device.is_cuda else 1)
        self._kernel, self.dtype, pvec, vecn, vecN, matN = _build_kernel(
            self.N, self.n, self.iterations, self.adapt_every, ws.dtype, unroll
        )
        N, dt = self.N, cfg.dt
        L = lower_ones(N)
        lam, U = np.linalg.eigh(L.T @ L)
        md = float(np.mean(cfg.Q) * (N + 1) / 2 + np.mean(cfg.R) / dt**2)  # mean diag of H0: rho's scale
        rho0 = md  # rho_tau = ws.rho_tau * rho, rho_u = ws.rho_u * rho
        self._prm = pvec(ws.alpha, ws.rho_tau, ws.rho_u, ws.sigma * md, cfg.w_s, dt, cfg.grad_sign,
                         rho0, 1e-6 * rho0, 1e6 * rho0)  # fmt: skip
        self._Q = vecn(*cfg.Q)
        self._Rdt = vecn(*(cfg.R / dt**2))
        self._lam = vecN(*lam)
        self._U = matN(*U.reshape(-1))

    def is_graphable(self) -> bool:
        return True

    def _zeros(self, *shape):
        return wp.zeros(shape, dtype=self.dtype, device=self.device)

    def _full(self, row: np.ndarray):
        return wp.array(np.tile(row, (self.nworld, 1)), dtype=self.dtype, device=self.device)

    def input(self) -> "BatchedTorqueRefiner.Inputs":
        """Fresh inputs: zeros, and the config's T and U limits for every world."""
        nw, N, n, cfg = self.nworld, self.N, self.n, self.cfg
        i = BatchedTorqueRefiner.Inputs()
        i.tau_r, i.s, i.grad_s = self._zeros(nw, N, n), self._zeros(nw), self._zeros(nw, N, n)
        i.tau_prev = self._zeros(nw, n)
        i.tau_min, i.tau_max = self._full(cfg.tau_min), self._full(cfg.tau_max)
        i.u_min, i.u_max = self._full(cfg.u_min), self._full(cfg.u_max)
        return i

    def output(self) -> "BatchedTorqueRefiner.Outputs":
        nw, N, n = self.nworld, self.N, self.n
        o = BatchedTorqueRefiner.Outputs()
        o.tau_d, o.s_seq = self._zeros(nw, n), self._zeros(nw, N)
        o.tau_d_seq, o.u_d_seq = self._zeros(nw, N, n), self._zeros(nw, N, n)
        return o

    def step(self, *, inputs: "BatchedTorqueRefiner.Inputs", outputs: "BatchedTorqueRefiner.Outputs",
             dt: float | wp.array | None = None) -> None:  # fmt: skip
        """One refinement step for every world. ``dt`` must be the config's Δt (baked into the shared
        factorisation); a float that differs raises, a Warp array is not read (it would need a sync)."""
        if isinstance(dt, (int, float)) and abs(float(dt) - self.cfg.dt) > 1e-12:
            raise ValueError(f"dt={dt} differs from the refiner's baked dt_s={self.cfg.dt}")
        wp.launch(
            self._kernel,
            dim=self.nworld,
            inputs=[inputs.tau_r, inputs.s, inputs.grad_s, inputs.tau_prev, inputs.tau_min, inputs.tau_max,
                    inputs.u_min, inputs.u_max, self._prm, self._Q, self._Rdt, self._lam, self._U, self.cfg.lookahead],
            outputs=[outputs.tau_d, outputs.tau_d_seq, outputs.u_d_seq, outputs.s_seq],
            device=self.device,
        )  # fmt: skip
