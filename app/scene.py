"""The 3-D scene: one viser node per layer, updated only where something changed.

Every layer lives under its own group node (``/terrain``, ``/chessboard``,
``/occupancy``, ``/cells``, ``/graph``, ``/via_points``, ``/path``, ``/robot``,
``/trajectory``, ``/goal``, ``/auxiliary``) so a visibility toggle is one
message.  The elevation mesh is split into world-anchored tiles and a tile is
resent only when its heights (or its colouring) changed (VISER_NOTES.md);
grids are PNG image quads upscaled with ``np.repeat``; every other layer is
compared with what was last sent and skipped when equal.
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass, field

import numpy as np
import trimesh

from app import colors, layers

LAYERS = ("terrain", "chessboard", "occupancy", "cells", "graph", "via_points", "path", "robot",
          "trajectory", "goal", "auxiliary", "inspect", "bounds")
DEFAULT_VISIBLE = {"occupancy": False, "graph": False}
TILE_CELLS = 32
#: chessboard class -> node name under /chessboard (one plain mesh per class colour)
CLASS_NODES = {1: "free_good", 2: "obstacle_good", 3: "free_poor", 4: "occupied_poor"}


@dataclass
class FrameView:
    """Everything the scene shows for one frame (built by the worker)."""

    k: int
    emap: object = None                 # ElevationMap
    analysis: object = None             # Analysis (chessboard, occupancy, decomposition)
    plan: object = None                 # Plan or None
    T_world_camera: np.ndarray | None = None
    camera: object = None               # CameraModel
    pose: tuple | None = None           # (x, y, yaw)
    trajectory: np.ndarray | None = None
    goal: tuple | None = None
    color_mode: str = "height"          # "height" | "class"
    zrange: tuple = (0.0, 1.0)
    show_raw: bool = True
    show_inflated: bool = True
    budget_limited: bool = False        # playing: bound the mesh tiles sent per update
    stats: dict = field(default_factory=dict)


def glb_bytes(mesh: trimesh.Trimesh, unlit: bool = False) -> bytes:
    """GLB of a mesh; ``unlit`` marks its material KHR_materials_unlit (the browser then skips
    per-pixel lighting, several times cheaper in software WebGL; shade the colours beforehand)."""
    with io.BytesIO() as buf:
        mesh.export(buf, file_type="glb")
        data = buf.getvalue()
    return _glb_unlit(data) if unlit else data


def _glb_unlit(glb: bytes) -> bytes:
    """Give every primitive of a GLB one unlit vertex-coloured material (glTF 2.0, KHR_materials_unlit)."""
    import json
    import struct
    n = struct.unpack_from("<I", glb, 12)[0]
    doc = json.loads(glb[20:20 + n])
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                  "roughnessFactor": 1.0},
                         "extensions": {"KHR_materials_unlit": {}}, "doubleSided": True}]
    doc["extensionsUsed"] = sorted(set(doc.get("extensionsUsed", [])) | {"KHR_materials_unlit"})
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            prim["material"] = 0
    rest = glb[20 + n:]                                   # the BIN chunk, unchanged
    m = struct.unpack_from("<I", rest, 0)[0] if len(rest) >= 8 else 0
    return _glb_pack(doc, rest[8:8 + m])


def _glb_pack(doc: dict, buffer: bytes) -> bytes:
    """GLB (glTF 2.0 binary) of a JSON document and its binary buffer (b"" for none): the JSON chunk
    padded with spaces, the BIN chunk with zeros, to 4 bytes."""
    import json
    import struct
    js = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
    js += b" " * (-len(js) % 4)
    out = struct.pack("<I4s", len(js), b"JSON") + js
    if buffer:
        buffer = buffer + b"\0" * (-len(buffer) % 4)
        out += struct.pack("<I4s", len(buffer), b"BIN\0") + buffer
    return struct.pack("<4sII", b"glTF", 2, 12 + len(out)) + out


def lines_glb(segs: np.ndarray, rgb) -> bytes:
    """GLB of line segments (N, 2, 3) as one glTF ``LINES`` primitive in one unlit colour.

    The browser draws it as plain 1-pixel GL lines in one draw call.  viser's own line
    segments are screen-width quads, one instance per segment: in software WebGL the 579
    segments of the default demo's cell outlines cost 8-13 ms of a 57-58 ms frame that
    way, and less than the run-to-run noise as GL lines (``scripts/bench_app.py --only
    frame``, headless Chromium, 1280x720).
    """
    pos = np.ascontiguousarray(np.asarray(segs, dtype=np.float32).reshape(-1, 3))
    if len(pos) == 0:
        raise ValueError("lines_glb: no segments")
    blob = pos.tobytes()
    color = [float(c) / 255.0 for c in rgb[:3]] + [1.0]
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": 1, "material": 0}]}],
           "materials": [{"pbrMetallicRoughness": {"baseColorFactor": color, "metallicFactor": 0.0,
                                                   "roughnessFactor": 1.0},
                          "extensions": {"KHR_materials_unlit": {}}}],
           "extensionsUsed": ["KHR_materials_unlit"],
           "buffers": [{"byteLength": len(blob)}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(blob), "target": 34962}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": int(len(pos)), "type": "VEC3",
                          "min": pos.min(axis=0).tolist(), "max": pos.max(axis=0).tolist()}]}
    return _glb_pack(doc, blob)


class SceneView:
    """Owns the scene nodes of one viser server (shared by every tab)."""

    def __init__(self, server, tile_cells: int = TILE_CELLS, height_tol_m: float = 0.01, tile_budget: int = 4,
                 mesh_stride: int = 1, unlit: bool = False, mesh_error_m: float = 0.0, gl_lines: bool = False):
        self.server = server
        self.mesh_stride = int(mesh_stride)      # 2: every other map cell in the mesh (4x fewer triangles)
        # > 0: flat ground drawn with larger triangles, within this height error (elevation_mesh's
        # max_error_m); 0.01 halves the demo terrain's triangles, which software WebGL pays per triangle
        self.mesh_error_m = float(mesh_error_m)
        # True: outlines that change with the map are 1-pixel GL lines while the scene is still (_outline;
        # far cheaper in software WebGL); False: always viser's anti-aliased screen-width segments
        self.gl_lines = bool(gl_lines)
        self.unlit = bool(unlit)                 # terrain shaded into its colours, drawn without lighting
        # toon shading (diffuse only, in bands) draws the flat cells like the standard material but
        # about 7 % cheaper per frame in software WebGL; the lit default elsewhere
        self.chess_material = "toon3" if self.unlit else "standard"
        self.height_tol_m = height_tol_m
        self.tile_budget = tile_budget
        self.scene = server.scene
        self.tile_cells = tile_cells
        self.visible = {name: DEFAULT_VISIBLE.get(name, True) for name in LAYERS}
        self._groups = {}
        self._tiles: dict[tuple[int, int], tuple] = {}   # key -> (heights sent, handle, colouring)
        self._sent: dict[str, object] = {}                            # layer -> fingerprint of last send
        self._stale: set[str] = set()      # hidden layers that skipped an update
        self.last_stats: dict = {}
        self._zfill = 0.0
        self._map_fp = None
        self.drawn_occupancy = None        # the OccupancyGrid the clients show (tests)
        # display origin (world x, y) subtracted from everything sent: the browser draws in float32,
        # which steps by 0.5 m at UTM northings (see set_origin); (0, 0) for poses near the world origin
        self.origin = np.zeros(2)
        for name in LAYERS:
            self._groups[name] = self.scene.add_frame(f"/{name}", show_axes=False, visible=self.visible[name])

    # ------------------------------------------------------------ control
    def set_visible(self, name: str, on: bool) -> None:
        """Show or hide a layer.

        A hidden layer is not updated (nothing is sent for it).  Shown again, it
        appears at once when nothing changed while it was hidden; otherwise it
        appears with the next :meth:`update`, which first brings it up to date
        (the user never sees a stale layer).  The caller asks for that update.
        """
        self.visible[name] = bool(on)
        if not on or name not in self._stale:
            self._groups[name].visible = bool(on)

    def set_origin(self, xy) -> None:
        """Draw relative to world point ``xy`` from now on (what was drawn relative to another is removed)."""
        o = np.asarray(xy, dtype=np.float64).reshape(2)
        if not np.array_equal(o, self.origin):
            self.clear()
            self.origin = o

    def to_display(self, xyz) -> np.ndarray:
        """World points (..., 3) -> the scene's coordinates (float64; x, y less the display origin)."""
        return self._shifted(xyz, -1.0)

    def to_world(self, xyz) -> np.ndarray:
        """The scene's coordinates (..., 3), e.g. a click ray's origin or the camera -> world points."""
        return self._shifted(xyz, 1.0)

    def _shifted(self, xyz, sign: float) -> np.ndarray:
        a = np.array(xyz, dtype=np.float64)
        a[..., :2] += sign * self.origin
        return a

    def clear(self) -> None:
        """Forget everything drawn (a new recording)."""
        for t in self._tiles.values():
            t[1].remove()
        self._tiles.clear()
        for key in list(self._sent):
            h = self.scene.get_handle_by_name(key)
            if h is not None:
                h.remove()
        self._sent.clear()
        self._stale.clear()

    def _changed(self, node: str, fp) -> bool:
        layer = node.split("/")[1]
        if not self.visible.get(layer, True):
            if self._sent.get(node) != fp:
                self._sent.pop(node, None)        # stale while hidden: redraw when shown
                self._stale.add(layer)
            return False
        if self._sent.get(node) == fp:
            return False
        self._sent[node] = fp
        return True

    # ------------------------------------------------------------ drawing
    def update(self, v: FrameView) -> dict:
        """Send what changed since the last update; returns counts and ms."""
        t0 = time.perf_counter()
        st = {"tiles_sent": 0, "tiles_total": 0}
        # the height of unknown cells under draped lines, computed once per update (a median over the map)
        self._zfill = layers.fill_z(v.emap) if v.emap is not None else 0.0
        # what the lines draped on the map depend on (content, not identity: the session rebuilds the
        # maps of past frames on request, and a freed map's id() can be reused)
        self._map_fp = (None if v.emap is None else
                        (v.emap.geometry, hash(np.ascontiguousarray(v.emap.height).tobytes())))
        with self.server.atomic():
            if v.emap is not None and self.visible["terrain"]:
                self._draw_terrain(v, st)
            elif v.emap is not None:
                self._stale.add("terrain")
            if v.analysis is not None:
                self._draw_analysis(v)
            self._draw_plan(v)
            self._draw_robot(v)
            for name in list(self._stale):        # shown again and now up to date
                if self.visible[name]:
                    self._stale.discard(name)
                    self._groups[name].visible = True
        # send the update now, ahead of the side panel's messages that follow it (otherwise it
        # can wait for the end of viser's 1/60 s send window)
        self.server.flush()
        st["draw_ms"] = (time.perf_counter() - t0) * 1000.0
        self.last_stats = st
        return st

    def _draw_terrain(self, v: FrameView, st: dict) -> None:
        """Resend the tiles whose heights moved by more than ``height_tol_m`` (or whose
        known cells or colouring changed); at most ``tile_budget`` per update, most
        changed first, the rest follow in the next updates."""
        from pipeline.elevation import elevation_mesh
        emap = v.emap
        cb = v.analysis.chessboard if (v.analysis is not None and v.color_mode == "class") else None
        mode_fp = (v.color_mode, v.zrange, None if cb is None else hash(np.asarray(cb.cls).tobytes()),
                   self.mesh_stride, self.unlit, self.mesh_error_m)
        keys = layers.tile_keys(emap.geometry, self.tile_cells)
        seen = set()
        todo = []
        for ti, tj, rows, cols in keys:
            key = (ti, tj)
            seen.add(key)
            sub = layers.sub_map(emap, rows, cols, self.mesh_stride)
            h = sub.height
            old = self._tiles.get(key)
            score = layers.tile_change(None if old is None else old[0], h, self.height_tol_m)
            if old is not None and old[2] != mode_fp:
                score = max(score, 1.0)
            if score > 0 and np.isfinite(h).any():
                todo.append((score, key, sub))
            elif old is not None and not np.isfinite(h).any():   # nothing known here at this frame
                self._tiles.pop(key)[1].remove()
        todo.sort(key=lambda t: -t[0])
        budget = self.tile_budget if v.budget_limited else len(todo)
        for score, key, sub in todo[:budget]:
            labels = None
            if cb is not None and self.mesh_error_m > 0:    # a merged block keeps one class colour
                X, Y = sub.geometry.cell_centers()
                labels = layers.sample_grid(cb.geometry, cb.cls, np.column_stack([X.ravel(), Y.ravel()]),
                                            fill=0).reshape(X.shape)
            mesh = elevation_mesh(sub, max_error_m=self.mesh_error_m, labels=labels)
            if len(mesh.faces) == 0:
                if key in self._tiles:                  # known cells, but too few for a face
                    self._tiles.pop(key)[1].remove()
                continue
            vc = (layers.vertex_colors_by_class(mesh.vertices, cb) if cb is not None else
                  layers.vertex_colors_by_height(mesh.vertices, *v.zrange))
            if self.unlit:
                vc = layers.hillshade(vc, mesh.vertex_normals)
            mesh.visual.vertex_colors = vc
            if self.origin.any():
                mesh.apply_translation((-self.origin[0], -self.origin[1], 0.0))
            name = f"/terrain/tile_{key[0]}_{key[1]}".replace("-", "m")
            data = glb_bytes(mesh, unlit=self.unlit)
            old = self._tiles.get(key)          # (a tile's handle leaves _tiles when it is removed)
            if old is not None:
                h = old[1]
                h.glb_data = data       # same node, new mesh: one message, no re-mount in the client
            else:
                h = self.scene.add_glb(name, data, cast_shadow=False, receive_shadow=False)
            self._tiles[key] = (sub.height.copy(), h, mode_fp)
            st["tiles_sent"] += 1
        st["tiles_pending"] = max(len(todo) - budget, 0)
        for key in [k for k in self._tiles if k not in seen]:   # map shrank (scrubbed back)
            self._tiles.pop(key)[1].remove()
        st["tiles_total"] = len(self._tiles)

    def _draw_analysis(self, v: FrameView) -> None:
        an = v.analysis
        cb = an.chessboard
        zlift = 0.02
        fp = hash((np.asarray(cb.cls).tobytes(), np.asarray(cb.plane).tobytes(), cb.geometry))
        if self._changed("/chessboard/planes", fp):
            for c, (verts, faces) in layers.chessboard_class_meshes(cb, lift=zlift, origin=self.origin).items():
                name = f"/chessboard/{CLASS_NODES[c]}"
                h = self.scene.get_handle_by_name(name)
                if len(faces) == 0:
                    if h is not None:
                        h.visible = False
                    continue
                if h is None:
                    self.scene.add_mesh_simple(name, verts, faces, color=colors.CLASS_COLORS[c][1],
                                               material=self.chess_material, cast_shadow=False,
                                               receive_shadow=False)
                    self._sent[name] = True
                else:       # same node, new geometry: sent together (atomic), no re-mount in the client
                    h.vertices = verts
                    h.faces = faces
                    h.visible = True
        occ = an.occupancy
        z_over = float(v.zrange[1]) + 0.05
        fp = hash((np.asarray(occ.occupied).tobytes(), np.asarray(occ.raw).tobytes(), occ.geometry,
                   v.show_raw, v.show_inflated, z_over))
        if self._changed("/occupancy/grid", fp):
            img = layers.occupancy_image(occ.occupied, occ.raw, v.show_inflated, v.show_raw, occ.unknown)
            f = layers.upscale_factor(img.shape, 1024, 4)
            pl = layers.image_placement(occ.geometry, z_over, self.origin)
            self.scene.add_image("/occupancy/grid", layers.upscale(img, f), pl["render_width"],
                                 pl["render_height"], format="png", position=pl["position"],
                                 cast_shadow=False, receive_shadow=False)
        if self.visible["occupancy"]:
            self.drawn_occupancy = occ      # what the clients show (sent now or unchanged)
        dec = an.decomposition
        polys = layers.cell_polygons(dec)
        fp = hash((np.asarray(polys).tobytes(), self._map_fp))
        # --light mode while playing: viser's segments instead of GL lines (see _outline), and the cells'
        # edges undivided (corners draped only): half the segments to draw
        light_playing = self.gl_lines and bool(v.budget_limited)
        gl = self.gl_lines and not light_playing
        if self._changed("/cells/outlines", (fp, light_playing)):
            step = None if light_playing else 0.5
            segs = layers.lift_segments(v.emap, layers.polygon_segments(polys, step=step), 0.05, self._zfill,
                                        self.origin)
            self._outline("/cells/outlines", segs, colors.CELL_OUTLINE_RGB, 1.5, gl)
        if self._changed("/graph/edges", (fp, light_playing)):
            gseg3 = layers.lift_segments(v.emap, layers.graph_segments(dec), 0.08, self._zfill, self.origin)
            self._outline("/graph/edges", gseg3, colors.GRAPH_RGB, 2.0, gl)

    def _draw_plan(self, v: FrameView) -> None:
        p = v.plan
        emap = v.emap
        if v.goal is not None:
            g = layers.drape(emap, np.asarray([v.goal]), 0.1, self._zfill)[0]
            if self._changed("/goal/marker", tuple(np.round(g, 4))):  # noqa: SIM102
                self._flag("/goal", g, 0.6, 0.11, colors.GOAL_RGB)
        else:
            self._remove("/goal/marker")
            self._remove("/goal/pole")
        if p is None:
            for n in ("/path/spline", "/via_points/points", "/auxiliary/marker", "/auxiliary/pole"):
                self._remove(n)
            return
        path = np.asarray(p.path, dtype=np.float64).reshape(-1, 3)
        fp = hash((path.tobytes(), p.status, self._map_fp))
        if self._changed("/path/spline", fp):
            if len(path) >= 2:
                pts = self.to_display(layers.drape(emap, path[:, :2], 0.08, self._zfill)).astype(np.float32)
                # thin to <= 80 control points: the spline is smooth between them
                if len(pts) > 80:
                    pts = pts[np.linspace(0, len(pts) - 1, 80).round().astype(int)]
                rgb = tuple(colors.PATH_RGB.get(p.status, (0, 230, 255)))
                h = self.scene.get_handle_by_name("/path/spline")
                if h is None:
                    self.scene.add_spline_catmull_rom("/path/spline", pts, color=rgb, thickness=4.0,
                                                      thickness_units="screen")
                else:       # same node, new control points: no re-mount in the client
                    h.points = pts
                    h.color = rgb
            else:
                self._remove("/path/spline")
        via = np.asarray(p.via_points, dtype=np.float64).reshape(-1, 2)
        fp = hash((via.tobytes(), self._map_fp))
        if self._changed("/via_points/points", fp):
            if len(via):
                pts = self.to_display(layers.drape(emap, via, 0.1, self._zfill)).astype(np.float32)
                h = self.scene.get_handle_by_name("/via_points/points")
                if h is None:
                    self.scene.add_point_cloud("/via_points/points", pts, colors.VIA_RGB, point_size=0.07,
                                               point_shape="circle")
                else:       # one colour for all points: only the points change
                    h.points = pts
            else:
                self._remove("/via_points/points")
        aux = p.target if p.status == "auxiliary" and p.target is not None else None
        if aux is not None:
            a = layers.drape(emap, np.asarray([aux]), 0.1, self._zfill)[0]
            if self._changed("/auxiliary/marker", tuple(np.round(a, 4))):
                self._flag("/auxiliary", a, 0.35, 0.08, colors.AUX_RGB)
        else:
            self._remove("/auxiliary/marker")
            self._remove("/auxiliary/pole")

    def draw_robot_pose(self, pose, z: float = 0.0) -> None:
        """The robot's body at ``pose`` (x, y, yaw), standing on ground at height ``z``."""
        x, y, yaw = (float(v) for v in pose[:3])
        if "/robot/body" not in self._sent:
            self.scene.add_box("/robot/body", color=colors.ROBOT_RGB, dimensions=(0.5, 0.35, 0.2),
                               position=(0, 0, 0.1), cast_shadow=False)
            self.scene.add_frame("/robot/body/axes", axes_length=0.4, axes_radius=0.015)
            self._sent["/robot/body"] = True
        h = self.scene.get_handle_by_name("/robot/body")
        h.position = tuple(self.to_display((x, y, float(z) + 0.1)))
        h.wxyz = layers.yaw_wxyz(yaw)

    def _draw_robot(self, v: FrameView) -> None:
        if v.pose is not None:
            x, y, _ = v.pose
            z = layers.drape(v.emap, np.asarray([[x, y]]), 0.0, default_z=0.0)[0, 2] if v.emap is not None else 0.0
            self.draw_robot_pose(v.pose, z if np.isfinite(z) else 0.0)
        if v.T_world_camera is not None and v.camera is not None:
            cam = v.camera
            fov = 2 * np.arctan2(cam.height / 2, cam.fy)
            T = np.asarray(v.T_world_camera)
            if "/robot/frustum" not in self._sent:
                self.scene.add_camera_frustum("/robot/frustum", fov=float(fov), aspect=cam.width / cam.height,
                                              scale=0.35, color=(255, 255, 255), thickness=2.0,
                                              thickness_units="screen", cast_shadow=False)
                self._sent["/robot/frustum"] = True
            h = self.scene.get_handle_by_name("/robot/frustum")
            h.position = self.to_display(T[:3, 3])
            h.wxyz = layers.wxyz_from_matrix(T[:3, :3])
        if v.trajectory is not None and len(v.trajectory) >= 2:
            tr = np.asarray(v.trajectory, dtype=np.float64)
            fp = hash((tr.tobytes(), self._map_fp))
            if self._changed("/trajectory/line", fp):
                pts = self.to_display(layers.drape(v.emap, tr, 0.03, self._zfill))
                segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
                self._segments("/trajectory/line", segs, colors.TRAJ_RGB, 3.0)
        elif v.trajectory is not None:
            self._remove("/trajectory/line")

    def _flag(self, group: str, base, height: float, radius: float, rgb) -> None:
        """A sphere on a thin pole standing on ``base`` (x, y, z): visible from afar and over tall tiles.

        Made once; moving it afterwards only sets the two nodes' positions (pose messages, which
        the client applies in the frame that receives them, with no re-mount)."""
        base = self.to_display(base)      # (world in, display out)
        top = base + [0.0, 0.0, height]
        marker = self.scene.get_handle_by_name(f"{group}/marker")
        pole = self.scene.get_handle_by_name(f"{group}/pole")
        if marker is None or pole is None:
            self.scene.add_icosphere(f"{group}/marker", radius=radius, color=rgb, position=top, cast_shadow=False)
            self.scene.add_line_segments(f"{group}/pole", np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, height]]],
                                                                   np.float32),
                                         rgb, thickness=3.0, thickness_units="screen", position=base)
        else:
            marker.position = top
            pole.position = base
        self._sent[f"{group}/pole"] = True

    #: line-segment nodes are sent with their count rounded up to a multiple of this (padded with
    #: copies of the last segment, drawn over it), so a count that changes a little (a growing
    #: trajectory, a new decomposition) updates the node's points instead of re-creating it
    SEGMENT_BLOCK = 32

    def _segments(self, name: str, segs: np.ndarray, rgb, thickness: float) -> None:
        """Screen-width line segments (N, 2, 3) in one colour, updated in place when the node exists
        with the same padded count (one props message; no re-mount of the line in the client)."""
        segs = np.asarray(segs, np.float32).reshape(-1, 2, 3)
        n = len(segs)
        cap = -(-n // self.SEGMENT_BLOCK) * self.SEGMENT_BLOCK
        if cap > n:
            segs = np.concatenate([segs, np.repeat(segs[-1:], cap - n, axis=0)], axis=0)
        h = self.scene.get_handle_by_name(name)
        if h is not None and getattr(h, "points", None) is not None and np.shape(h.points) == segs.shape:
            h.points = segs         # colours (one per point, all equal) keep their shape: unchanged
            return
        self.scene.add_line_segments(name, segs, rgb, thickness=thickness, thickness_units="screen")

    def _outline(self, name: str, segs: np.ndarray, rgb, thickness: float, gl: bool) -> None:
        """Line segments that change with the map: with ``gl``, as 1-pixel GL lines (:meth:`_lines`,
        cheap to draw) in node ``name``; otherwise as viser's screen-width segments updated in place
        (:meth:`_segments`) in node ``name + "_live"``.  The other node is hidden, not removed.
        ``gl`` is the --light mode's choice while the scene is still.

        viser 1.1's client never frees the geometry of a GLB's lines when the GLB is replaced or removed
        (its ``disposeNode`` frees meshes only): about 30 KB per update of the demo's cell outlines, which
        at 10 frames/s of playback would be 1 GB an hour.  So the GLB changes only on an edit, a scrub or
        when playback stops, and playback pays the segments' drawing cost instead.
        """
        shown, other = (name, name + "_live") if gl else (name + "_live", name)
        if len(segs) == 0:
            for n in (name, name + "_live"):
                self._remove(n)
            return
        if gl:
            self._lines(shown, segs, rgb)
        else:
            self._segments(shown, segs, rgb, thickness)
        h = self.scene.get_handle_by_name(shown)
        if h is not None and not h.visible:
            h.visible = True
        h = self.scene.get_handle_by_name(other)
        if h is not None and h.visible:
            h.visible = False

    def _lines(self, name: str, segs: np.ndarray, rgb) -> None:
        """1-pixel GL line segments (N, 2, 3) in one colour (:func:`lines_glb`: many segments cost the
        browser next to nothing); an existing node gets the new GLB in place (one message, no re-mount)."""
        data = lines_glb(segs, rgb)
        h = self.scene.get_handle_by_name(name)
        if h is not None and hasattr(h, "glb_data"):
            h.glb_data = data
            return
        if h is not None:
            h.remove()
        self.scene.add_glb(name, data, cast_shadow=False, receive_shadow=False)

    def draw_bounds(self, extent, z: float = 0.0) -> None:
        """Outline of a simulated world's extent (x0, x1, y0, y1) at height ``z``: where a goal may go."""
        x0, x1, y0, y1 = (float(v) for v in extent)
        x0, x1 = x0 - self.origin[0], x1 - self.origin[0]
        y0, y1 = y0 - self.origin[1], y1 - self.origin[1]
        c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        segs2 = np.stack([c, np.roll(c, -1, axis=0)], axis=1)
        segs = np.concatenate([segs2, np.full((4, 2, 1), z)], axis=2).astype(np.float32)
        self._sent["/bounds/outline"] = tuple(extent)
        self.scene.add_line_segments("/bounds/outline", segs, colors.BOUNDS_RGB, thickness=2.0,
                                     thickness_units="screen")
        self.scene.add_grid("/bounds/ground", width=x1 - x0, height=y1 - y0, position=(0.5 * (x0 + x1),
                            0.5 * (y0 + y1), z - 0.01), cell_size=0.5, section_size=1.0,
                            cell_color=(200, 200, 200), section_color=(150, 150, 150), shadow_opacity=0.0)
        self._sent["/bounds/ground"] = True

    def mark_inspect(self, xyz) -> None:
        """The white marker of the inspected point (``None``: removed)."""
        if xyz is None:
            self._remove("/inspect/marker")
            return
        self._sent["/inspect/marker"] = True       # (so that :meth:`clear` removes it with the rest)
        self.scene.add_icosphere("/inspect/marker", radius=0.05, color=(255, 255, 255),
                                 position=self.to_display(xyz) + [0, 0, 0.05], cast_shadow=False)

    def _remove(self, name: str) -> None:
        self._sent.pop(name, None)
        h = self.scene.get_handle_by_name(name)
        if h is not None:
            h.remove()
