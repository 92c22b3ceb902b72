"""Refinement QP ``opt_all`` (issue 6, item 1): condensing, optimality, formulations, limits, Warp batch.

Independent references: the objective by forward simulation of the paper's dynamics (not the condensed
matrices), a dense KKT solve on proxsuite's active set, and the full (non-condensed) formulation.
"""

import numpy as np
import pytest

from atp_warp.config import BadInput
from atp_warp.control.refiner import CondensedQP, FullQP, RefinerConfig, TorqueRefiner, robot_side, rollout

CFG = RefinerConfig.load()
N, n = CFG.horizon, CFG.n_joints


def random_instance(rng, cfg=CFG, spread=0.3):
    """tau_r beyond T (T rows active), big jumps from tau_prev (U box active), per-step gradients."""
    span = cfg.tau_max - cfg.tau_min
    tau_r = rng.uniform(cfg.tau_min - spread * span, cfg.tau_max + spread * span, (cfg.horizon, cfg.n_joints))
    tau_prev = rng.uniform(cfg.tau_min, cfg.tau_max)
    grad = rng.normal(0.0, 0.3, (cfg.horizon, cfg.n_joints))
    return tau_r, float(rng.uniform(0.0, 3.0)), grad, tau_prev


def test_config_horizon_and_validation():
    assert (CFG.horizon, CFG.lookahead, CFG.dt, CFG.n_joints) == (7, 1, 0.01, 5)
    assert np.all(CFG.u_min < 0) and np.all(CFG.u_max > 0)
    with pytest.raises(BadInput):
        RefinerConfig.load(Q=[1.0, -1.0, 1.0, 1.0, 1.0])  # not SPD
    with pytest.raises(BadInput):
        RefinerConfig.load(u_min_nm_s=1.0)  # holding the torque must be feasible
    with pytest.raises(BadInput):
        RefinerConfig.load(lookahead_s=0.2)  # beyond the horizon
    three = RefinerConfig.load(n_joints=3, Q=2.0, R=1e-3, tau_min_nm=-5, tau_max_nm=5, u_min_nm_s=-50, u_max_nm_s=50)
    assert three.Q.shape == (3,) and three.horizon == 7


def test_condensed_objective_equals_simulated_objective():
    """1/2 v^T H v + h^T v differs from J(v)/2 (J by forward simulation of the dynamics) by a constant."""
    rng = np.random.default_rng(0)
    p = CondensedQP(CFG)
    tau_r, s0, grad, tau0 = random_instance(rng)
    H, h, *_ = p.build(tau_r, s0, grad, tau0)
    assert np.allclose(H, H.T) and np.linalg.eigvalsh(H)[0] > 0
    consts = []
    for _ in range(5):
        v = rng.normal(0, 1, N * n)
        consts.append(0.5 * p.objective(v, tau_r, s0, grad, tau0) - (0.5 * v @ H @ v + h @ v))
    assert np.ptp(consts) < 1e-9 * abs(consts[0]) + 1e-9
    # the same with the explicit B = L G (s = s0 + B v): the elementwise H update is the textbook one
    Lk = np.kron(np.tril(np.ones((N, N))), np.eye(n))
    Qb, Rb = np.diag(np.tile(CFG.Q, N)), np.diag(np.tile(CFG.R, N) / CFG.dt**2)
    B = p.B()
    assert np.allclose(H, Lk.T @ Qb @ Lk + Rb + CFG.w_s * B.T @ B, rtol=1e-12, atol=1e-12)
    _, _, s_sim = rollout(CFG, np.ones(N * n) * 0.1, s0, grad, tau0)
    assert np.allclose(s_sim, s0 + B @ (np.ones(N * n) * 0.1))


def kkt_certificate(H, h, C, l, u, lo, hi, x, tol=1e-6):
    """Solve the equality-constrained KKT system on x's active set; return (x_kkt, duals_ok, n_active)."""
    G = np.vstack([C, np.eye(len(x))])
    lb, ub = np.concatenate([l, lo]), np.concatenate([u, hi])
    Gx = G @ x
    at_lo, at_hi = np.abs(Gx - lb) < tol, np.abs(Gx - ub) < tol
    act = np.flatnonzero(at_lo | at_hi)
    Ga, ba = G[act], np.where(at_hi[act], ub[act], lb[act])
    m = len(act)
    K = np.block([[H, Ga.T], [Ga, np.zeros((m, m))]])
    sol = np.linalg.lstsq(K, np.concatenate([-h, ba]), rcond=None)[0]
    xk, lam = sol[: len(x)], sol[len(x) :]
    # H x + h + Ga^T lam = 0: an upper-active row needs lam >= 0, a lower-active one lam <= 0
    duals_ok = np.all(lam[at_hi[act]] >= -1e-6) and np.all(lam[at_lo[act]] <= 1e-6)
    feasible = np.all(G @ xk >= lb - 1e-7) and np.all(G @ xk <= ub + 1e-7)
    return xk, duals_ok and feasible, m


def test_proxsuite_solution_is_kkt_optimal():
    rng = np.random.default_rng(1)
    ref = TorqueRefiner(CFG, "condensed", eps_abs=1e-10)
    p = CondensedQP(CFG)
    total_active = 0
    for _ in range(12):
        inst = random_instance(rng)
        ref.step(*inst)
        x = ref.raw()
        tau0 = np.clip(inst[3], CFG.tau_min, CFG.tau_max)
        H, h, C, l, u, lo, hi = p.build(inst[0], inst[1], inst[2], tau0)
        xk, ok, m = kkt_certificate(H, h, C, l, u, lo, hi, x)
        assert ok, "active-set KKT multipliers have the wrong sign or the point is infeasible"
        assert np.abs(xk - x).max() < 1e-6
        # optimal value vs. random feasible perturbations (convexity sanity)
        f = 0.5 * x @ H @ x + h @ x
        for _ in range(20):
            y = np.clip(x + rng.normal(0, 0.05, x.size), lo, hi)
            if np.all(C @ y >= l) and np.all(C @ y <= u):
                assert 0.5 * y @ H @ y + h @ y >= f - 1e-9
        total_active += m
    assert total_active > 12 * 5, "instances should exercise active T and U bounds"


def test_condensed_equals_full_formulation():
    rng = np.random.default_rng(2)
    rc, rf = TorqueRefiner(CFG, "condensed", eps_abs=1e-10), TorqueRefiner(CFG, "full", eps_abs=1e-10)
    pf = FullQP(CFG)
    for _ in range(10):
        inst = random_instance(rng)
        a, b = rc.step(*inst).copy(), rf.step(*inst).copy()
        sc, sf = rc.solution(), rf.solution()
        assert sc.status == sf.status == "PROXQP_SOLVED"
        assert np.abs(a - b).max() < 1e-6
        assert np.abs(sc.tau_d - sf.tau_d).max() < 1e-6
        assert np.abs(sc.u_d - sf.u_d).max() < 1e-4  # N m/s (= 1e-6 N m per 10 ms step)
        assert np.abs(sc.s - sf.s).max() < 1e-6
        _, _, s_full = pf.split(rf.raw())  # the full QP's own s variables follow the s dynamics
        assert np.abs(s_full - sf.s).max() < 1e-6


def test_lookahead_limits_and_grad_broadcast():
    rng = np.random.default_rng(3)
    r = TorqueRefiner(CFG)
    for _ in range(20):
        tau_r, s0, grad, tau_prev = random_instance(rng, spread=1.0)
        tau_prev = tau_prev * 1.5  # partly outside T: clamped before solving
        applied = r.step(tau_r, s0, grad, tau_prev).copy()
        sol = r.solution()
        assert np.array_equal(applied, sol.tau_d[CFG.lookahead - 1])
        assert np.all(sol.tau_d >= CFG.tau_min) and np.all(sol.tau_d <= CFG.tau_max)
        assert np.all(sol.u_d >= CFG.u_min) and np.all(sol.u_d <= CFG.u_max)
        t0 = np.clip(tau_prev, CFG.tau_min, CFG.tau_max)
        assert np.allclose(sol.tau_d[0], t0 + sol.u_d[0] * CFG.dt, atol=1e-9)
    g1 = rng.normal(0, 0.3, n)
    tau_r, s0, _, tau_prev = random_instance(rng)
    a = r.step(tau_r, s0, g1, tau_prev).copy()
    b = TorqueRefiner(CFG).step(tau_r, s0, np.tile(g1, (N, 1)), tau_prev)
    assert np.abs(a - b).max() < 1e-6
    # a 20 ms look-ahead applies the second point
    cfg2 = RefinerConfig.load(lookahead_s=0.02)
    r2 = TorqueRefiner(cfg2)
    applied = r2.step(tau_r, s0, g1, tau_prev).copy()
    assert np.allclose(applied, r2.solution().tau_d[1])
    assert np.array_equal(robot_side(applied), -applied)


def test_anomaly_guidance_lowers_the_torque():
    """fig:anom_coli: with s > 0 growing with the wearer-side torque of J1, the refined J1 torque drops."""
    tau_r = np.tile([10.0, 5.0, 3.0, 2.0, 1.0], (N, 1))
    g = np.zeros(n)
    g[0] = 0.5
    hold = np.array([10.0, 5.0, 3.0, 2.0, 1.0])
    plain = TorqueRefiner(CFG).step(tau_r, 0.0, np.zeros(n), hold).copy()
    r = TorqueRefiner(CFG)
    guided = r.step(tau_r, 2.0, g, hold).copy()
    sol = r.solution()
    assert np.allclose(plain, hold, atol=1e-6)  # nothing to refine without the score
    assert guided[0] < plain[0] - 0.2 and np.allclose(guided[1:], plain[1:], atol=1e-6)
    assert np.all(np.diff(sol.tau_d[:, 0]) < 0) and np.all(np.diff(sol.s) < 0)  # J1 keeps dropping, s falls
    flipped = TorqueRefiner(RefinerConfig.load(grad_sign=-1.0)).step(tau_r, 2.0, -g, hold)
    assert np.allclose(flipped, guided, atol=1e-7)  # a robot-side gradient with grad_sign = -1


def test_warm_started_closed_loop_matches_cold_solves():
    rng = np.random.default_rng(4)
    warm = TorqueRefiner(CFG)
    tau = np.zeros(n)
    t = np.arange(60 + N) * CFG.dt
    ref = 12.0 * np.sin(2 * np.pi * 0.8 * t[:, None] + np.arange(n)) * np.array([1, 1, 0.6, 0.6, 0.2])
    ref += rng.normal(0, 0.8, ref.shape)
    for k in range(60):
        g = 0.2 * np.sin(0.1 * k + np.arange(n))
        s0 = 1.0 + 0.5 * np.sin(0.05 * k)
        a = warm.step(ref[k + 1 : k + 1 + N], s0, g, tau).copy()
        b = TorqueRefiner(CFG, eps_abs=1e-10).step(ref[k + 1 : k + 1 + N], s0, g, tau)
        assert np.abs(a - b).max() < 1e-5
        tau = a
    assert warm.cold_solves == 0


@pytest.fixture(scope="session")
def warp_refiner_cpu():
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from atp_warp.control.refiner import BatchedTorqueRefiner

    return lambda nworld, cfg=CFG: BatchedTorqueRefiner(nworld, cfg, device="cpu")


def _batch(rng, M, cfg=CFG):
    insts = [random_instance(rng, cfg) for _ in range(M)]
    lim = np.stack([cfg.tau_min, cfg.tau_max, cfg.u_min, cfg.u_max])[:, None, :].repeat(M, axis=1)
    lim[:, M // 2 :] *= rng.uniform(0.3, 1.0, (4, M - M // 2, cfg.n_joints))  # other limits per world
    return insts, lim


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_warp_batch_matches_proxsuite(warp_refiner_cpu, dtype):
    rng = np.random.default_rng(5)
    cfg = RefinerConfig.load(warp={**CFG.warp.__dict__, "dtype": dtype})
    M = 128
    insts, lim = _batch(rng, M, cfg)
    br = warp_refiner_cpu(M, cfg)
    inp, out = br.input(), br.output()
    f = np.float32 if dtype == "float32" else np.float64
    for name, k in (("tau_r", 0), ("s", 1), ("grad_s", 2), ("tau_prev", 3)):
        getattr(inp, name).assign(np.array([i[k] for i in insts], dtype=f))
    for name, a in zip(("tau_min", "tau_max", "u_min", "u_max"), lim):
        getattr(inp, name).assign(a.astype(f))
    assert br.is_graphable()
    br.step(inputs=inp, outputs=out, dt=cfg.dt)
    tau_seq, u_seq, s_seq, applied = (out.tau_d_seq.numpy(), out.u_d_seq.numpy(), out.s_seq.numpy(),
                                      out.tau_d.numpy())  # fmt: skip
    worst = {"tau": 0.0, "u": 0.0, "s": 0.0}
    for w in range(M):
        ref = TorqueRefiner(cfg, eps_abs=1e-10)
        ref.set_limits(*lim[:, w])
        ref.step(*insts[w])
        sol = ref.solution()
        assert sol.status == "PROXQP_SOLVED"
        worst["tau"] = max(worst["tau"], np.abs(tau_seq[w] - sol.tau_d).max() / np.abs(sol.tau_d).max())
        worst["u"] = max(worst["u"], np.abs(u_seq[w] - sol.u_d).max() / np.abs(sol.u_d).max())
        worst["s"] = max(worst["s"], np.abs(s_seq[w] - sol.s).max() / max(np.abs(sol.s).max(), 1.0))
        t_lo, t_hi, u_lo, u_hi = (a.astype(f) for a in lim[:, w])
        assert np.all(tau_seq[w] >= t_lo) and np.all(tau_seq[w] <= t_hi)
        assert np.all(u_seq[w] >= u_lo) and np.all(u_seq[w] <= u_hi)
    assert np.array_equal(applied, tau_seq[:, cfg.lookahead - 1])
    print(f"warp {dtype} vs proxsuite, worst relative error over {M} worlds: {worst}")
    assert max(worst.values()) < 1e-4, worst
    with pytest.raises(ValueError):
        br.step(inputs=inp, outputs=out, dt=0.02)


def test_safe_refiner_fuzz_and_fallback():
    """Random inputs with NaN/Inf/huge values: outputs finite, in T, within dt*U of their start (issue 6.5);
    a non-finite input holds the last safe torque and decays it to zero."""
    import math

    from atp_warp.control.refiner import SafeRefiner
    from atp_warp.control.refiner.fuzz import fuzz

    res = fuzz(3000, seed=1, p_bad=0.05)
    assert res["counts"]["nonfinite_input"] > 100 and res["counts"]["ok"] > 1000
    assert res["nonfinite_out"] == 0 and res["t_violation_nm"] <= 1e-9 and res["u_violation_nm_s"] <= 1e-6
    ref = SafeRefiner()
    cfg = ref.cfg
    tau_r = np.tile(cfg.tau_max * 0.5, (cfg.horizon, 1))
    for _ in range(100):  # converge towards the reference
        held = ref.step(tau_r, 0.0, np.zeros(cfg.n_joints))
    assert ref.flag == 0 and np.allclose(held, cfg.tau_max * 0.5, rtol=1e-3)
    nan_seq = tau_r.copy()
    nan_seq[3, 1] = np.nan
    out = ref.step(nan_seq, 0.0, np.zeros(cfg.n_joints))
    assert ref.flag == 1 and np.allclose(out, held * math.exp(-cfg.dt / cfg.safety.fallback_decay_s))
    for _ in range(200):
        out = ref.step(tau_r, float("inf"), np.zeros(cfg.n_joints))
    assert np.abs(out).max() < 1e-3 * np.abs(held).max()  # decayed to zero
    back = ref.step(tau_r, 0.0, np.zeros(cfg.n_joints))  # recovery obeys the rate limit
    assert ref.flag == 0 and np.all(np.abs(back - out) <= cfg.u_max * cfg.dt + 1e-9)


def _closed_loop_like(refiner, steps=120, amp=6.0):
    """A warm-started sequence like the pipeline's: a drifting reference (amplitude ``amp`` N m; 1.5 T: T
    active), slowly changing g, tau_prev = last."""
    t = np.arange(steps) * CFG.dt
    tau, out = np.zeros(n), []
    for k in range(steps):
        tau_r = amp * np.sin(2.0 * t[k] + np.arange(n))[None, :] + 0.5 * np.arange(1, N + 1)[:, None] * CFG.dt
        grad = 0.2 * np.cos(0.7 * t[k] + np.arange(n))
        tau = refiner.step(tau_r, 0.1 + 0.05 * np.sin(t[k]), grad, tau).copy()
        out.append(tau)
    return np.array(out)


def test_refined_torque_is_on_its_grid_and_the_same_from_every_refiner(monkeypatch):
    """proxsuite's answer to the same data differs in its last bits between refiners (and processes), by where its
    buffers land in memory; the EMG study's closed loop turned that into a few % of a muscle's activation. The
    refiner rounds its torque to TAU_QUANTUM (a power of two, 2⁻²⁰ = 9.5e-7 N m), so refiners built at different heap
    addresses answer bit-identically, and the grid moves the answer by at most half a quantum."""
    from atp_warp.control.refiner import prox

    assert np.log2(prox.TAU_QUANTUM) == int(np.log2(prox.TAU_QUANTUM))  # exact rounding
    q = prox.TAU_QUANTUM
    x = np.array([0.3, -1.0 / 3.0, 1.5 * q, 2.5 * q])
    assert prox.quantise(x) is x and np.all(x / q == np.round(x / q))
    assert x[2] == x[3] == 2 * q  # 1.5 and 2.5 quanta: round half to even

    def runs(k):
        junk = []
        outs = []
        for i in range(k):
            junk.append(np.zeros(17 + 3 * i))  # move the next refiner's buffers on the heap
            outs.append(_closed_loop_like(TorqueRefiner(CFG)))
        return outs

    outs = runs(6)
    for o in outs[1:]:
        np.testing.assert_array_equal(o, outs[0])
    o, prev = outs[0], np.vstack([np.zeros(n), outs[0][:-1]])
    on_grid = o / prox.TAU_QUANTUM == np.round(o / prox.TAU_QUANTUM)
    at_rate = (o == prev + CFG.u_min * CFG.dt) | (o == prev + CFG.u_max * CFG.dt)  # J5's dt U = 0.6 is off the grid
    assert np.all(on_grid | at_rate) and on_grid.mean() > 0.9
    # without the grid the refiners may disagree in their last bits (measured up to 9e-16 N m over 8 refiners
    # here: what the grid guards against), and the grid moves the loop by about a quantum (9.5e-7 N m)
    monkeypatch.setattr(prox, "quantise", lambda tau: tau)
    raw = runs(6)
    assert max(np.abs(o - raw[0]).max() for o in raw) < 2 * CFG.prox.eps_abs  # last bits, or the tolerance
    assert np.abs(raw[0] - outs[0]).max() < 2 * prox.TAU_QUANTUM  # each step half a quantum; the loop feeds it back


def test_grid_absorbs_the_solvers_tolerance(monkeypatch):
    """Where proxsuite's iteration count changes (between processes it does, by alignment), two refiners differ
    by up to the solver's tolerance, not in last bits: the singularity scenario's J2 torque at T came out
    20 − 6e-10 N m raw in one process and 20 in another, 20 − 2⁻³⁰ on the grid of then, and the guidance bias
    3.80 or 3.39 N m. The grid keeps two such answers together unless a half-quantum point lies between them:
    over the refiner's own answers along a loop with T active (1 000 steps, about half of the values on T), each
    perturbed by U(−eps_abs, eps_abs) 40 times, fewer than 1e-3 of the values may change grid point (expected
    ≈ 0.5 eps_abs / (2 TAU_QUANTUM) = 2.6e-4, measured 2.2e-4; the 2⁻³⁰ grid of then moves half of them, a 2⁻²⁴
    one 4e-3)."""
    from atp_warp.control.refiner import prox

    monkeypatch.setattr(prox, "quantise", lambda tau: tau)
    raw = _closed_loop_like(TorqueRefiner(CFG), steps=1000, amp=1.5 * CFG.tau_max).ravel()
    monkeypatch.undo()
    on_t = np.isclose(np.abs(raw), np.tile(CFG.tau_max, len(raw) // n))
    assert 0.2 < on_t.mean() < 0.8  # T active, and not always
    rng = np.random.default_rng(11)
    x = np.tile(raw, 40)
    moved = prox.quantise(x + rng.uniform(-CFG.prox.eps_abs, CFG.prox.eps_abs, x.size)) != prox.quantise(x.copy())
    print(f"values moved to another grid point: {moved.mean():.2e}")
    assert moved.mean() < 1e-3


def test_grid_keeps_off_grid_limits_exact():
    """T and U bounds that are not on the torque grid (T = ±7.1 N m, U = ±70 N m/s, dt U = 0.7 N m): the rounded
    torque still never leaves T, never moves by more than dt U from the previous one (exactly, not to a tolerance),
    and the applied point is the whole solution's look-ahead entry."""
    r = TorqueRefiner(CFG)
    r.set_limits(tau_min=np.full(n, -7.1), tau_max=np.full(n, 7.1), u_min=np.full(n, -70.0), u_max=np.full(n, 70.0))
    rng = np.random.default_rng(7)
    tau = np.zeros(n)
    for k in range(400):
        tau_r = rng.uniform(-12.0, 12.0, (N, n))  # jumps far beyond T and dt U: both boxes active
        new = r.step(tau_r, float(rng.uniform(0, 2)), rng.normal(0, 0.3, n), tau).copy()
        sol = r.solution()
        assert np.array_equal(new, sol.tau_applied)
        assert np.all(np.abs(new) <= 7.1) and np.all(np.abs(sol.tau_d) <= 7.1)
        assert np.all(new <= tau + 70.0 * CFG.dt) and np.all(new >= tau - 70.0 * CFG.dt)
        path = np.vstack([tau, sol.tau_d])  # each point within dt U of the one before, as the clip computes it
        assert np.all(path[1:] <= path[:-1] + 70.0 * CFG.dt) and np.all(path[1:] >= path[:-1] - 70.0 * CFG.dt)
        assert np.all(np.abs(sol.u_d) <= 70.0)
        tau = new


def test_bench_times_other_tolerances_on_both_trajectories():
    """bench/refiner.py --eps-abs: a condensed refiner per tolerance on the usual trajectory and on one with T
    active, its own cold re-inits counted; a tolerance outside (0, 1) is refused with exit 2."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import refiner as bench

    out = bench.bench_prox(CFG, steps=20, rounds=1, eps_abs=(1e-10,))["prox"]
    for key in ("condensed", "condensed_eps_abs_1e-10", "condensed_t_active", "condensed_eps_abs_1e-10_t_active"):
        assert out[key]["iterations_mean"] >= 1 and out[key]["ratio_to_baseline"] > 0, key
        assert key in out["cold_solves"]
    for key, eps, amp in (("condensed_eps_abs_1e-10", 1e-10, 0.7), ("condensed_t_active", None, 1.5)):
        seqs, scores, grads = bench.trajectory(CFG, 20, amp_of_t=amp)  # the same loop counted by hand
        r, tau, its = TorqueRefiner(CFG, eps_abs=eps), np.zeros(n), 0
        for k in range(20):
            tau = r.step(seqs[k], scores[k], grads[k], tau)
            its += r.qp.results.info.iter + r.cold_solves * CFG.prox.max_iter
            r.cold_solves = 0
        # a refiner elsewhere on the heap may take one iteration more or less now and then (docs/emg.md)
        assert out[key]["iterations_mean"] == pytest.approx(its / 20, abs=0.15), key
    t = np.abs(np.array(bench.trajectory(CFG, 100, amp_of_t=1.5)[0]))
    assert (t > CFG.tau_max).mean() > 0.3 > (np.abs(np.array(bench.trajectory(CFG, 100)[0])) > CFG.tau_max).mean()
    for bad in (["0"], ["1e-10", "1e-10"]):
        assert bench.main(["--skip-warp", "--eps-abs", *bad]) == 2
