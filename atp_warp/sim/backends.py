"""Two backends of MyoArm-24 behind one small interface.

* :class:`BatchedBackend` — mujoco-warp, ``nworld`` worlds, the physics substeps captured in one CUDA graph on
  GPU (launched eagerly on Warp's CPU device), masked reset of chosen worlds (their observed outputs computed in
  a compact side batch when few reset: the other worlds keep the outputs of their last step), zero-copy torch
  views of the state and of the outputs the imitation MDP observes (``warp_views``: the same arrays for Warp
  kernels), per-world muscle strength.
* :class:`SingleBackend` — mujoco C, one ``MjData`` (used by ``play.py --backend cpu`` and ``hw/``).

Both expose the same attributes as torch tensors of shape ``[nworld, n]`` (``nworld = 1`` for the single
backend): ``qpos qvel act ctrl ten_length ten_velocity actuator_force qfrc_actuator``. On the single backend
they are views of the ``MjData`` numpy arrays (``torch.from_numpy`` shares memory), on the batched backend
views of the Warp arrays (``wp.to_torch`` shares memory), so writing into ``ctrl`` sets the controls.
"""

from __future__ import annotations

import contextlib
import dataclasses
import warnings

import mujoco
import numpy as np
import torch

from atp_warp.sim import myoarm

STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "ten_length", "ten_velocity", "actuator_force", "qfrc_actuator")
OUTPUT_FIELDS = ("ten_length", "ten_velocity", "actuator_force", "qfrc_actuator")  # recomputed by a reset


@dataclasses.dataclass
class BackendConfig:
    """Options shared by both backends (defaults: the MyoArm-24 model as built, 2 ms physics step)."""

    nworld: int = 1
    nsubsteps: int = 1  # physics steps per call of step()
    timestep: float | None = None  # None: the model's 2 ms
    device: str | None = None  # Warp device for the batched backend ("cpu", "cuda:0"); None: Warp's default
    njmax: int = 64  # constraint rows per world: 11 equalities + up to 15 joint limits (+ margin)
    graph: bool | None = None  # capture the substeps in a CUDA graph; None: on CUDA devices only
    reset_batch: int | None = None  # worlds whose outputs a masked reset recomputes in a compact batch
    # (BatchedBackend: when at most this many worlds reset, see its reset()); None: nworld // 32, at least 16;
    # 0: always over every world


def _model(cfg: BackendConfig) -> mujoco.MjModel:
    model = myoarm.build_model().__copy__()
    if cfg.timestep is not None:
        model.opt.timestep = cfg.timestep
    return model


class SingleBackend:
    """One MyoArm-24 on mujoco C (CPU, one core)."""

    def __init__(self, cfg: BackendConfig | None = None):
        self.cfg = cfg or BackendConfig()
        self.mjm = _model(self.cfg)
        self.mjd = mujoco.MjData(self.mjm)
        self.nworld = 1
        self.dt = self.mjm.opt.timestep * self.cfg.nsubsteps
        self._gain0 = self.mjm.actuator_gainprm[:, 2].copy()
        self._bias0 = self.mjm.actuator_biasprm[:, 2].copy()  # differs from _gain0 for one MyoArm muscle
        for name in STATE_FIELDS:
            setattr(self, name, torch.from_numpy(getattr(self.mjd, name)).unsqueeze(0))
        mujoco.mj_forward(self.mjm, self.mjd)

    def step(self, ctrl: torch.Tensor | np.ndarray | None = None) -> None:
        """Advance ``nsubsteps`` physics steps holding ``ctrl`` [1, 24] (or the current ctrl when None)."""
        if ctrl is not None:
            self.mjd.ctrl[:] = np.asarray(ctrl, dtype=np.float64).reshape(-1)
        for _ in range(self.cfg.nsubsteps):
            mujoco.mj_step(self.mjm, self.mjd)

    def reset(self, mask=None, qpos=None, qvel=None, act=None) -> None:
        """Reset (unless ``mask`` is given and False), set the given state ([n] or [1, n]), recompute outputs."""
        if mask is not None and not bool(np.asarray(mask).any()):
            return
        mujoco.mj_resetData(self.mjm, self.mjd)
        for name, value in (("qpos", qpos), ("qvel", qvel), ("act", act)):
            if value is not None:
                getattr(self.mjd, name)[:] = np.asarray(value, dtype=np.float64).reshape(-1)
        mujoco.mj_forward(self.mjm, self.mjd)

    def set_muscle_strength(self, scale) -> None:
        """Scale the peak isometric force of every muscle (scalar or [1, 24] / [24])."""
        s = np.asarray(scale, dtype=np.float64).reshape(-1)
        self.mjm.actuator_gainprm[:, 2] = self._gain0 * s
        self.mjm.actuator_biasprm[:, 2] = self._bias0 * s


class LoopBackend:
    """``nworld`` MyoArm-24 instances on mujoco C, stepped in a loop on one core.

    The CPU training path: on a machine without GPU it is ~5x faster than mujoco-warp on Warp's CPU device
    (``bench/physics.py``). The state fields are [N, n] torch tensors gathered after every step.
    """

    def __init__(self, cfg: BackendConfig | None = None):
        self.cfg = cfg or BackendConfig()
        self.nworld = self.cfg.nworld
        self.worlds = [SingleBackend(dataclasses.replace(self.cfg, nworld=1)) for _ in range(self.nworld)]
        self.mjm = self.worlds[0].mjm
        self.dt = self.worlds[0].dt
        for name in STATE_FIELDS:
            setattr(self, name, torch.zeros(self.nworld, getattr(self.worlds[0], name).shape[1], dtype=torch.float64))
        self._gather()

    def _gather(self, worlds=None) -> None:
        for w in worlds if worlds is not None else range(self.nworld):
            d = self.worlds[w].mjd
            for name in STATE_FIELDS:
                getattr(self, name)[w] = torch.from_numpy(getattr(d, name))

    def step(self, ctrl=None) -> None:
        c = self.ctrl.numpy() if ctrl is None else np.asarray(ctrl, dtype=np.float64)
        for w, s in enumerate(self.worlds):
            s.step(c[w][None])
        self._gather()

    def reset(self, mask=None, qpos=None, qvel=None, act=None) -> None:
        """Reset the worlds where ``mask`` [N] is True (all when None); state rows are [N, n], masked rows used."""
        idx = range(self.nworld) if mask is None else np.nonzero(np.asarray(mask))[0]
        for w in idx:
            rows = [None if v is None else np.asarray(v)[w] for v in (qpos, qvel, act)]
            self.worlds[w].reset(None, *rows)
        self._gather(idx)

    def set_muscle_strength(self, scale) -> None:
        arr = np.asarray(scale, dtype=np.float64)
        s = np.broadcast_to(arr[:, None] if arr.ndim == 1 else arr, (self.nworld, myoarm.NU))
        for w, world in enumerate(self.worlds):
            world.set_muscle_strength(s[w])


class _KeptScratch:
    """``warp`` as mujoco_warp's smooth / forward modules see it while :meth:`BatchedBackend._outputs` runs: the
    same module, except that ``zeros`` / ``empty`` hand out buffers kept from the first pass (``zeros`` clears
    its buffer with a memset). CUDA refuses memory allocations inside conditional graph bodies (the masked
    reset's two branches), and ``tendon``, ``transmission`` and ``fwd_actuation`` each allocate one scratch
    array per call. Within a pass the n-th request of a shape and dtype gets the n-th kept buffer."""

    def __init__(self, wp):
        self._wp, self._kept, self._used = wp, {}, {}

    def __getattr__(self, name):
        return getattr(self._wp, name)

    def _buffer(self, shape, dtype, device):
        key = ((shape,) if isinstance(shape, int) else tuple(shape), dtype, str(self._wp.get_device(device)))
        k = self._used[key] = self._used.get(key, 0) + 1
        bufs = self._kept.setdefault(key, [])
        if k > len(bufs):
            bufs.append(self._wp.empty(key[0], dtype=dtype, device=device))
        return bufs[k - 1]

    def empty(self, shape=None, dtype=float, device=None, **kw):
        if kw.get("requires_grad") or kw.get("pinned"):
            return self._wp.empty(shape, dtype=dtype, device=device, **kw)
        return self._buffer(shape, dtype, device)

    def zeros(self, shape=None, dtype=float, device=None, **kw):
        if kw.get("requires_grad") or kw.get("pinned"):
            return self._wp.zeros(shape, dtype=dtype, device=device, **kw)
        a = self._buffer(shape, dtype, device)
        a.zero_()
        return a

    @contextlib.contextmanager
    def installed(self, *modules):
        """This object as ``wp`` of ``modules`` for the block (one pass)."""
        saved = [mod.wp for mod in modules]
        self._used.clear()
        for mod in modules:
            mod.wp = self
        try:
            yield
        finally:
            for mod, w in zip(modules, saved):
                mod.wp = w


class BatchedBackend:
    """``nworld`` MyoArm-24 worlds on mujoco-warp."""

    def __init__(self, cfg: BackendConfig | None = None):
        import mujoco_warp as mjw
        import warp as wp

        self.cfg = cfg or BackendConfig()
        self._mjw, self._wp = mjw, wp
        import mujoco_warp._src.forward as fwd_src  # the two velocity kernels of fwd_velocity (see _outputs)
        from mujoco_warp._src import smooth as smooth_src

        from atp_warp.sim import backends_warp

        self._fwd_src, self._smooth_src, self._kernels = fwd_src, smooth_src, backends_warp
        self._scratch = _KeptScratch(wp)  # allocation-free mujoco_warp stages in _outputs
        self.mjm = _model(self.cfg)
        self.nworld = self.cfg.nworld
        self.dt = self.mjm.opt.timestep * self.cfg.nsubsteps
        mjd = mujoco.MjData(self.mjm)
        mujoco.mj_forward(self.mjm, mjd)
        self.device = wp.get_device(self.cfg.device)
        with wp.ScopedDevice(self.device):
            nw = self.nworld
            self.m = mjw.put_model(self.mjm, batch_sizes={"actuator_gainprm": nw, "actuator_biasprm": nw})
            self.d = mjw.put_data(self.mjm, mjd, nworld=nw, nconmax=1, njmax=self.cfg.njmax)
            self._reset_mask = wp.zeros(nw, dtype=bool)
            self._reset_count = wp.zeros(1, dtype=int)  # worlds in the mask, counted on the device
            self._branch = {b: wp.zeros(1, dtype=int) for b in ("compact", "full")}  # capture_if conditions
            self._keep = {f: wp.zeros_like(getattr(self.d, f)) for f in OUTPUT_FIELDS}  # full path: old outputs
            self._state_in = {f: wp.zeros_like(getattr(self.d, f)) for f in ("qpos", "qvel", "act")}
        for name in STATE_FIELDS:
            setattr(self, name, wp.to_torch(getattr(self.d, name)))
        self.warp_views = {name: getattr(self.d, name) for name in STATE_FIELDS}  # the same arrays, for kernels
        self._gainprm = wp.to_torch(self.m.actuator_gainprm)
        self._biasprm = wp.to_torch(self.m.actuator_biasprm)
        self._gain0 = self._gainprm[:, :, 2].clone()
        self._bias0 = self._biasprm[:, :, 2].clone()  # differs from _gain0 for one MyoArm muscle
        self._mask_t = wp.to_torch(self._reset_mask)
        self._state_in_t = {f: wp.to_torch(a) for f, a in self._state_in.items()}
        self._qpos0 = torch.as_tensor(self.mjm.qpos0, dtype=self.qpos.dtype, device=self.qpos.device)
        self.torch_device = self.qpos.device
        rb = self.cfg.reset_batch if self.cfg.reset_batch is not None else max(16, nw // 32)
        self.reset_batch = rb if 0 < rb < nw else 0
        if self.reset_batch:  # the compact batch: its own model (per-world muscle parameters) and data
            with wp.ScopedDevice(self.device):
                R = self.reset_batch
                self._m_r = mjw.put_model(self.mjm, batch_sizes={"actuator_gainprm": R, "actuator_biasprm": R})
                self._d_r = mjw.put_data(self.mjm, mjd, nworld=R, nconmax=1, njmax=self.cfg.njmax)
        with wp.ScopedDevice(self.device):  # world of each side-batch row, claimed on the device (claim_rows)
            self._r_idx = wp.zeros(max(self.reset_batch, 1), dtype=int)
        use_graph = self.cfg.graph if self.cfg.graph is not None else self.device.is_cuda
        self._graph = self._graph_reset = None
        self._forward()  # compile (or load from ~/.cache/warp) before any capture
        self._substeps()
        with wp.ScopedDevice(self.device):  # eager launches go to Warp's default device otherwise; every kernel
            self._masked_reset()  # of both branches once (the mask is empty: the state and outputs stay)
            self._full_outputs()
            if self.reset_batch:
                self._compact_outputs()
        if use_graph:
            self._graph = self._capture(self._substeps)
            if self.device.is_cpu or wp.is_conditional_graph_supported():  # CUDA ≥ 12.4 (CPU: Warp's recorded
                try:  # graphs); else the reset runs eagerly, its branch read on the host
                    self._graph_reset = self._capture(self._masked_reset)
                except RuntimeError as e:  # a driver that refuses the conditional nodes: eager, slower
                    warnings.warn(f"BatchedBackend: masked reset not captured ({type(e).__name__}: {e}); "
                                  "it runs eagerly", stacklevel=2)
        with wp.ScopedDevice(self.device):
            mjw.reset_data(self.m, self.d)  # every field at its default once; later resets set the state only
        self.reset()

    def _capture(self, fn):
        with self._wp.ScopedDevice(self.device), self._wp.ScopedCapture() as cap:
            fn()
        return cap.graph

    def _launch(self, graph, fn) -> None:
        if graph is not None:
            self._wp.capture_launch(graph)
        else:
            with self._wp.ScopedDevice(self.device):
                fn()

    def _substeps(self) -> None:
        with self._wp.ScopedDevice(self.device):
            for _ in range(self.cfg.nsubsteps):
                self._mjw.step(self.m, self.d)

    def _forward(self) -> None:
        with self._wp.ScopedDevice(self.device):
            self._mjw.forward(self.m, self.d)

    def _masked_reset(self) -> None:
        """The masked reset, one captured graph with two conditional branches: count the worlds in the mask and
        give each a row of the side batch (:func:`claim_rows`, on the device), set their state
        (:meth:`_state_kernel`), then recompute the outputs the observation reads (:meth:`_outputs`) in the side
        batch when 0 < count ≤ ``reset_batch`` (:meth:`_compact_outputs`) or over every world when more reset
        (:meth:`_full_outputs`). No host sync, so the host queues the next launches
        while the GPU runs (without capture, ``capture_if`` reads the condition on the host)."""
        wp, k, mask, count = self._wp, self._kernels, self._reset_mask, self._reset_count
        count.zero_()
        wp.launch(k.claim_rows, dim=self.nworld, inputs=[mask, self.reset_batch], outputs=[count, self._r_idx])
        wp.launch(k.reset_branches, dim=1, inputs=[count, self.reset_batch],
                  outputs=[self._branch["compact"], self._branch["full"]])
        self._state_kernel()
        if self.reset_batch:
            wp.capture_if(self._branch["compact"], on_true=self._compact_outputs)
        wp.capture_if(self._branch["full"], on_true=self._full_outputs)

    def _full_outputs(self) -> None:
        """The outputs of every world, then the worlds not in the mask get their old ones back (those of their
        last step, as on the compact path and on mujoco C, so that a world's observation does not depend on how
        many others reset)."""
        wp, k, d = self._wp, self._kernels, self.d
        for f, keep in self._keep.items():
            wp.launch(k.copy_rows, dim=keep.shape, inputs=[getattr(d, f)], outputs=[keep])
        self._outputs()
        for f, keep in self._keep.items():
            wp.launch(k.restore_rows, dim=keep.shape, inputs=[self._reset_mask, keep], outputs=[getattr(d, f)])

    def _state_kernel(self) -> None:
        """The state of the worlds in the mask: qpos, qvel, act from the staging arrays; time, ctrl, the solver's
        warm start, qacc, act_dot, qfrc_applied zeroed. ``mujoco_warp.reset_data`` also clears fields this backend
        never changes or that the next step recomputes before reading (M, contacts, constraint counts,
        xfrc_applied, mocap, eq_active, sensordata), at ~7 launches over every world; the reset runs on almost
        every control step, so it sets the integrated state only (equivalence with reset_data:
        tests/test_myoarm.py)."""
        d, si = self.d, self._state_in
        self._wp.launch(self._kernels.set_state, dim=d.nworld,
                        inputs=[self._reset_mask, si["qpos"], si["qvel"], si["act"]],
                        outputs=[d.time, d.qpos, d.qvel, d.act, d.ctrl, d.qacc_warmstart, d.qacc, d.act_dot,
                                 d.qfrc_applied])

    def _compact_outputs(self) -> None:
        """Side batch: gather the rows of the worlds in ``_r_idx`` (state, muscle parameters), compute their
        outputs, scatter them back to the worlds that reset (rows of other worlds are padding)."""
        wp, k, m, d, mr, dr, idx = self._wp, self._kernels, self.m, self.d, self._m_r, self._d_r, self._r_idx
        R = self.reset_batch
        for f in ("qpos", "qvel", "act"):
            wp.launch(k.gather_rows, dim=(R, getattr(d, f).shape[1]), inputs=[idx, getattr(d, f)],
                      outputs=[getattr(dr, f)])
        for f in ("actuator_gainprm", "actuator_biasprm"):
            wp.launch(k.gather_prm, dim=(R, getattr(m, f).shape[1]), inputs=[idx, getattr(m, f)],
                      outputs=[getattr(mr, f)])
        self._outputs(mr, dr)
        for f in OUTPUT_FIELDS:
            wp.launch(k.scatter_rows, dim=(R, getattr(d, f).shape[1]), inputs=[idx, self._reset_count,
                                                                                  getattr(dr, f)],
                      outputs=[getattr(d, f)])

    def _outputs(self, m=None, d=None) -> None:
        """Recompute what the observation reads after a reset — tendon lengths and velocities, actuator forces,
        qfrc_actuator — and nothing else: kinematics, tendons, transmission, the two velocity kernels of
        ``fwd_velocity`` and ``fwd_actuation``. Inertia, its factorisation, constraints, passive and bias forces
        (``fwd_position``/``fwd_velocity``'s other stages) are left to the next ``step``, which recomputes them
        anyway; this runs over every world on each control step with a reset (tested against a full
        ``forward`` in tests/test_myoarm.py). mujoco_warp's scratch arrays come from :class:`_KeptScratch`, so
        that no pass allocates (a condition of the conditional graph branches it runs in)."""
        wp, fwd, smooth = self._wp, self._fwd_src, self._smooth_src
        m, d = (self.m, self.d) if m is None else (m, d)
        with self._scratch.installed(smooth, fwd):
            smooth.kinematics(m, d)
            smooth.com_pos(m, d)
            smooth.tendon(m, d)
            smooth.transmission(m, d)
            wp.launch(fwd._actuator_velocity, dim=(d.nworld, m.nactuator),
                      inputs=[d.qvel, d.moment_rownnz, d.moment_rowadr, d.moment_colind, d.actuator_moment],
                      outputs=[d.actuator_velocity])
            wp.launch(fwd._tendon_velocity, dim=(d.nworld, m.ntendon),
                      inputs=[m.ten_J_rownnz, m.ten_J_rowadr, m.ten_J_colind, d.qvel, d.ten_J],
                      outputs=[d.ten_velocity])
            fwd.fwd_actuation(m, d)

    def step(self, ctrl: torch.Tensor | None = None) -> None:
        """Advance ``nsubsteps`` physics steps in every world holding ``ctrl`` [N, 24]."""
        if ctrl is not None:
            self.ctrl.copy_(ctrl)
        self._launch(self._graph, self._substeps)

    def reset(self, mask: torch.Tensor | None = None, qpos=None, qvel=None, act=None) -> None:
        """Reset the worlds where ``mask`` [N] is True (all when None) and write the given state.

        qpos / qvel / act are full [N, n] tensors or rows [n] (rows of unmasked worlds are ignored); absent, the
        model's qpos0 and zeros. The state is set over every world by one masked kernel; then the outputs the
        observation reads (:data:`OUTPUT_FIELDS`, :meth:`_outputs`) are recomputed, either over every world or,
        when at most ``reset_batch`` worlds reset, in the compact batch: the reset worlds' state and muscle
        parameters gathered into a small second model/data, its outputs computed and scattered back (the
        kinematics of every world cost ~0.6 of a physics step on an H100 at 8192 worlds, although ~1 % of the
        worlds reset per control step). Either way the worlds that do not reset keep their outputs. The branch
        is taken on the device (:meth:`_masked_reset`, one captured graph on CUDA): no host sync.
        """
        if mask is None:
            self._mask_t.fill_(True)
        else:
            self._mask_t.copy_(mask.to(self.torch_device, torch.bool) if torch.is_tensor(mask)
                               else torch.as_tensor(np.asarray(mask, bool), device=self.torch_device))
        for name, value, default in (("qpos", qpos, self._qpos0), ("qvel", qvel, None), ("act", act, None)):
            t = self._state_in_t[name]
            if value is None:
                t.copy_(default.expand_as(t)) if default is not None else t.zero_()
            else:
                t.copy_(torch.as_tensor(value, dtype=t.dtype, device=t.device).expand_as(t))
        self.reset_staged()

    @property
    def staging(self) -> dict:
        """The Warp arrays a reset reads — ``mask`` [N] and the state ``qpos``, ``qvel``, ``act`` [N, n] of the
        worlds in it — for a kernel that fills them on the device before :meth:`reset_staged` (the imitation
        task's :func:`~atp_warp.tasks.imitation_warp.rsi_kernel`); :meth:`reset` fills them from torch."""
        return {"mask": self._reset_mask, **self._state_in}

    def reset_staged(self) -> None:
        """The masked reset of what :attr:`staging` holds (rows of worlds outside the mask are not read)."""
        self._launch(self._graph_reset, self._masked_reset)

    def set_muscle_strength(self, scale) -> None:
        """Per-world scale of every muscle's peak isometric force: scalar, [N] or [N, 24]."""
        s = torch.as_tensor(scale, dtype=self._gain0.dtype, device=self.torch_device)
        if s.ndim == 1:
            s = s[:, None]
        self._gainprm[:, :, 2] = self._gain0 * s
        self._biasprm[:, :, 2] = self._bias0 * s


def make_backend(kind: str, cfg: BackendConfig | None = None):
    """``"single"`` (mujoco C, one world), ``"loop"`` (mujoco C, N worlds) or ``"batched"`` (mujoco-warp)."""
    if kind == "single":
        return SingleBackend(cfg)
    if kind == "loop":
        return LoopBackend(cfg)
    if kind == "batched":
        return BatchedBackend(cfg)
    raise ValueError(f"unknown backend {kind!r} (single | loop | batched)")
