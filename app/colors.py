"""Colours of every layer, and the legends that explain them.

One place for the palette so the scene, the side-panel legends and the
screenshots agree.  Colours are RGB uint8 unless a name says RGBA.
"""

from __future__ import annotations

import cv2
import numpy as np

#: TerrainClass value -> (name, RGB).  0 (unknown) is never drawn.
CLASS_COLORS: dict[int, tuple[str, tuple[int, int, int]]] = {
    0: ("unknown", (128, 128, 128)),
    1: ("free, good measures", (46, 160, 67)),
    2: ("obstacle, good measures", (214, 39, 40)),
    3: ("free, poor measures", (31, 119, 220)),
    4: ("occupied, poor measures", (230, 190, 20)),
}

OCC_INFLATED_RGBA = (150, 30, 160, 150)   # inflation margin (occupied but not raw)
OCC_RAW_RGBA = (40, 0, 50, 220)           # raw occupied
OCC_UNKNOWN_RGBA = (60, 60, 60, 70)       # unknown (occupied for the planner): faint

CELL_OUTLINE_RGB = (255, 255, 255)
GRAPH_RGB = (255, 140, 0)
VIA_RGB = (255, 255, 0)
PATH_RGB = {"reached": (0, 230, 255), "auxiliary": (255, 120, 220), "no_path": (255, 60, 60)}
GOAL_RGB = (255, 40, 40)
AUX_RGB = (255, 120, 220)
ROBOT_RGB = (20, 120, 255)
TRAJ_RGB = (30, 80, 230)       # deep blue, the robot's: apart from the planned path's cyan
BOUNDS_RGB = (120, 120, 120)


def class_lut_rgba(alpha: int = 255) -> np.ndarray:
    """RGBA lookup table indexed by class value, uint8 (256, 4); class 0 transparent."""
    lut = np.zeros((256, 4), np.uint8)
    for k, (_, rgb) in CLASS_COLORS.items():
        lut[k, :3] = rgb
        lut[k, 3] = 0 if k == 0 else alpha
    return lut


def colormap(values: np.ndarray, vmin: float, vmax: float, cmap: int = cv2.COLORMAP_VIRIDIS,
             nan_rgb=(90, 90, 90)) -> np.ndarray:
    """Map float values to RGB uint8 of shape ``values.shape + (3,)`` (NaN -> ``nan_rgb``)."""
    v = np.asarray(values, dtype=np.float64)
    span = max(float(vmax) - float(vmin), 1e-9)
    u = np.clip((v - vmin) / span, 0.0, 1.0)
    u8 = np.nan_to_num(u * 255.0, nan=0.0).astype(np.uint8).reshape(-1, 1)
    rgb = cv2.applyColorMap(u8, cmap)[:, 0, ::-1].reshape(v.shape + (3,))
    rgb = np.ascontiguousarray(rgb)
    rgb[~np.isfinite(v)] = nan_rgb
    return rgb


def height_colors(z: np.ndarray, zmin: float, zmax: float) -> np.ndarray:
    """Terrain colours by height (viridis), RGB uint8."""
    return colormap(z, zmin, zmax, cv2.COLORMAP_VIRIDIS)


def disparity_image(disp: np.ndarray, max_disp: float | None = None) -> np.ndarray:
    """Colour-mapped disparity (turbo, near = warm), black where NaN; RGB uint8 (H, W, 3)."""
    d = np.asarray(disp, dtype=np.float32)
    fin = np.isfinite(d)
    if max_disp is None:
        max_disp = float(np.percentile(d[fin], 99)) if fin.any() else 1.0
    return colormap(d, 0.0, max(max_disp, 1e-3), cv2.COLORMAP_TURBO, nan_rgb=(0, 0, 0))


def _swatch(rgb) -> str:
    r, g, b = rgb[:3]
    return (f'<span style="display:inline-block;width:0.9em;height:0.9em;background:rgb({r},{g},{b});'
            f'border:1px solid #444;vertical-align:middle;margin-right:4px"></span>')


def class_legend_html() -> str:
    """HTML legend of the four chessboard colours."""
    rows = [f"<div>{_swatch(rgb)}{name}</div>" for k, (name, rgb) in CLASS_COLORS.items() if k]
    return '<div style="font-size:0.8em">' + "".join(rows) + "</div>"


def height_legend_html(zmin: float, zmax: float) -> str:
    """HTML legend of the height colour ramp between ``zmin`` and ``zmax`` metres (the ramp's ends: heights
    beyond take the end colours, so the labels say ≤ and ≥)."""
    ramp = height_colors(np.linspace(zmin, zmax, 8), zmin, zmax)
    stops = ", ".join(f"rgb({r},{g},{b})" for r, g, b in ramp)
    return ('<div style="font-size:0.8em">height '
            f'<span style="display:inline-block;width:55%;height:0.8em;vertical-align:middle;'
            f'background:linear-gradient(to right, {stops})"></span> '
            f"≤ {zmin:+.2f} … ≥ {zmax:+.2f} m</div>")


def scene_legend_html() -> str:
    """HTML legend of the plan and robot colours (two columns)."""
    items = [(ROBOT_RGB, "robot"), (TRAJ_RGB, "driven trajectory"), (PATH_RGB["reached"], "path to the goal"),
             (PATH_RGB["auxiliary"], "path to the auxiliary point"), (VIA_RGB, "via-points"),
             (GOAL_RGB, "goal flag"), (AUX_RGB, "auxiliary point flag"), (CELL_OUTLINE_RGB, "convex cells"),
             (GRAPH_RGB, "cell graph"), ((255, 255, 255), "inspected point (Shift+click)")]
    cells = "".join(f'<div style="width:50%">{_swatch(rgb)}{name}</div>' for rgb, name in items)
    return f'<div style="font-size:0.8em;display:flex;flex-wrap:wrap">{cells}</div>'


def occupancy_legend_html() -> str:
    return ('<div style="font-size:0.8em">'
            f"<div>{_swatch(OCC_RAW_RGBA)}occupied (raw)</div>"
            f"<div>{_swatch(OCC_INFLATED_RGBA)}inflated by the robot radius</div>"
            f"<div>{_swatch(OCC_UNKNOWN_RGBA)}unknown or poorly measured</div></div>")
