"""LiDAR-camera extrinsic from a checkerboard seen by both sensors (plane-to-plane), pure numpy / cv2.

Each board pose gives the board plane twice: in the camera's optical frame from the detected corners
(``cv2.findChessboardCorners`` + ``cornerSubPix``, ``cv2.solvePnP``), and in the LiDAR frame from the points on
the board (RANSAC + refits, :func:`edge.geometry.plane.ransac_plane`). A plane here is ``n . x = d`` with ``n``
a unit vector and ``d >= 0``: the normal points from the sensor's origin towards the board, so both sensors
(which see the same face) give the same physical normal.

With ``p_cam = R p_lidar + t`` the planes of one pose satisfy ``n_cam = R n_lidar`` and
``n_cam . t = d_cam - d_lidar``. The rotation is solved from the normals (Kabsch / SVD: >= 2 non-parallel
normals), the translation from the distances (linear least squares: the normals must span 3D, i.e. the board
turned about two axes), then both are refined jointly by Gauss-Newton on the point-to-plane residuals of the
LiDAR board points against the camera's board planes (each pose weighted equally).

No files, no CLI: ``tools/calibrate.py`` reads the images and clouds and prints the results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edge.geometry.errors import GeometryError
from edge.geometry.plane import fit_plane_lstsq, ransac_plane


class BoardCalibrationError(GeometryError):
    """A board pose or the set of poses cannot calibrate (the message says why)."""


class BoardPoseError(BoardCalibrationError):
    """One board pose cannot be used; ``pose`` is its index (0-based) in the lists given."""

    def __init__(self, pose: int, message: str) -> None:
        self.pose = pose
        super().__init__(message)


class DegenerateNormalsError(BoardCalibrationError):
    """The board normals do not constrain the extrinsic (all parallel, or all in one plane)."""


@dataclass(frozen=True)
class SensorPlane:
    """``normal . x = distance`` in a sensor's frame; unit normal, distance >= 0 (normal away from the sensor)."""

    normal: np.ndarray  # (3,)
    distance: float


@dataclass(frozen=True)
class BoardView:
    """The board as the camera sees it in one image."""

    corners: np.ndarray  # (N, 2) detected pixel corners, in findChessboardCorners' order
    rvec: np.ndarray  # (3,) board -> optical (Rodrigues)
    tvec: np.ndarray  # (3,) board origin in the optical frame, metres
    plane: SensorPlane  # the board plane in the optical frame
    rms_px: float  # PnP reprojection RMS of the corners


@dataclass(frozen=True)
class CloudBoard:
    """The board as the LiDAR sees it in one (cropped) cloud."""

    plane: SensorPlane  # in the LiDAR frame
    points: np.ndarray  # (M, 3) the board (inlier) points, LiDAR frame
    rms_m: float  # RMS point-to-plane distance of the inliers to their own plane
    total: int  # points in the cloud


@dataclass(frozen=True)
class PoseResidual:
    plane_rms_m: float  # RMS distance of the LiDAR board points (mapped into the camera) to the camera's plane
    angle_deg: float  # angle between the camera's board normal and the mapped LiDAR normal
    offset_m: float  # mean signed distance of the mapped LiDAR board points to the camera's plane
    corner_rms_px: float  # the PnP corners moved onto the mapped LiDAR plane, projected, vs the detected corners
    corner_max_px: float
    points: int


@dataclass(frozen=True)
class BoardCalibration:
    rotation: np.ndarray  # (3, 3) LiDAR -> optical
    translation: np.ndarray  # (3,) LiDAR -> optical, metres
    initial_rotation: np.ndarray  # the closed-form solution before the joint refinement
    initial_translation: np.ndarray
    poses: list[PoseResidual]
    clouds: list[CloudBoard]  # per pose: the LiDAR points kept on the board and their plane (LiDAR frame)
    plane_rms_m: float  # over all poses (each pose's points)
    corner_rms_px: float  # over all poses' corners
    spread_deg: tuple[float, float]  # RMS tilt of the normals about their two weakest directions
    iterations: int


def board_object_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """(cols * rows, 3) inner corners on the board (z = 0), in findChessboardCorners' order (x fastest)."""
    if cols < 2 or rows < 2:
        raise BoardCalibrationError(f"a checkerboard needs at least 2x2 inner corners; got {cols}x{rows}")
    if not square_m > 0:
        raise BoardCalibrationError(f"the square size must be > 0 m; got {square_m}")
    objp = np.zeros((cols * rows, 3), np.float64)
    objp[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return objp


def find_board_corners(gray: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    """(cols * rows, 2) sub-pixel inner corners of the checkerboard in an 8-bit image, or None when not found.

    The ``cornerSubPix`` window is sized from the corner spacing (at most 11 px half-width), so small boards
    far away are not refined across a neighbouring square.
    """
    img = np.asarray(gray)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        raise BoardCalibrationError(f"find_board_corners needs an 8-bit image; got {img.dtype}")
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(img, (cols, rows), flags=flags)
    if not ok or corners is None:
        return None
    grid = corners.reshape(rows, cols, 2).astype(np.float64)
    spacing = min(
        float(np.linalg.norm(np.diff(grid, axis=1), axis=2).min()),
        float(np.linalg.norm(np.diff(grid, axis=0), axis=2).min()),
    )
    half = int(max(2, min(11, math.floor(0.4 * spacing))))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    refined = cv2.cornerSubPix(img, corners.astype(np.float32), (half, half), (-1, -1), crit)
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)


def _oriented(normal: np.ndarray, distance: float) -> SensorPlane:
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if distance < 0:
        n, distance = -n, -distance
    return SensorPlane(normal=n, distance=float(distance))


def board_view(corners: np.ndarray, object_points: np.ndarray, k: np.ndarray, dist: np.ndarray) -> BoardView:
    """The board's pose and plane in the optical frame from its detected corners (IPPE + LM refinement)."""
    img = np.asarray(corners, dtype=np.float64).reshape(-1, 1, 2)
    obj = np.asarray(object_points, dtype=np.float64).reshape(-1, 1, 3)
    if img.shape[0] != obj.shape[0] or img.shape[0] < 4:
        raise BoardCalibrationError(f"{img.shape[0]} corners for {obj.shape[0]} board points (need >= 4, equal)")
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise BoardCalibrationError("solvePnP found no board pose from the corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    err = np.linalg.norm(proj.reshape(-1, 2) - img.reshape(-1, 2), axis=1)
    r, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    normal = r[:, 2]
    return BoardView(
        corners=img.reshape(-1, 2),
        rvec=rvec.reshape(3),
        tvec=t,
        plane=_oriented(normal, float(normal @ t)),
        rms_px=float(np.sqrt(np.mean(err**2))),
    )


def sparse_points(points: np.ndarray, k: int = 6, factor: float = 3.0) -> np.ndarray:
    """Bool mask of isolated points: the distance to the k-th nearest neighbour over ``factor`` times its median.

    On a board plane the LiDAR's points lie in dense rows; clutter that happens to fall in the plane's band
    (off the board, far from it: the points that tilt a fit most) has no close neighbours.
    """
    p = np.asarray(points, dtype=np.float64)
    n = p.shape[0]
    if n <= k:
        return np.zeros(n, dtype=bool)
    kth = np.empty(n)
    sq = np.einsum("ij,ij->i", p, p)
    block = max(1, 4_000_000 // n)  # rows of the (block, n) distance matrix: <= 32 MB
    for s in range(0, n, block):
        d2 = sq[s : s + block, None] + sq[None, :] - 2.0 * (p[s : s + block] @ p.T)
        kth[s : s + block] = np.partition(d2, k, axis=1)[:, k]  # column 0 is the point itself
    kth = np.sqrt(np.clip(kth, 0.0, None))
    return np.asarray(kth > factor * float(np.median(kth)))


def board_from_cloud(
    points: np.ndarray, *, threshold_m: float = 0.05, min_points: int = 30, rng: int = 0, max_points: int = 20000
) -> CloudBoard:
    """The board plane in a LiDAR cloud cropped around the board: the dominant plane (RANSAC + refits).

    ``threshold_m`` is the RANSAC band (refits tighten it to 3 sigma of the inliers). Isolated points in the
    band (clutter, see :func:`sparse_points`) are dropped and the plane refitted on the rest, twice. Fewer than
    ``min_points`` board points is an error (the board is missed or the crop holds too little of it). At most
    ``max_points`` of the band's points (an even stride) are used.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise BoardCalibrationError(f"the cloud must be (N, 3) points; got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if p.shape[0] < min_points:
        raise BoardCalibrationError(f"{p.shape[0]} finite points; at least {min_points} board points are needed")
    try:
        fit = ransac_plane(
            p, threshold=threshold_m, rng=rng, iterations=400, refits=3, sigma_k=3.0, max_score_points=4000
        )
    except GeometryError as exc:
        raise BoardCalibrationError(f"no board plane in the cloud: {exc}") from None
    plane, band = fit.plane, fit.threshold
    inl = p[fit.inliers]
    for _ in range(2):
        inl = inl[:: max(1, inl.shape[0] // max_points)]
        if inl.shape[0] < min_points:
            break
        inl = inl[~sparse_points(inl)]
        if inl.shape[0] < min_points:
            break
        try:
            plane = fit_plane_lstsq(inl)
        except GeometryError as exc:
            raise BoardCalibrationError(f"the board points span no plane: {exc}") from None
        res = np.abs(plane.signed_distance(p))
        sigma = 1.4826 * float(np.median(np.abs(plane.signed_distance(inl))))
        band = min(threshold_m, 3.0 * sigma)
        inl = p[res <= band]
    if inl.shape[0] < min_points:
        raise BoardCalibrationError(
            f"{inl.shape[0]} board points on the best plane (of {p.shape[0]}); at least {min_points} are needed"
        )
    # orient so that n . x = d with d >= 0 (Plane is n . x + offset = 0)
    oriented = _oriented(plane.normal, -plane.offset)
    res = inl @ oriented.normal - oriented.distance
    return CloudBoard(plane=oriented, points=inl, rms_m=float(np.sqrt(np.mean(res**2))), total=int(p.shape[0]))


def normal_spread_deg(normals: np.ndarray) -> tuple[float, float]:
    """RMS tilt (degrees) of unit normals about the two weakest directions of their scatter.

    The first is ~0 when all normals are parallel, the second when they all lie in one plane (the board was
    turned about one axis only: the translation along that axis is not observed).
    """
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    ev = np.linalg.eigvalsh(n.T @ n / max(n.shape[0], 1))  # ascending; they sum to 1
    s = np.sqrt(np.clip(ev, 0.0, 1.0))
    return float(np.degrees(np.arcsin(min(s[1], 1.0)))), float(np.degrees(np.arcsin(min(s[0], 1.0))))


def check_normals(normals: np.ndarray, min_spread_deg: float = 5.0) -> tuple[float, float]:
    """:func:`normal_spread_deg`, raising :class:`DegenerateNormalsError` below ``min_spread_deg``."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if n.shape[0] < 3:
        raise DegenerateNormalsError(f"{n.shape[0]} board poses; at least 3 with non-parallel normals are needed")
    first, second = normal_spread_deg(n)
    if first < min_spread_deg:
        raise DegenerateNormalsError(
            f"the board normals of the {n.shape[0]} poses are (nearly) parallel: spread {first:.2f} deg < "
            f"{min_spread_deg:g} deg; tilt the board differently between poses (about two axes)"
        )
    if second < min_spread_deg:
        raise DegenerateNormalsError(
            f"the board normals of the {n.shape[0]} poses lie in one plane (spread out of it {second:.2f} deg < "
            f"{min_spread_deg:g} deg): the board was turned about one axis only; turn it about a second axis too"
        )
    return first, second


def rotation_from_normals(n_lidar: np.ndarray, n_cam: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Kabsch: the rotation R minimising sum w |n_cam - R n_lidar|^2 (a proper rotation, det = +1)."""
    a = np.asarray(n_lidar, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(n_cam, dtype=np.float64).reshape(-1, 3)
    w = np.ones(a.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    h = (a * w[:, None]).T @ b
    u, _s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    return np.asarray(vt.T @ np.diag([1.0, 1.0, d]) @ u.T)


def translation_from_distances(n_cam: np.ndarray, d_cam: np.ndarray, d_lidar: np.ndarray) -> np.ndarray:
    """Least squares t of n_cam . t = d_cam - d_lidar (the normals must span 3D)."""
    n = np.asarray(n_cam, dtype=np.float64).reshape(-1, 3)
    rhs = np.asarray(d_cam, dtype=np.float64) - np.asarray(d_lidar, dtype=np.float64)
    t, *_ = np.linalg.lstsq(n, rhs, rcond=None)
    return np.asarray(t)


def _exp_so3(w: np.ndarray) -> np.ndarray:
    r, _ = cv2.Rodrigues(np.asarray(w, dtype=np.float64).reshape(3, 1))
    return np.asarray(r)


def refine_point_to_plane(
    r0: np.ndarray, t0: np.ndarray, clouds: list[np.ndarray], planes: list[SensorPlane], iterations: int = 30
) -> tuple[np.ndarray, np.ndarray, int]:
    """Gauss-Newton on sum_k (1/N_k) sum_i (n_k . (R p_ki + t) - d_k)^2 over (R, t), R updated on the left."""
    r, t = np.asarray(r0, dtype=np.float64).copy(), np.asarray(t0, dtype=np.float64).copy()
    pts = [np.asarray(c, dtype=np.float64) for c in clouds]
    it = 0
    while it < iterations:
        it += 1
        jtj = np.zeros((6, 6))
        jtr = np.zeros(6)
        for p, pl in zip(pts, planes, strict=True):
            q = p @ r.T  # R p
            res = (q + t) @ pl.normal - pl.distance
            j = np.empty((p.shape[0], 6))
            j[:, :3] = np.cross(q, pl.normal)  # d/dw n . (exp(w) q) = (q x n) . w
            j[:, 3:] = pl.normal
            w = 1.0 / p.shape[0]
            jtj += w * (j.T @ j)
            jtr += w * (j.T @ res)
        try:
            step = -np.linalg.solve(jtj, jtr)
        except np.linalg.LinAlgError:
            raise DegenerateNormalsError("the point-to-plane refinement is singular (degenerate board poses)") from None
        r = _exp_so3(step[:3]) @ r
        t = t + step[3:]
        if float(np.linalg.norm(step[:3])) < 1e-10 and float(np.linalg.norm(step[3:])) < 1e-10:
            break
    u, _s, vt = np.linalg.svd(r)  # keep R orthonormal
    return u @ vt, t, it


def _project(points: np.ndarray, k: np.ndarray, dist: np.ndarray) -> np.ndarray:
    proj, _ = cv2.projectPoints(
        np.asarray(points, dtype=np.float64).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, dist
    )
    return np.asarray(proj, dtype=np.float64).reshape(-1, 2)


def pose_residual(
    view: BoardView,
    cloud: CloudBoard,
    object_points: np.ndarray,
    r: np.ndarray,
    t: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray,
) -> PoseResidual:
    """How one pose agrees under (R, t): LiDAR board points vs the camera's plane, and the board corners.

    The corner error: the camera's 3D corners (PnP) moved along the normal onto the LiDAR plane mapped into the
    camera, projected, against the detected corners; it is the pixel effect of the plane disagreement.
    """
    q = cloud.points @ r.T + t
    res = q @ view.plane.normal - view.plane.distance
    n_l = r @ cloud.plane.normal
    d_l = cloud.plane.distance + float(n_l @ t)
    rb, _ = cv2.Rodrigues(view.rvec.reshape(3, 1))
    xc = np.asarray(object_points, dtype=np.float64).reshape(-1, 3) @ rb.T + view.tvec
    on_lidar = xc - np.outer(xc @ n_l - d_l, n_l)
    err = np.linalg.norm(_project(on_lidar, k, dist) - view.corners, axis=1)
    cosang = float(np.clip(n_l @ view.plane.normal, -1.0, 1.0))
    return PoseResidual(
        plane_rms_m=float(np.sqrt(np.mean(res**2))),
        angle_deg=math.degrees(math.acos(cosang)),
        offset_m=float(res.mean()),
        corner_rms_px=float(np.sqrt(np.mean(err**2))),
        corner_max_px=float(err.max()),
        points=int(q.shape[0]),
    )


def on_board(
    points: np.ndarray, view: BoardView, r: np.ndarray, t: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """Bool mask of LiDAR points that fall, under (R, t), inside the board rectangle [lo, hi] (board x, y) the
    camera saw (a stand, a hand or clutter in the plane's band lies outside it)."""
    rb, _ = cv2.Rodrigues(view.rvec.reshape(3, 1))
    b = (np.asarray(points, dtype=np.float64) @ r.T + t - view.tvec) @ rb  # board coordinates
    return np.asarray((b[:, 0] >= lo[0]) & (b[:, 0] <= hi[0]) & (b[:, 1] >= lo[1]) & (b[:, 1] <= hi[1]))


def calibrate_board(
    views: list[BoardView],
    clouds: list[CloudBoard],
    object_points: np.ndarray,
    k: np.ndarray,
    dist: np.ndarray,
    *,
    min_spread_deg: float = 5.0,
    refine: bool = True,
    margin_m: float | None = None,
    min_points: int = 30,
    rounds: int = 6,
) -> BoardCalibration:
    """The LiDAR -> optical transform from >= 3 board poses (each an image view and a cloud board).

    The closed form (normals, distances) starts the refinement; each refinement round keeps the LiDAR points
    that fall inside the checker area as the camera saw it (the inner corners plus ``margin_m``, one square
    when None: the outer squares) and refits (R, t) on them, until the selection settles. The returned poses'
    LiDAR planes are refitted on the kept points. ``min_points`` kept points are needed per pose.
    """
    if len(views) != len(clouds):
        raise BoardCalibrationError(f"{len(views)} image views for {len(clouds)} clouds")
    obj = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    n_cam = np.array([v.plane.normal for v in views]).reshape(-1, 3)
    n_lid = np.array([c.plane.normal for c in clouds]).reshape(-1, 3)
    spread = check_normals(n_cam, min_spread_deg)
    check_normals(n_lid, min_spread_deg)
    r0 = rotation_from_normals(n_lid, n_cam)
    t0 = translation_from_distances(
        n_cam, np.array([v.plane.distance for v in views]), np.array([c.plane.distance for c in clouds])
    )
    r, t, its = r0, t0, 0
    final = list(clouds)
    if refine:
        m = float(np.linalg.norm(obj[1] - obj[0])) if margin_m is None else margin_m
        lo, hi = obj[:, :2].min(axis=0) - m, obj[:, :2].max(axis=0) + m
        prev: list[np.ndarray] | None = None
        for _ in range(max(rounds, 1)):
            sel = [on_board(c.points, v, r, t, lo, hi) for v, c in zip(views, clouds, strict=True)]
            for i, s in enumerate(sel):
                if int(s.sum()) < min_points:
                    raise BoardPoseError(
                        i,
                        f"{int(s.sum())} of the {clouds[i].points.shape[0]} LiDAR plane points "
                        f"fall inside the board the camera saw (at least {min_points} needed): "
                        f"the cloud does not hold this board",
                    )
            if prev is not None and all(np.array_equal(a, b) for a, b in zip(sel, prev, strict=True)):
                break
            r, t, n_it = refine_point_to_plane(
                r, t, [c.points[s] for c, s in zip(clouds, sel, strict=True)], [v.plane for v in views]
            )
            its += n_it
            prev = sel
        final = []
        for c, s in zip(clouds, prev or [], strict=True):
            pts = c.points[s]
            pl = fit_plane_lstsq(pts)
            plane = _oriented(pl.normal, -pl.offset)
            res = pts @ plane.normal - plane.distance
            final.append(CloudBoard(plane=plane, points=pts, rms_m=float(np.sqrt(np.mean(res**2))), total=c.total))
    poses = [pose_residual(v, c, obj, r, t, k, dist) for v, c in zip(views, final, strict=True)]
    npts = np.array([p.points for p in poses], dtype=np.float64)
    plane_rms = float(np.sqrt(np.sum(npts * np.array([p.plane_rms_m for p in poses]) ** 2) / npts.sum()))
    corner_rms = float(np.sqrt(np.mean([p.corner_rms_px**2 for p in poses])))
    return BoardCalibration(
        rotation=r,
        translation=t,
        initial_rotation=r0,
        initial_translation=t0,
        poses=poses,
        clouds=final,
        plane_rms_m=plane_rms,
        corner_rms_px=corner_rms,
        spread_deg=spread,
        iterations=its,
    )
