"""Small values shared by several stages: the camera model and rigid poses.

Stage outputs (``DisparityResult``, ``PointCloud``, ``ElevationMap``,
``Chessboard``, ``OccupancyGrid``, ``CellDecomposition``, ``Plan``) are defined
in the module of the stage that makes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """Rectified pinhole stereo camera (CONTRACTS.md ``camera``).

    Depth of a left-image pixel with disparity ``d`` is
    ``Z = fx * baseline_m / (d + doffs_px)``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    doffs_px: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix, float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def depth_from_disparity(self, d):
        d = np.asarray(d, dtype=np.float64)
        return self.fx * self.baseline_m / (d + self.doffs_px)

    def disparity_from_depth(self, z):
        z = np.asarray(z, dtype=np.float64)
        return self.fx * self.baseline_m / z - self.doffs_px

    def to_json(self) -> dict:
        return {"width": int(self.width), "height": int(self.height), "fx": float(self.fx),
                "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
                "baseline_m": float(self.baseline_m), "doffs_px": float(self.doffs_px)}


def is_rigid(T, tol: float = 1e-4) -> bool:
    """True when ``T`` is a finite 4x4 rigid transform (rotation + translation)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    # np.allclose's test (|a - b| <= atol + 1e-5 |b|) written out: np.allclose costs ~25 us a call,
    # and this runs once per fused frame
    return bool(np.all(np.abs(R @ R.T - _EYE3) <= tol + 1e-5 * _EYE3) and abs(np.linalg.det(R) - 1.0) < tol
                and np.all(np.abs(T[3] - _LAST_ROW) <= tol + 1e-5 * _LAST_ROW))


_EYE3 = np.eye(3)
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def transform_points(T, pts) -> np.ndarray:
    """Apply a 4x4 transform to points of shape (N, 3); returns float64 (N, 3)."""
    T = np.asarray(T, dtype=np.float64)
    pts = np.asarray(pts, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


def invert(T) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def pose_2d(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """4x4 ``T_world_body`` of a robot at (x, y) heading ``yaw`` (rad) on level ground."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


def yaw_of(T) -> float:
    """Heading (rad) of a body's x axis in the world xy plane."""
    T = np.asarray(T, dtype=np.float64)
    return float(np.arctan2(T[1, 0], T[0, 0]))


def camera_mount(height_m: float, pitch_down_deg: float, x_m: float = 0.0) -> np.ndarray:
    """``T_body_camera`` of a forward-looking optical camera.

    The camera sits ``height_m`` above the body origin, ``x_m`` forward, and is
    pitched down by ``pitch_down_deg``.  Optical frame: x right, y down,
    z forward; body: x forward, y left, z up.
    """
    # camera axes expressed in body frame for zero pitch:
    # cam z (forward) -> body x ; cam x (right) -> body -y ; cam y (down) -> body -z
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p = np.deg2rad(pitch_down_deg)
    # pitch down = rotation about body y axis by +p (x forward tilts toward -z)
    Ry = np.array([[np.cos(p), 0.0, np.sin(p)], [0.0, 1.0, 0.0], [-np.sin(p), 0.0, np.cos(p)]])
    T = np.eye(4)
    T[:3, :3] = Ry @ R0
    T[:3, 3] = [x_m, 0.0, height_m]
    return T
