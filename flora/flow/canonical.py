"""The canonical object-centric frame: where every flow point is expressed (paper IV-A).

The camera's extrinsics are not known on a real robot, so the frame is built from the scene alone,
once, on the first frame of an episode, and then held fixed for the episode:

* **z** — the normal of the support (table) plane, the dominant plane of the first depth image
  (RANSAC, then a least-squares refit), pointing to the side the camera is on (up, for a camera
  above the table). ``z`` of a point is its height above the table.
* **origin** — the centre of the origin RoI's anchor (by default its *top surface*: the highest
  height layer, ``anchor_band`` thick, that holds a real share of the RoI's points — so a handle
  above a lid or a few stray pixels do not count as the top), dropped onto the table plane.
* **x** — the horizontal direction (in the table plane) from the origin to the centre of the
  ``x_toward`` RoI's anchor. **y** = z × x, so the frame is right-handed. With ``snap_x`` in the
  spec, x is instead a side of the origin's top face (its minimum-area rectangle) — ``edge``: the
  side direction nearest that way, ``short``/``long``: the short/long side, signed that way. A
  box's own edges fix its yaw far better than a short, possibly half-occluded baseline to a handle,
  which is then only asked for a sign (``short``/``long``) or a quadrant (``edge``).

Why top surfaces and not plain centroids: which faces of an object a camera sees depends on the
viewpoint, so the centroid of the visible points moves by centimetres when the camera moves; an
object's top face (a lid, a fixture's top, a socket's rim) is seen whole from any camera above the
table, and the centre of its outline — the centre of the minimum-area rectangle around its points
in the table plane, which does not depend on how densely the camera samples it — is the same
physical point from every viewpoint. Only the largest connected cluster of the layer's points is
used, so pixels of something else inside the RoI cannot stretch the rectangle. ``bottom`` anchors
(a gripper's fingertips) use the lowest layer instead, ``all`` the whole RoI.

Limits: an anchor must be visible at t = 0 — a top face half hidden (by the gripper, say) moves
its centre; and an ``x_toward`` anchor close to the origin gives a poorly determined direction
(a few millimetres of anchor error over a 5 cm baseline is several degrees). For a round
target (a bulb in a socket) there is no object edge to snap to and the gripper at home is the
only asymmetric thing in view: its fingertips fix x, and a view in which one finger hides the
other shifts that anchor by up to half the finger opening.

With this frame, a translation of the objects on the table, a rotation of the scene about the
vertical, and any move of the camera leave the canonical coordinates of the same physical points
unchanged (up to tracking and depth error): that is the spatial invariance the potential needs.
Which RoIs anchor the frame is part of the task's RoI spec (:class:`flora.flow.roi.FrameSpec`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from flora.flow.roi import Anchor, FrameSpec


class CanonicalFrameError(RuntimeError):
    """The scene does not define a canonical frame (no table plane, anchors missing or coincident)."""


@dataclass(frozen=True)
class Plane:
    """``normal · p + offset = 0`` in camera coordinates; ``normal`` is unit length and points to
    the camera's side, so ``height(p) > 0`` above the plane and the camera's own height is ``offset``."""

    normal: np.ndarray
    offset: float
    inlier_fraction: float = 1.0

    def height(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, dtype=np.float64).reshape(-1, 3) @ self.normal + self.offset

    def project(self, points: np.ndarray) -> np.ndarray:
        """Points dropped perpendicularly onto the plane."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return p - self.height(p)[:, None] * self.normal[None, :]


def fit_plane(
    points: np.ndarray,
    threshold: float = 0.01,
    iterations: int = 200,
    min_inlier_fraction: float = 0.2,
    rng: np.random.Generator | None = None,
) -> Plane:
    """The dominant plane of ``(N, 3)`` camera-frame points: RANSAC on 3-point samples, then a
    least-squares refit on the inliers. Raises :class:`CanonicalFrameError` when fewer than
    ``min_inlier_fraction`` of the points lie within ``threshold`` of the best plane."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        raise CanonicalFrameError(f"cannot fit the table plane: only {len(pts)} points with depth")
    rng = rng or np.random.default_rng(0)  # fixed seed: the same frame gives the same plane
    idx = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    if not np.any(ok):
        raise CanonicalFrameError("cannot fit the table plane: the depth points are collinear")
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    # Score hypotheses in blocks to bound memory on 640x480 frames.
    best, best_count = 0, -1
    for start in range(0, len(normals), 32):
        dist = np.abs(pts @ normals[start : start + 32].T + offsets[None, start : start + 32])
        counts = (dist < threshold).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best, best_count = start + j, int(counts[j])
    inliers = np.abs(pts @ normals[best] + offsets[best]) < threshold
    fraction = float(inliers.mean())
    if fraction < min_inlier_fraction:
        raise CanonicalFrameError(
            f"no support plane: the best plane holds {fraction:.0%} of the depth points "
            f"(need {min_inlier_fraction:.0%} within {threshold * 100:.1f} cm)"
        )
    centre = pts[inliers].mean(axis=0)
    _, _, vt = np.linalg.svd(pts[inliers] - centre, full_matrices=False)
    normal = vt[2]
    offset = -float(normal @ centre)
    if offset < 0:  # point the normal at the camera (the origin of the camera frame)
        normal, offset = -normal, -offset
    return Plane(normal=normal, offset=offset, inlier_fraction=fraction)


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal vectors spanning the plane with this normal (any in-plane rotation)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(normal, e1)])


def anchor_point(
    points: np.ndarray, plane: Plane, kind: str = "top", band: float = 0.01, name: str = "?"
) -> np.ndarray:
    """The anchor of one RoI (see the module docstring), on the table plane, camera frame."""
    return anchor_rect(points, plane, kind, band, name)[0]


def _extreme_layer(h: np.ndarray, band: float, min_share: float = 0.3, min_count: int = 3) -> float:
    """The height of the highest layer ``band`` thick that is a real surface: it holds at least
    ``min_share`` as many points as the fullest layer. A handle standing above a lid, or a few
    stray pixels, do not outweigh the lid; a peg's small top disc still counts against its side."""
    hs = np.sort(h)
    start = np.searchsorted(hs, hs - band)
    counts = np.arange(len(hs)) - start + 1  # points in [h_i - band, h_i]
    need = max(min(min_count, len(hs)), min_share * counts.max())
    i = np.flatnonzero(counts >= need)[-1]
    return float(np.median(hs[start[i] : i + 1]))  # the layer's own height, not its upper edge


def _largest_cluster(pts: np.ndarray, link: float, max_points: int = 2000) -> np.ndarray:
    """The largest set of points chained together by gaps shorter than ``link`` (a subsample of
    at most ``max_points``: the outline, not the density, is what matters downstream)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    if len(pts) < 3:
        return pts
    pairs = cKDTree(pts).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    _, labels = connected_components(graph, directed=False)
    return pts[labels == np.argmax(np.bincount(labels))]


def anchor_rect(
    points: np.ndarray, plane: Plane, kind: str = "top", band: float = 0.01, name: str = "?", link: float = 0.01
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre, edge directions (2, 3), edge lengths (2,)) of the minimum-area rectangle around an
    RoI's anchor band, in the table plane, camera frame; the long edge first.

    ``points`` are the RoI's camera-frame points above the table. Of the band, only the largest
    cluster (points chained by gaps under ``link`` metres) counts: stray pixels of other things in
    the box are dropped without favouring densely sampled parts of the face.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        raise CanonicalFrameError(
            f"RoI {name!r} has {len(pts)} points above the table at t=0; cannot anchor the canonical frame on it"
        )
    h = plane.height(pts)
    if kind in ("top", "bottom"):
        level = _extreme_layer(h, band) if kind == "top" else -_extreme_layer(-h, band)
        pts = pts[np.abs(h - level) <= band]
    pts = _largest_cluster(pts, link)
    basis = plane_basis(plane.normal)
    flat = plane.project(pts)
    xy = (flat @ basis.T).astype(np.float32)
    angle = 0.0
    if len(xy) >= 3:
        (cu, cv), _, angle = cv2.minAreaRect(xy)
        centre2 = np.array([cu, cv], dtype=np.float64)
    else:
        centre2 = xy.mean(axis=0).astype(np.float64)
    a = np.radians(angle)
    edges2 = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    lengths = np.ptp(xy.astype(np.float64) @ edges2.T, axis=0) if len(xy) else np.zeros(2)
    # Back to 3D on the plane: the in-plane coordinates from the plane's foot point (the point of
    # the plane nearest the camera, which has no in-plane component). Edges: the long one first.
    order = np.argsort(-lengths)
    return -plane.offset * plane.normal + centre2 @ basis, edges2[order] @ basis, lengths[order]


@dataclass(frozen=True)
class CanonicalFrame:
    """A rigid frame fixed at t = 0: ``p_canonical = rotation.T @ (p_camera - origin)``.

    ``rotation`` holds the frame's x, y, z axes as columns, in camera coordinates.
    """

    rotation: np.ndarray
    origin: np.ndarray
    frame_id: str = "object"

    @classmethod
    def from_anchors(
        cls,
        plane: Plane,
        origin_point: np.ndarray,
        x_point: np.ndarray,
        frame_id: str = "object",
        min_separation: float = 0.02,
        snap_to: np.ndarray | None = None,
    ) -> CanonicalFrame:
        """The frame of the module docstring; with ``snap_to`` (in-plane directions (k, 3), e.g. the
        origin top face's edges), x is the one of ``±snap_to`` nearest the anchor direction."""
        z = np.asarray(plane.normal, dtype=np.float64)
        origin = plane.project(origin_point)[0]
        d = np.asarray(x_point, dtype=np.float64).reshape(3) - origin
        d = d - (d @ z) * z
        sep = float(np.linalg.norm(d))
        if sep < min_separation:
            raise CanonicalFrameError(
                f"frame anchors are {sep * 100:.1f} cm apart in the table plane "
                f"(need {min_separation * 100:.1f} cm to fix the x direction)"
            )
        x = d / sep
        if snap_to is not None:
            candidates = np.concatenate([snap_to, -snap_to])
            candidates = candidates - (candidates @ z)[:, None] * z
            candidates /= np.linalg.norm(candidates, axis=1, keepdims=True)
            x = candidates[int(np.argmax(candidates @ x))]
        y = np.cross(z, x)
        return cls(rotation=np.stack([x, y, z], axis=1), origin=origin, frame_id=frame_id)

    def to_canonical(self, points_camera: np.ndarray) -> np.ndarray:
        p = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
        return (p - self.origin) @ self.rotation

    def to_camera(self, points_canonical: np.ndarray) -> np.ndarray:
        p = np.asarray(points_canonical, dtype=np.float64).reshape(-1, 3)
        return p @ self.rotation.T + self.origin

    def matrix(self) -> np.ndarray:
        """4x4 ``T`` with ``p_camera = T @ [p_canonical, 1]`` (the frame's pose in the camera)."""
        t = np.eye(4)
        t[:3, :3] = self.rotation
        t[:3, 3] = self.origin
        return t


def build_frame(
    spec: FrameSpec, plane: Plane, roi_points: dict[str, np.ndarray], band: float = 0.01, min_separation: float = 0.02
) -> CanonicalFrame:
    """The canonical frame of one episode from its t = 0 table plane and RoI points (camera frame)."""

    def rect(anchor: Anchor) -> tuple[np.ndarray, np.ndarray]:
        if anchor.roi not in roi_points:
            raise CanonicalFrameError(f"frame anchor RoI {anchor.roi!r} was not found at t=0")
        return anchor_rect(roi_points[anchor.roi], plane, anchor.kind, band, anchor.roi)

    origin, edges, _ = rect(spec.origin)
    snap = {"": None, "edge": edges, "long": edges[:1], "short": edges[1:]}[spec.snap_x]
    return CanonicalFrame.from_anchors(
        plane,
        origin,
        rect(spec.x_toward)[0],
        snap_to=snap,
        frame_id=f"canonical_{spec.origin.roi}",
        min_separation=min_separation,
    )
