"""Warp kernels of the imitation task on the mujoco-warp backend (:class:`~atp_warp.tasks.imitation.ImitationTask`
picks them when its backend has ``warp_views``); their torch twins in :mod:`atp_warp.tasks.imitation` serve the
mujoco C backends, and tests/test_myoarm.py compares the two."""

from __future__ import annotations

import warp as wp


@wp.struct
class MotionRefs:
    """The task's motion buffer (fixed for its lifetime): the references p_r, ṗ_r [frames, nq] and q_h [frames, 4]
    of every clip back to back, each clip's first frame and length."""

    p_r: wp.array2d(dtype=wp.float32)
    pd_r: wp.array2d(dtype=wp.float32)
    q_h: wp.array2d(dtype=wp.float32)
    start: wp.array(dtype=wp.int64)
    length: wp.array(dtype=wp.int64)


@wp.func
def _finite_or_zero(x: wp.float32):
    if wp.isnan(x) or wp.isinf(x):
        return wp.float32(0.0)
    return x


@wp.kernel(enable_backward=False)
def observation_kernel(qpos: wp.array2d(dtype=wp.float32), qvel: wp.array2d(dtype=wp.float32),
                       ten_l: wp.array2d(dtype=wp.float32), ten_v: wp.array2d(dtype=wp.float32),
                       force: wp.array2d(dtype=wp.float32), refs: MotionRefs, clip: wp.array(dtype=wp.int64),
                       frame: wp.array(dtype=wp.int64), mus_ten: wp.array(dtype=wp.int64),
                       f_max: wp.array(dtype=wp.float32), s_qvel: wp.float32, s_l: wp.float32, s_v: wp.float32,
                       s_f: wp.float32, out: wp.array2d(dtype=wp.float32)):
    """The state of eqn:RLstate, one thread per world: the batched twin of
    :func:`~atp_warp.tasks.imitation.fill_observation` (target frame, reference gathers, scalings, muscle-tendon
    gathers, non-finite → 0) with the same float32 operations in the same order (equal: tests/test_myoarm.py)."""
    w = wp.tid()
    c = clip[w]
    g = refs.start[c] + wp.min(frame[w] + wp.int64(1), refs.length[c] - wp.int64(1))
    n = qpos.shape[1]
    for i in range(n):
        p = qpos[w, i]
        pd = qvel[w, i]
        r = refs.p_r[g, i]
        rd = refs.pd_r[g, i]
        out[w, i] = _finite_or_zero(p)
        out[w, n + i] = _finite_or_zero(pd * s_qvel)
        out[w, 2 * n + i] = _finite_or_zero(r)
        out[w, 3 * n + i] = _finite_or_zero(rd * s_qvel)
        out[w, 4 * n + i] = _finite_or_zero(p - r)
        out[w, 5 * n + i] = _finite_or_zero((pd - rd) * s_qvel)
    k = 6 * n
    u = mus_ten.shape[0]
    for j in range(u):
        t = int(mus_ten[j])
        out[w, k + j] = _finite_or_zero(ten_l[w, t] * s_l)
        out[w, k + u + j] = _finite_or_zero(ten_v[w, t] * s_v)
        out[w, k + 2 * u + j] = _finite_or_zero(force[w, j] / f_max[j] * s_f)


@wp.kernel(enable_backward=False)
def evaluation_kernel(qpos: wp.array2d(dtype=wp.float32), qvel: wp.array2d(dtype=wp.float32),
                      act: wp.array2d(dtype=wp.float32), a: wp.array2d(dtype=wp.float32), refs: MotionRefs,
                      clip: wp.array(dtype=wp.int64), frame: wp.array(dtype=wp.int64),
                      episode_length: wp.array(dtype=wp.int64),
                      ind: wp.array(dtype=wp.int64), sigma_p: wp.array(dtype=wp.float32),
                      sigma_v: wp.array(dtype=wp.float32), lambda_a: wp.float32, a_div: wp.float32,
                      terminate_err: wp.float32, max_len: wp.int64,
                      mse_p: wp.array(dtype=wp.float32), mse_v: wp.array(dtype=wp.float32),
                      nan: wp.array(dtype=wp.bool), reward: wp.array(dtype=wp.float32),
                      a_norm: wp.array(dtype=wp.float32), sq_err_h: wp.array2d(dtype=wp.float32),
                      terminated: wp.array(dtype=wp.bool), time_out: wp.array(dtype=wp.bool),
                      done: wp.array(dtype=wp.bool), sums: wp.array(dtype=wp.float32),
                      nan_count: wp.array(dtype=wp.int32), stats: wp.array(dtype=wp.float32)):
    """One control step's outcome, one thread per world: the batched twin of
    :meth:`~atp_warp.tasks.imitation.ImitationTask._evaluate_torch` (tracking errors against the current frame,
    finite check, the reward, |e_h|², termination and time-out; float32 sums in index order, so equal to the torch
    path within rounding: tests/test_myoarm.py). ``done`` = terminated or timed out (the mask of the reset that
    follows, :func:`rsi_kernel`); ``sums`` (zeroed before) gathers Σ mse_p, Σ mse_v and the count over the finite
    worlds for :func:`adapt_sigma_kernel`; ``nan_count`` counts the non-finite worlds over the task's life;
    ``stats`` accumulates Σ|e_h|² [4] and the count over the finite worlds, and the terminations (the task's
    tracking statistics, ``ImitationTask.stats``)."""
    w = wp.tid()
    c = clip[w]
    g = refs.start[c] + frame[w]
    n = qpos.shape[1]
    sp = wp.float32(0.0)
    sv = wp.float32(0.0)
    bad = bool(False)
    for i in range(n):
        p = qpos[w, i]
        pd = qvel[w, i]
        if not (wp.isfinite(p) and wp.isfinite(pd)):
            bad = True
        ep = p - refs.p_r[g, i]
        ev = pd - refs.pd_r[g, i]
        sp += ep * ep
        sv += ev * ev
    sa = wp.float32(0.0)
    for j in range(a.shape[1]):
        if not wp.isfinite(act[w, j]):
            bad = True
        sa += a[w, j] * a[w, j]
    mp = sp / wp.float32(n)
    mv = sv / wp.float32(n)
    an = wp.sqrt(sa) / a_div
    mse_p[w] = mp
    mse_v[w] = mv
    nan[w] = bad
    a_norm[w] = an
    r = wp.exp(-mp / sigma_p[0]) + wp.exp(-mv / sigma_v[0]) - lambda_a * an
    reward[w] = wp.where(bad, wp.float32(0.0), r)
    worst = wp.float32(0.0)
    for k in range(ind.shape[0]):
        e = wp.where(bad, wp.float32(0.0), wp.abs(qpos[w, int(ind[k])] - refs.q_h[g, k]))
        sq_err_h[w, k] = e * e
        worst = wp.max(worst, e)
        if not bad:
            wp.atomic_add(stats, k, e * e)
    term = bad or worst > terminate_err
    tout = (not term) and (frame[w] >= refs.length[c] - wp.int64(1) or episode_length[w] >= max_len)
    terminated[w] = term
    time_out[w] = tout
    done[w] = term or tout
    if term:
        wp.atomic_add(stats, 5, wp.float32(1.0))
    if bad:
        wp.atomic_add(nan_count, 0, 1)
    else:
        wp.atomic_add(stats, 4, wp.float32(1.0))
        wp.atomic_add(sums, 0, mp)
        wp.atomic_add(sums, 1, mv)
        wp.atomic_add(sums, 2, wp.float32(1.0))


@wp.kernel(enable_backward=False)
def adapt_sigma_kernel(sums: wp.array(dtype=wp.float32), alpha_p: wp.float32, alpha_v: wp.float32,
                       sigma_p_min: wp.float32, sigma_v_min: wp.float32, ebar_p: wp.array(dtype=wp.float32),
                       ebar_v: wp.array(dtype=wp.float32), sigma_p: wp.array(dtype=wp.float32),
                       sigma_v: wp.array(dtype=wp.float32)):
    """The adaptive reward weights after a step, one thread, in place: ē ← (1−α)ē + α·mean(e²) over the finite
    worlds (ē kept when none is finite), σ ← max(σ_min, min(σ, ē)); the twin of
    :meth:`~atp_warp.tasks.imitation.ImitationTask._adapt_sigma` (the batch means summed by atomics, so equal to
    it within float32 rounding, in any order of the worlds)."""
    n = sums[2]
    mp = ebar_p[0]
    mv = ebar_v[0]
    if n > wp.float32(0.0):
        mp = sums[0] / n
        mv = sums[1] / n
    ebar_p[0] = (wp.float32(1.0) - alpha_p) * ebar_p[0] + alpha_p * mp
    ebar_v[0] = (wp.float32(1.0) - alpha_v) * ebar_v[0] + alpha_v * mv
    sigma_p[0] = wp.max(wp.min(sigma_p[0], ebar_p[0]), sigma_p_min)
    sigma_v[0] = wp.max(wp.min(sigma_v[0], ebar_v[0]), sigma_v_min)


@wp.kernel(enable_backward=False)
def pre_step_kernel(x: wp.array2d(dtype=wp.float32), offset: wp.float32, scale: wp.float32,
                    ctrl: wp.array2d(dtype=wp.float32), frame: wp.array(dtype=wp.int64),
                    episode_length: wp.array(dtype=wp.int64)):
    """Before a control step's physics, one thread per world: the excitations a = clip(offset + scale·x, 0, 1)
    written into the backend's ctrl, and the clock of the step (frame and episode length + 1); the twin of the
    first lines of :meth:`~atp_warp.tasks.imitation.ImitationTask.step`'s torch path."""
    w = wp.tid()
    for j in range(x.shape[1]):
        ctrl[w, j] = wp.clamp(offset + scale * x[w, j], wp.float32(0.0), wp.float32(1.0))
    frame[w] = frame[w] + wp.int64(1)
    episode_length[w] = episode_length[w] + wp.int64(1)


@wp.func
def _pick_clip(cdf: wp.array(dtype=wp.float32), t: wp.float32):
    """The first clip whose cumulative weight exceeds t (the last clip when none does): torch.searchsorted(cdf, t,
    right=True) clamped to the clips."""
    lo = int(0)
    hi = cdf.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[mid] > t:
            hi = mid
        else:
            lo = mid + 1
    return lo


@wp.kernel(enable_backward=False)
def rsi_kernel(mask: wp.array(dtype=wp.bool), u: wp.array2d(dtype=wp.float32), refs: MotionRefs,
               cdf: wp.array(dtype=wp.float32), G: wp.array2d(dtype=wp.float32),
               range_h: wp.array2d(dtype=wp.float32), noise: wp.float32, random_phase: wp.int32,
               clip: wp.array(dtype=wp.int64), frame: wp.array(dtype=wp.int64),
               episode_length: wp.array(dtype=wp.int64), qpos_in: wp.array2d(dtype=wp.float32),
               qvel_in: wp.array2d(dtype=wp.float32), act_in: wp.array2d(dtype=wp.float32)):
    """Reference-state initialisation of the worlds in ``mask``, one thread per world, from the step's uniforms
    u [N, 6] (clip, phase, 4 × noise): clip by the cumulative weights ``cdf`` (uniform or by duration), frame
    ⌊u·(length − 2)⌋ (0 without ``random_phase``), episode length 0, and the backend's staging state: q = G q_h
    with q_h = clamp(q_h,ref + noise·(2u − 1)) (q = p_r when noise is 0), q̇ = ṗ_r, relaxed activations. The twin
    of :meth:`~atp_warp.tasks.imitation.ImitationTask.reset_worlds` on torch (equal: tests/test_myoarm.py); the
    staging rows of other worlds are left as they are (the reset does not read them)."""
    w = wp.tid()
    if not mask[w]:
        return
    c = wp.int64(_pick_clip(cdf, u[w, 0] * cdf[cdf.shape[0] - 1]))
    f = wp.int64(0)
    if random_phase != 0:
        f = wp.int64(u[w, 1] * wp.float32(refs.length[c] - wp.int64(2)))
    clip[w] = c
    frame[w] = f
    episode_length[w] = wp.int64(0)
    g = refs.start[c] + f
    n = qpos_in.shape[1]
    if noise > wp.float32(0.0):
        q = wp.vec4f()
        for k in range(4):
            q[k] = wp.clamp(refs.q_h[g, k] + noise * (wp.float32(2.0) * u[w, 2 + k] - wp.float32(1.0)),
                            range_h[k, 0], range_h[k, 1])
        for i in range(n):
            qpos_in[w, i] = G[i, 0] * q[0] + G[i, 1] * q[1] + G[i, 2] * q[2] + G[i, 3] * q[3]
    else:
        for i in range(n):
            qpos_in[w, i] = refs.p_r[g, i]
    for i in range(qvel_in.shape[1]):
        qvel_in[w, i] = refs.pd_r[g, i]
    for j in range(act_in.shape[1]):
        act_in[w, j] = wp.float32(0.0)
