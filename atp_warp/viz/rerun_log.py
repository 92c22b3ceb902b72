"""rerun logging of MyoArm-24 rollouts: body poses with the model's meshes/geoms, tendon paths, activations,
joint angles against the reference, and any named scalar series (torques, tank energies, anomaly scores).

Usage::

    log = RolloutLogger(model, "out/rollout.rrd")
    for t ...: log.frame(t, mjdata, q_ref=q_ref_h, scalars={"tau_h/elbow": ...})
    log.close()   # the .rrd is written to a temp name and renamed on close (nothing half-written)
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr

from atp_warp.sim import myoarm


def _geom_mesh(model: mujoco.MjModel, g: int):
    """Vertices and triangles of geom g in its own frame (mesh geoms and primitive fallbacks)."""
    gtype = model.geom_type[g]
    if gtype == mujoco.mjtGeom.mjGEOM_MESH:
        mid = model.geom_dataid[g]
        va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return model.mesh_vert[va : va + vn].copy(), model.mesh_face[fa : fa + fn].copy()
    size = model.geom_size[g]
    if gtype in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        r = size if gtype == mujoco.mjtGeom.mjGEOM_ELLIPSOID else np.full(3, size[0])
        return _uv_sphere(r)
    if gtype in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
        v, f = _uv_sphere(np.array([size[0], size[0], size[0]]))
        v[:, 2] += np.sign(v[:, 2]) * size[1]  # stretch the sphere into a capsule
        return v, f
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * size
        f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
        return c, f
    return None


def _uv_sphere(r: np.ndarray, n: int = 8):
    th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n))
    v = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3) * r
    idx = np.arange(2 * n * n).reshape(2 * n, n)
    f = [[idx[i, j], idx[(i + 1) % (2 * n), j], idx[i, j + 1]] for i in range(2 * n) for j in range(n - 1)]
    f += [[idx[(i + 1) % (2 * n), j], idx[(i + 1) % (2 * n), j + 1], idx[i, j + 1]] for i in range(2 * n) for j in range(n - 1)]
    return v, np.array(f)


class RolloutLogger:
    """Writes one rollout of a MuJoCo model (MyoArm-24 by default) to an ``.rrd`` file."""

    def __init__(self, model: mujoco.MjModel, path: str | os.PathLike, app_id: str = "atp_warp"):
        self.model = model
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp")
        self.rec = rr.RecordingStream(app_id)
        self.rec.save(str(self._tmp))
        self._geoms = [g for g in range(model.ngeom) if model.geom_rgba[g, 3] > 0 and model.geom_group[g] < 3]
        self._static_logged = False

    def _log_static(self) -> None:
        m = self.model
        for g in self._geoms:
            mesh = _geom_mesh(m, g)
            if mesh is None:
                continue
            v, f = mesh
            color = (np.clip(m.geom_rgba[g], 0, 1) * 255).astype(np.uint8)
            self.rec.log(f"world/geoms/{g}", rr.Mesh3D(vertex_positions=v, triangle_indices=f, albedo_factor=color),
                         static=True)
        self._static_logged = True

    def frame(self, t: float, data: mujoco.MjData, q_ref=None, scalars: dict[str, float] | None = None) -> None:
        """Log the state of ``data`` at time ``t`` [s]; q_ref [4] is the reference of the 4 coordinates."""
        if not self._static_logged:
            self._log_static()
        m, rec = self.model, self.rec
        rec.set_time("sim_time", duration=float(t))
        for g in self._geoms:
            q = np.empty(4)
            mujoco.mju_mat2Quat(q, data.geom_xmat[g])
            rec.log(f"world/geoms/{g}", rr.Transform3D(translation=data.geom_xpos[g], quaternion=q[[1, 2, 3, 0]]))
        strips = []
        for t_id in range(m.ntendon):
            a, n = data.ten_wrapadr[t_id], data.ten_wrapnum[t_id]
            pts = data.wrap_xpos.reshape(-1, 3)[a : a + n]
            obj = data.wrap_obj.reshape(-1)[a : a + n]
            pts = pts[obj != -2] if n else pts  # -2: pulley markers carry no point
            if len(pts) >= 2:
                strips.append(pts.copy())
        if strips:
            rec.log("world/tendons", rr.LineStrips3D(strips, radii=0.002, colors=[200, 30, 30]))
        names = myoarm.info().muscle_names if m.nu == myoarm.NU else [m.actuator(i).name for i in range(m.nu)]
        for i, name in enumerate(names):
            rec.log(f"activation/{name}", rr.Scalars(float(data.act[i]) if m.na else float(data.ctrl[i])))
        if m.nq == myoarm.NQ:
            q_h = data.qpos[myoarm.info().independent_idx]
            for k, name in enumerate(myoarm.INDEPENDENT):
                rec.log(f"joints/{name}/q", rr.Scalars(float(q_h[k])))
                if q_ref is not None:
                    rec.log(f"joints/{name}/q_ref", rr.Scalars(float(q_ref[k])))
        for key, value in (scalars or {}).items():
            rec.log(key, rr.Scalars(float(value)))

    def close(self) -> Path:
        """Flush and move the recording to its final name."""
        self.rec.flush()
        rr.disconnect(self.rec) if hasattr(rr, "disconnect") else None
        os.replace(self._tmp, self.path)
        return self.path
