"""Camera mounting from the dominant ground plane seen by the camera.

RANSAC plane fit (Fischler & Bolles, "Random Sample Consensus", CACM 24(6),
1981) on 3-D points in the camera optical frame, restricted to planes whose
normal lies near the camera's "up" direction (-y optical), followed by a
least-squares refinement on the inliers (total least squares by SVD).

The plane gives the camera's height above the ground and its pitch and roll;
the yaw of the camera about the ground normal cannot be observed from a
plane and is taken as zero (the camera looks along the body's x axis).  The
mount convention is :func:`pipeline.types.camera_mount` (optical frame x right,
y down, z forward; body x forward, y left, z up, origin on the ground under the
camera) extended by a roll about the optical axis (:func:`mount_matrix`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.types import camera_mount


@dataclass(frozen=True)
class GroundPlane:
    """A plane ``normal . p + offset = 0`` in the camera frame.

    Attributes
    ----------
    normal : ndarray (3,) float64
        Unit normal pointing up (toward the side the camera is on).
    offset : float
        Metres; equals the camera's height above the plane (positive).
    inliers : ndarray (N,) bool
        Which of the input points lie within the threshold of the plane.
    inlier_fraction : float
        ``inliers.mean()``.
    rms_m : float
        Root-mean-square distance of the inliers to the plane, metres.
    """

    normal: np.ndarray
    offset: float
    inliers: np.ndarray
    inlier_fraction: float
    rms_m: float


@dataclass(frozen=True)
class MountEstimate:
    """Camera mounting estimated from the ground plane.

    Attributes
    ----------
    height_m : float
        Height of the optical centre above the ground, metres.
    pitch_down_deg : float
        Angle of the optical axis below the horizontal, degrees.
    roll_deg : float
        Rotation about the optical axis, degrees (0 when the image rows are level).
    T_body_camera : ndarray (4, 4) float64
        ``mount_matrix(height_m, pitch_down_deg, roll_deg)``.
    plane : GroundPlane
    n_points : int
        Points the fit was given.
    """

    height_m: float
    pitch_down_deg: float
    roll_deg: float
    T_body_camera: np.ndarray
    plane: GroundPlane
    n_points: int

    def describe(self) -> str:
        return (f"camera {self.height_m:.3f} m above the ground, pitched {self.pitch_down_deg:.2f} deg down, "
                f"roll {self.roll_deg:.2f} deg ({100 * self.plane.inlier_fraction:.0f}% of "
                f"{self.n_points} points on the plane, rms {1000 * self.plane.rms_m:.1f} mm)")


def mount_matrix(height_m: float, pitch_down_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """``T_body_camera`` of a camera ``height_m`` above the ground, pitched down and rolled.

    Equals :func:`pipeline.types.camera_mount` when ``roll_deg == 0``; the roll
    is a rotation by ``roll_deg`` about the optical (z) axis applied in the
    camera frame: ``R = R_mount(pitch) @ Rz(roll)``.

    Returns
    -------
    ndarray (4, 4) float64
    """
    T = camera_mount(height_m, pitch_down_deg)
    r = np.deg2rad(roll_deg)
    Rz = np.array([[np.cos(r), -np.sin(r), 0.0], [np.sin(r), np.cos(r), 0.0], [0.0, 0.0, 1.0]])
    T[:3, :3] = T[:3, :3] @ Rz
    return T


def up_in_camera(pitch_down_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """The world "up" direction (body +z) in the optical frame of a mounted camera, (3,) float64."""
    return mount_matrix(1.0, pitch_down_deg, roll_deg)[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def fit_ground_plane(points, *, distance_threshold_m: float = 0.03, iterations: int = 400,
                     up_prior=(0.0, -1.0, 0.0), max_tilt_deg: float = 60.0, max_score_points: int = 4000,
                     rng=None) -> GroundPlane | None:
    """Dominant ground plane of camera-frame points by RANSAC.

    Parameters
    ----------
    points : array_like (N, 3)
        Points in the camera optical frame, metres; non-finite rows are ignored.
    distance_threshold_m : float
        Inlier distance to the plane, metres.
    iterations : int
        RANSAC hypotheses (drawn and scored together, vectorised).
    up_prior : array_like (3,)
        Expected up direction in the camera frame; hypotheses whose normal is
        more than ``max_tilt_deg`` away are discarded (so walls and the camera's
        own body are not taken for the ground).
    max_score_points : int
        Hypotheses are scored on a random subset of at most this many points.
    rng : numpy.random.Generator or int, optional

    Returns
    -------
    GroundPlane or None
        None when fewer than 50 finite points are given or no hypothesis
        within the tilt limit has the camera above it.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.all(np.isfinite(pts), axis=1)
    P = pts[finite]
    if len(P) < 50:
        return None
    rng = np.random.default_rng(rng)
    up = np.asarray(up_prior, dtype=np.float64)
    up = up / np.linalg.norm(up)
    cos_tilt = np.cos(np.deg2rad(max_tilt_deg))

    S = P[rng.choice(len(P), size=min(len(P), max_score_points), replace=False)]
    idx = rng.integers(0, len(P), size=(iterations, 3))
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n[np.sum(n * up, axis=1) < 0] *= -1.0          # orient up
    off = -np.sum(n * a, axis=1)                    # n.p + off = 0; camera height = off
    ok &= (np.sum(n * up, axis=1) >= cos_tilt) & (off > 0)
    if not np.any(ok):
        return None
    n, off = n[ok], off[ok]
    # score: inlier count on the subset, chunked to bound memory (hypotheses x points)
    best, best_score = 0, -1
    for k0 in range(0, len(n), 100):
        dist = np.abs(S @ n[k0:k0 + 100].T + off[k0:k0 + 100])
        score = np.sum(dist < distance_threshold_m, axis=0)
        k = int(np.argmax(score))
        if score[k] > best_score:
            best, best_score = k0 + k, int(score[k])
    normal, offset = n[best], off[best]
    # refine: total least squares on the inliers, twice (the inlier set moves a little)
    for _ in range(2):
        inl = np.abs(P @ normal + offset) < distance_threshold_m
        if inl.sum() < 3:
            break
        Q = P[inl]
        centroid = Q.mean(axis=0)
        _, _, vt = np.linalg.svd(Q - centroid, full_matrices=False)
        normal = vt[2] if vt[2] @ up >= 0 else -vt[2]
        offset = -float(normal @ centroid)
    d_all = P @ normal + offset
    inl_f = np.abs(d_all) < distance_threshold_m
    inliers = np.zeros(len(pts), dtype=bool)
    inliers[np.flatnonzero(finite)[inl_f]] = True
    rms = float(np.sqrt(np.mean(d_all[inl_f] ** 2))) if inl_f.any() else float("nan")
    if offset <= 0:
        return None
    return GroundPlane(normal=normal, offset=float(offset), inliers=inliers,
                       inlier_fraction=float(inl_f.mean()), rms_m=rms)


def mount_from_plane(plane: GroundPlane, n_points: int | None = None) -> MountEstimate:
    """Camera height, pitch and roll from a camera-frame ground plane.

    With ``u`` the up normal in the camera frame,
    ``u = (-cos p sin r, -cos p cos r, -sin p)`` for pitch-down ``p`` and roll
    ``r`` (see :func:`mount_matrix`), so ``p = asin(-u_z)`` and
    ``r = atan2(-u_x, -u_y)``; the height is the plane offset.
    """
    u = plane.normal
    pitch = float(np.degrees(np.arcsin(np.clip(-u[2], -1.0, 1.0))))
    roll = float(np.degrees(np.arctan2(-u[0], -u[1])))
    T = mount_matrix(plane.offset, pitch, roll)
    return MountEstimate(height_m=float(plane.offset), pitch_down_deg=pitch, roll_deg=roll, T_body_camera=T,
                         plane=plane, n_points=int(n_points if n_points is not None else len(plane.inliers)))


def estimate_mount(points, *, distance_threshold_m: float = 0.03, iterations: int = 400,
                   max_tilt_deg: float = 60.0, min_inlier_fraction: float = 0.15,
                   rng=0) -> MountEstimate | None:
    """Estimate ``T_body_camera`` from camera-frame points of (mostly) ground.

    Parameters
    ----------
    points : array_like (N, 3)
        Camera optical frame, metres (e.g. ``PointCloud.xyz`` of the first
        frames, concatenated: the mount is the same in every frame).
    min_inlier_fraction : float
        Below this fraction of points on the plane the estimate is refused.

    Returns
    -------
    MountEstimate or None
        None when no credible ground plane is found.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    plane = fit_ground_plane(pts, distance_threshold_m=distance_threshold_m, iterations=iterations,
                             max_tilt_deg=max_tilt_deg, rng=rng)
    if plane is None or plane.inlier_fraction < min_inlier_fraction:
        return None
    return mount_from_plane(plane, n_points=int(np.all(np.isfinite(pts), axis=1).sum()))


#: the mount check of :func:`mount_check_warnings`: the camera height above the ground the first frames see
#: may differ from the mount's by this factor either way (and by MOUNT_HEIGHT_MIN_M at least), and that
#: ground's normal from the body's up by this angle, before the recording's calibration is doubted (correct
#: recordings, simulated or imported: within 4 % and 1.7 deg; a baseline off by 2 or a focal length of
#: another image size: 2x, 9-16 deg)
MOUNT_HEIGHT_RATIO = 1.25
MOUNT_HEIGHT_MIN_M = 0.05
MOUNT_TILT_DEG = 6.0
#: frames whose ground planes the check takes the median of, the share of a frame's near points the plane
#: must hold for the frame to count (a wall ahead is no ground), and which points are near: the share of a
#: frame's points nearest the body's origin (horizontally), so that the ground the rover stands on is
#: compared, not a slope ahead of it; a share, not a distance, because a wrong baseline scales every
#: distance
MOUNT_CHECK_FRAMES = 3
MOUNT_CHECK_MIN_INLIERS = 0.3
MOUNT_CHECK_NEAR_SHARE = 0.3


def seen_ground(points, T_body_camera) -> GroundPlane | None:
    """The ground plane one frame's camera-frame points show near the rover, for
    :func:`mount_check_warnings` (None when the :data:`MOUNT_CHECK_NEAR_SHARE` of the points nearest
    the body's origin are fewer than 200, or no plane holds :data:`MOUNT_CHECK_MIN_INLIERS` of them).
    The points are taken near the body and the planes sought about the mount's up, so the ground the
    rover stands on is compared, not a slope or a wall ahead.  Seeded: the same points give the same
    plane."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    T = np.asarray(T_body_camera, dtype=np.float64)
    if len(pts) < 200 / MOUNT_CHECK_NEAR_SHARE:
        return None
    pb = pts @ T[:3, :3].T + T[:3, 3]
    rho = np.hypot(pb[:, 0], pb[:, 1])
    near = pts[rho <= np.quantile(rho, MOUNT_CHECK_NEAR_SHARE)]
    plane = fit_ground_plane(near, rng=0, up_prior=T[:3, :3].T @ np.array([0.0, 0.0, 1.0]))
    if plane is None or plane.inlier_fraction < MOUNT_CHECK_MIN_INLIERS:
        return None
    return plane


def mount_check_warnings(planes, T_body_camera, where) -> list[str]:
    """Whether the ground the cameras see near the rover agrees with where ``T_body_camera`` puts it
    (empty if so).

    The mount puts the optical centre ``T_body_camera[2, 3]`` above the body's ground plane with the
    body's up ``R^T e_z`` in the camera frame; ``planes`` (:func:`seen_ground` of the first frames) give
    the camera's height above the ground it sees and that ground's normal.  Their medians disagreeing
    by more than :data:`MOUNT_HEIGHT_RATIO` (and :data:`MOUNT_HEIGHT_MIN_M`) or :data:`MOUNT_TILT_DEG`
    is a calibration mistake that maps every height wrong without any other sign: a baseline off by a
    factor scales all depths (and the height) by it; a calibration of another image size (fx, fy, cx,
    cy) tilts the rays; or the mount itself is wrong.  (A mount estimated from the same frames, as
    ``import`` does without one given, agrees with them by construction: the check cannot see a wrong
    baseline there.)
    """
    planes = [p for p in planes if p is not None]
    if not planes:
        return []
    T = np.asarray(T_body_camera, dtype=np.float64)
    h_mount = float(T[2, 3])
    up = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    h_seen = float(np.median([p.offset for p in planes]))
    tilt = float(np.median([np.degrees(np.arccos(np.clip(float(p.normal @ up), -1.0, 1.0))) for p in planes]))
    out = []
    n = len(planes)
    seen = f"the ground nearest the rover in its first {n} frame{'s' if n > 1 else ''}"
    slope = "unless the ground just ahead tilts away from the ground under the wheels"
    if h_mount > 0 and not 1 / MOUNT_HEIGHT_RATIO <= h_seen / h_mount <= MOUNT_HEIGHT_RATIO \
            and abs(h_seen - h_mount) > MOUNT_HEIGHT_MIN_M:
        out.append(f"{where}: {seen} lies {h_seen:.2f} m below the camera, but T_body_camera puts the camera "
                   f"{h_mount:.2f} m above the body's ground (x{h_seen / h_mount:.2f}): a camera.baseline_m "
                   f"(metres) or camera.fx (of this image size) off by that factor scales every depth by it, "
                   f"and a wrong mount height shifts every height; check them, or the map's heights are wrong")
    if tilt > MOUNT_TILT_DEG:
        out.append(f"{where}: {seen} is tilted {tilt:.1f} deg from the body's ground plane under T_body_camera "
                   f"({slope}): a calibration of another image size (camera.fx, fy, cx, cy) tilts every ray, "
                   f"and a wrong mount pitch or roll every plane; check them, or the map's heights are wrong")
    return out
