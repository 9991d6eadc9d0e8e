"""MJCF geoms -> viser meshes, one node per (body, colour), posed from ``MjData`` each frame.

Primitive geoms (box, sphere, ellipsoid, capsule, cylinder) are tessellated with trimesh and
meshes come from ``model.mesh_vert/mesh_face``; planes are skipped (the page has a grid). Geoms of
one body with one colour are merged into a single mesh in the body frame, so a 15-body device costs
about 15 pose updates per frame (~45 us each, shared/notes/viewer-and-recording.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ModelVisual", "geom_mesh", "add_model"]


def _quat_to_mat(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = q_wxyz
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def geom_mesh(model, geom_id: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices (V, 3) [m] in the geom frame, faces (F, 3)) of one geom, or None (planes, unknown)."""
    import mujoco
    import trimesh

    gt = int(model.geom_type[geom_id])
    size = model.geom_size[geom_id]
    G = mujoco.mjtGeom
    if gt == G.mjGEOM_BOX:
        m = trimesh.creation.box(extents=2.0 * size)
    elif gt == G.mjGEOM_SPHERE:
        m = trimesh.creation.icosphere(subdivisions=2, radius=float(size[0]))
    elif gt == G.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        m.vertices = m.vertices * size
    elif gt == G.mjGEOM_CAPSULE:
        m = trimesh.creation.capsule(height=2.0 * float(size[1]), radius=float(size[0]), count=[12, 12])
    elif gt == G.mjGEOM_CYLINDER:
        m = trimesh.creation.cylinder(radius=float(size[0]), height=2.0 * float(size[1]), sections=24)
    elif gt == G.mjGEOM_MESH:
        mid = int(model.geom_dataid[geom_id])
        v0, nv = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        f0, nf = int(model.mesh_faceadr[mid]), int(model.mesh_facenum[mid])
        return model.mesh_vert[v0 : v0 + nv].astype(np.float64), model.mesh_face[f0 : f0 + nf].astype(np.int32)
    else:
        return None
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int32)


@dataclass
class ModelVisual:
    """The viser nodes of one model: ``bodies[i]`` is posed from ``data.xpos/xquat[body_ids[i]]``."""

    root: str
    body_ids: np.ndarray
    handles: list = field(default_factory=list)
    scale: float = 1.0
    """Geometric magnification applied to vertices and body positions (relative to the root)."""
    origin_m: np.ndarray | None = None
    """(3,) [m] model point placed at the root (subtracted before scaling)."""

    def update(self, data, *, offset_m: np.ndarray | None = None, motion_gain: float = 1.0,
               home_xpos: np.ndarray | None = None) -> None:
        """Pose every body from ``data``.

        Args:
            data: the model's ``MjData``.
            offset_m: (3,) [m] added to every body position (unused when the root node carries it).
            motion_gain: displacement magnification about ``home_xpos`` (slave: micrometres -> cm).
            home_xpos: (nbody, 3) [m] body positions at home, needed when ``motion_gain != 1``.
        """
        xpos = data.xpos[self.body_ids]
        if motion_gain != 1.0 and home_xpos is not None:
            h = home_xpos[self.body_ids]
            xpos = h + motion_gain * (xpos - h)
        if self.origin_m is not None:
            xpos = xpos - self.origin_m
        if self.scale != 1.0:
            xpos = xpos * self.scale
        if offset_m is not None:
            xpos = xpos + offset_m
        xquat = data.xquat[self.body_ids]
        for h, p, q in zip(self.handles, xpos, xquat):
            h.position = p
            h.wxyz = q


def add_model(scene, model, data, root: str, *, skip_groups: tuple[int, ...] = (3, 4, 5),
              position_m=(0.0, 0.0, 0.0), scale: float = 1.0, static_bodies: bool = False,
              origin_m=None, body_filter=None, geom_filter=None) -> ModelVisual:
    """Add every visible geom of ``model`` under the viser node ``root``.

    Args:
        scene: ``server.scene`` (or a client's).
        model, data: the MuJoCo model and a data whose ``xpos``/``xquat`` are current.
        root: node name, e.g. ``"/master"``; it carries ``position_m`` and ``scale``.
        skip_groups: geom groups not drawn (MuJoCo convention: 3+ are collision/hidden).
        position_m: (3,) [m] where the model's world origin is placed in the page.
        scale: geometric magnification of the whole model (the slave is micrometre-sized).
        static_bodies: also create nodes for bodies welded to the world (always drawn once).
        origin_m: (3,) [m] model point placed at ``position_m`` (default the model's origin).
        body_filter: ``name -> bool``, bodies to draw (e.g. one device of a two-device scene).
        geom_filter: ``name -> bool``, geoms to draw among those bodies' geoms.

    Returns:
        The ``ModelVisual`` whose ``update(data)`` poses the moving bodies.
    """
    # Magnification is baked into vertices and positions (a frame's scale is not applied to its
    # children by every viser client version).
    scene.add_frame(root, show_axes=False, position=tuple(position_m))
    groups: dict[tuple[int, tuple[int, ...]], list[tuple[np.ndarray, np.ndarray]]] = {}
    import mujoco

    origin = np.zeros(3) if origin_m is None else np.asarray(origin_m, dtype=float)
    for g in range(model.ngeom):
        if int(model.geom_group[g]) in skip_groups or model.geom_rgba[g, 3] == 0.0:
            continue
        body_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])) or ""
        if body_filter is not None and not body_filter(body_name):
            continue
        if geom_filter is not None and not geom_filter(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""):
            continue
        mesh = geom_mesh(model, g)
        if mesh is None:
            continue
        v, f = mesh
        R = _quat_to_mat(model.geom_quat[g])
        v = v @ R.T + model.geom_pos[g]
        rgb = tuple(int(c) for c in np.clip(model.geom_rgba[g, :3] * 255, 0, 255))
        groups.setdefault((int(model.geom_bodyid[g]), rgb), []).append((v, f))
    visual = ModelVisual(root=root, body_ids=np.zeros(0, dtype=int), scale=float(scale),
                         origin_m=origin if origin_m is not None else None)
    ids = []
    for (body, rgb), parts in sorted(groups.items()):
        verts, faces, off = [], [], 0
        for v, f in parts:
            verts.append(v)
            faces.append(f + off)
            off += v.shape[0]
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body) or f"body{body}"
        h = scene.add_mesh_simple(
            f"{root}/{name.replace('/', '_')}_{rgb[0]:02x}{rgb[1]:02x}{rgb[2]:02x}",
            (scale * np.concatenate(verts)).astype(np.float32),
            np.concatenate(faces).astype(np.uint32),
            color=rgb,
            flat_shading=True,
            # Shadow maps dominate the frame time of software WebGL (headless CI) for little gain.
            cast_shadow=False,
            receive_shadow=False,
            position=tuple(scale * (data.xpos[body] - origin)),
            wxyz=tuple(data.xquat[body]),
        )
        if body != 0 and (static_bodies or int(model.body_weldid[body]) != 0):
            ids.append(body)
            visual.handles.append(h)
    visual.body_ids = np.array(ids, dtype=int)
    return visual
