"""The robot's front camera: pinhole projection, headless TinyRenderer images with an underwater look,
and the ground-truth box of the diver from its geometry.

Camera frame = body frame at the camera mount (x forward along the optical axis, y left, z up).
A point (x, y, z) in it lands at pixel u = c_x - f_x y / x, v = c_y - f_y z / x, with c = (W/2, H/2)
and pixel edges at integers (pixel i covers [i, i+1)), as OpenGL rasterises PyBullet's projection.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet

from sim.diver import DIVER_BOXES, DIVER_CORNERS, DiverPose
from sim.params import FOG_REGIONS, CameraParams
from sim.swimmer import SwimmerState


@dataclass
class TargetView:
    box: tuple[float, float, float, float] | None
    """Ground-truth box x1, y1, x2, y2 [px], clipped to the image; None when out of view or fogged out."""
    distance_m: float
    """Distance from the camera to the diver's torso [m]."""
    visibility: float
    """Water transmission exp(-c d) along the line of sight to the diver [0..1]."""
    in_fog: bool
    """The box centre lies in the fog region."""


def yaw_rotation(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def attenuation_map(p: CameraParams) -> np.ndarray:
    """Attenuation coefficient of the water per image column [1/m]: clear water (with turbidity) and the fog region."""
    clear = p.attenuation_per_m * (1.0 + 2.0 * p.turbidity)
    cols = np.full(p.width_px, clear)
    if p.fog_region not in FOG_REGIONS:
        raise ValueError(f"unknown fog_region {p.fog_region!r}; valid: {', '.join(FOG_REGIONS)}")
    lo, hi = FOG_REGIONS[p.fog_region]
    cols[int(round(lo * p.width_px)):int(round(hi * p.width_px))] = p.fog_attenuation_per_m
    return cols


@dataclass
class TargetViews:
    """TargetView of N cameras as arrays; box rows are meaningful where has_box."""
    box: np.ndarray         # (N, 4) x1, y1, x2, y2 [px]
    has_box: np.ndarray     # (N,) bool
    distance_m: np.ndarray  # (N,)
    visibility: np.ndarray  # (N,)
    in_fog: np.ndarray      # (N,) bool


def target_views(p: CameraParams, attenuation_cols: np.ndarray, position_m: np.ndarray, rotation: np.ndarray,
                 diver_position_m: np.ndarray, diver_yaw_rad: np.ndarray) -> TargetViews:
    """The diver's ground-truth box for N robots: robot positions (N, 3) and rotations world-from-body
    (N, 3, 3), divers' positions (N, 3) and headings (N,); attenuation_cols per image column (attenuation_map,
    as the camera holds it). The box is the projected hull of the diver's box corners, clipped to the image;
    none when all corners are behind the near plane, when it is under a pixel, or when the water's
    transmission exp(-c d) at its centre column is below min_visibility. Camera.target_view is this with N = 1."""
    eye = position_m + rotation[:, :, 0] * p.mount_x_m
    c, s = np.cos(diver_yaw_rad), np.sin(diver_yaw_rad)
    x, y, z = DIVER_CORNERS[:, 0], DIVER_CORNERS[:, 1], DIVER_CORNERS[:, 2]
    corners = np.stack([c[:, None] * x - s[:, None] * y, s[:, None] * x + c[:, None] * y,
                        np.broadcast_to(z, (len(c), len(z)))], axis=2) + diver_position_m[:, None, :]
    d = corners - eye[:, None, :]
    # camera coordinates: (points - eye) @ rot, written out per axis
    cam = [d[:, :, 0] * rotation[:, None, 0, i] + d[:, :, 1] * rotation[:, None, 1, i] + d[:, :, 2] * rotation[:, None, 2, i]
           for i in range(3)]
    e = diver_position_m - eye
    centre = [e[:, 0] * rotation[:, 0, i] + e[:, 1] * rotation[:, 1, i] + e[:, 2] * rotation[:, 2, i] for i in range(3)]
    distance = np.sqrt(centre[0] ** 2 + centre[1] ** 2 + centre[2] ** 2)
    ahead = np.any(cam[0] >= p.near_m, axis=1)
    depth = np.maximum(cam[0], p.near_m)
    u = p.width_px / 2 - p.fx_px * cam[1] / depth
    v = p.height_px / 2 - p.fy_px * cam[2] / depth
    x1, x2 = np.maximum(0.0, u.min(axis=1)), np.minimum(float(p.width_px), u.max(axis=1))
    y1, y2 = np.maximum(0.0, v.min(axis=1)), np.minimum(float(p.height_px), v.max(axis=1))
    seen = ahead & (x2 - x1 >= 1.0) & (y2 - y1 >= 1.0)
    cu = 0.5 * (x1 + x2)
    col = np.minimum(p.width_px - 1, np.maximum(0.0, cu)).astype(int)
    att = attenuation_cols[col].astype(float)
    visibility = np.where(seen, np.exp(-att * distance), 0.0)
    in_fog = seen & (att == p.fog_attenuation_per_m) & (p.fog_region != "none")
    return TargetViews(np.stack([x1, y1, x2, y2], axis=1), seen & (visibility >= p.min_visibility), distance,
                       visibility, in_fog)


class Camera:
    def __init__(self, params: CameraParams, client: int):
        self.params = params
        self.client = client
        p = params
        self.projection = pybullet.computeProjectionMatrixFOV(p.vfov_deg, p.width_px / p.height_px, p.near_m,
                                                              p.far_m, physicsClientId=client)
        u = (np.arange(p.width_px) + 0.5 - p.width_px / 2) / p.fx_px
        v = (np.arange(p.height_px) + 0.5 - p.height_px / 2) / p.fy_px
        self._ray_scale = np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)
        self._attenuation_cols = self._attenuation_map().astype(np.float32)
        # water colour: brighter toward the image top (the surface when level), darker below
        rows = np.linspace(1.25, 0.75, p.height_px, dtype=np.float32)[:, None, None]
        self._water_gradient = np.broadcast_to(np.asarray(p.water_rgb, dtype=np.float32) * rows,
                                               (p.height_px, p.width_px, 3)).copy()
        self._diver_body = None

    # -- geometry -------------------------------------------------------------------------------------
    def pose(self, state: SwimmerState) -> tuple[np.ndarray, np.ndarray]:
        """Camera position in the world [m] and rotation world-from-camera."""
        rot = state.rotation
        return state.position_m + rot[:, 0] * self.params.mount_x_m, rot

    def to_camera(self, points_world: np.ndarray, eye: np.ndarray, rot: np.ndarray) -> np.ndarray:
        return (points_world - eye) @ rot

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = self.params
        x = np.maximum(points_cam[:, 0], p.near_m)
        return p.width_px / 2 - p.fx_px * points_cam[:, 1] / x, p.height_px / 2 - p.fy_px * points_cam[:, 2] / x

    def attenuation_at(self, u_px: float) -> float:
        """Attenuation coefficient of the water along the ray through column u [1/m]."""
        col = int(min(self.params.width_px - 1, max(0, u_px)))
        return float(self._attenuation_cols[col])

    def _attenuation_map(self) -> np.ndarray:
        return attenuation_map(self.params)

    def target_view(self, state: SwimmerState, diver: DiverPose) -> TargetView:
        """The diver's ground-truth box seen from this state: target_views with N = 1."""
        v = target_views(self.params, self._attenuation_cols, state.position_m[None], state.rotation[None],
                         diver.position_m[None], np.array([diver.yaw_rad]))
        box = tuple(float(c) for c in v.box[0]) if v.has_box[0] else None
        return TargetView(box, float(v.distance_m[0]), float(v.visibility[0]), bool(v.in_fog[0]))

    # -- rendering -------------------------------------------------------------------------------------
    def _ensure_diver_body(self) -> int:
        if self._diver_body is None:
            c = self.client
            shapes = [pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(h), rgbaColor=list(rgba),
                                                 visualFramePosition=list(ctr), physicsClientId=c)
                      for _n, ctr, h, rgba in DIVER_BOXES]
            # one visual-only multibody: links carry the other boxes, all at the base origin
            self._diver_body = pybullet.createMultiBody(
                baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shapes[0],
                linkMasses=[0] * (len(shapes) - 1), linkCollisionShapeIndices=[-1] * (len(shapes) - 1),
                linkVisualShapeIndices=shapes[1:], linkPositions=[[0, 0, 0]] * (len(shapes) - 1),
                linkOrientations=[[0, 0, 0, 1]] * (len(shapes) - 1),
                linkInertialFramePositions=[[0, 0, 0]] * (len(shapes) - 1),
                linkInertialFrameOrientations=[[0, 0, 0, 1]] * (len(shapes) - 1),
                linkParentIndices=[0] * (len(shapes) - 1), linkJointTypes=[pybullet.JOINT_FIXED] * (len(shapes) - 1),
                linkJointAxis=[[0, 0, 1]] * (len(shapes) - 1), physicsClientId=c)
        return self._diver_body

    def render(self, state: SwimmerState, diver: DiverPose, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """RGB image (H, W, 3) uint8 with the underwater look, and the diver mask (H, W) bool."""
        c, p = self.client, self.params
        body = self._ensure_diver_body()
        pybullet.resetBasePositionAndOrientation(body, diver.position_m.tolist(),
                                                 pybullet.getQuaternionFromEuler([0, 0, diver.yaw_rad]),
                                                 physicsClientId=c)
        eye, rot = self.pose(state)
        view = pybullet.computeViewMatrix(eye.tolist(), (eye + rot[:, 0]).tolist(), rot[:, 2].tolist(),
                                          physicsClientId=c)
        _w, _h, rgba, depth, seg = pybullet.getCameraImage(
            p.width_px, p.height_px, view, self.projection, renderer=pybullet.ER_TINY_RENDERER, shadow=0,
            lightDirection=[0.2, 0.1, 1.0], physicsClientId=c)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(p.height_px, p.width_px, 4)[:, :, :3]
        seg = np.asarray(seg).reshape(p.height_px, p.width_px)
        mask = (seg & ((1 << 24) - 1)) == body
        hit_rows, hit_cols = np.nonzero(seg >= 0)
        light = math.exp(-p.light_decay_per_m * max(0.0, state.depth_m))
        out = self._water_gradient * light  # (H, W, 3) float32: the water where nothing is hit
        if hit_rows.size:
            d = np.asarray(depth, dtype=np.float32).reshape(p.height_px, p.width_px)[hit_rows, hit_cols]
            z = p.far_m * p.near_m / (p.far_m - (p.far_m - p.near_m) * d)
            distance = z * self._ray_scale[hit_rows, hit_cols]
            transmission = np.exp(-self._attenuation_cols[hit_cols] * distance)[:, None]
            water_hit = out[hit_rows, hit_cols]
            out[hit_rows, hit_cols] = rgb[hit_rows, hit_cols] * (light * transmission) + water_hit * (1.0 - transmission)
        if p.turbidity > 0:
            out = cv2.GaussianBlur(out, (0, 0), 0.6 + 1.5 * p.turbidity)
            out += rng.normal(0.0, 10.0 * p.turbidity, out.shape).astype(np.float32)
        return np.clip(out, 0, 255).astype(np.uint8), mask
