"""Labelled frames rendered by the simulator, for training and evaluating detectors.

Each sample places the robot at a random depth and attitude and the diver at a random distance,
bearing and heading, in water of random clarity, turbidity, light and (optionally) fog, and renders
the camera frame with its diver mask (the label) and the ground-truth box from the diver geometry.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pybullet

from sim.camera import Camera
from sim.diver import DiverPose
from sim.params import CameraParams
from sim.swimmer import SwimmerSim


@dataclass
class Sample:
    rgb: np.ndarray
    mask: np.ndarray
    """Diver pixels, only where the diver is visible at all (visibility above the camera's minimum)."""
    box: tuple[float, float, float, float] | None
    in_fog: bool
    degraded: bool = False
    """The camera carries blur or noise over its fog region (degraded_camera) and the diver's box centre is in it."""
    camera: CameraParams | None = None
    """The frame's camera: its water, fog region, blur and noise."""


BEARINGS = {"any": (-0.95, 0.95), "left": (0.38, 0.95), "right": (-0.95, -0.38), "left_half": (0.15, 0.95),
            "right_half": (-0.95, -0.15)}
"""render_samples' bearings: the diver's bearing off the camera axis as a range of fractions of the half field
of view (positive: left in the image). The halves keep 0.15 off the centre: the robot's roll (up to 0.15 rad)
moves a box above or below the centre sideways by up to about a tenth of the half width."""


DEGRADE_MAX_BLUR_PX, DEGRADE_MAX_NOISE_DN = 16.0, 80.0
"""--degrade's ranges: the blur sigma [px] and noise std [8-bit levels] of study 3's ladders (results/study3/PLAN.md,
the section of the IoU-confidence CNN)."""


def random_camera(rng: np.random.Generator, base: CameraParams, fog: str | None, vary_water: bool) -> CameraParams:
    if not vary_water:
        return dataclasses.replace(base, fog_region=fog or "none")
    water = tuple(int(np.clip(c * rng.uniform(0.7, 1.3), 0, 255)) for c in base.water_rgb)
    return dataclasses.replace(base, attenuation_per_m=float(rng.uniform(0.06, 0.22)),
                               turbidity=float(rng.choice([0.0, rng.uniform(0.0, 0.6)])),
                               light_decay_per_m=float(rng.uniform(0.02, 0.07)), water_rgb=water,
                               fog_region=fog if fog is not None else str(rng.choice(["none", "none", "left", "right"])))


def degraded_camera(rng: np.random.Generator, params: CameraParams) -> CameraParams:
    """``params`` with turbid-water image degradations over a random half (or none): blur b ~ U(0, 16) px and
    noise n ~ U(0, 80) levels, each 0 with probability 1/3 (the fog attenuation stays the camera's)."""
    region = str(rng.choice(["none", "left_half", "right_half"]))
    blur = float(rng.uniform(0.0, DEGRADE_MAX_BLUR_PX)) if rng.random() >= 1 / 3 else 0.0
    noise = float(rng.uniform(0.0, DEGRADE_MAX_NOISE_DN)) if rng.random() >= 1 / 3 else 0.0
    if region == "none":
        return params
    return dataclasses.replace(params, fog_region=region, fog_blur_sigma_px=blur, fog_noise_std_dn=noise)


def render_samples(n: int, seed: int, vary_water: bool = True, fog: str | None = None,
                   bearing: str | tuple[float, float] = "any", negatives: float = 0.1, max_distance_m: float = 12.0,
                   base: CameraParams = CameraParams(), min_distance_m: float = 1.6, degrade: bool = False):
    """Yields n Samples. ``fog``: force a fog region (None: random when vary_water); ``bearing``: where the
    diver is (BEARINGS: anywhere, the left or right third, the left or right half; or a (lo, hi) range of fractions
    of the half field of view, positive left); ``negatives``: share
    of frames without the diver; the diver's distance is uniform in [min_distance_m, max_distance_m]; without vary_water the
    water is ``base`` (its turbidity, attenuation, ...); ``degrade``: blur and noise over a random half
    (degraded_camera), drawn after the water."""
    rng = np.random.default_rng(seed)
    sim = SwimmerSim()
    half_hfov = math.atan(base.width_px / 2 / base.fx_px)
    half_vfov = math.radians(base.vfov_deg) / 2
    for _ in range(n):
        depth = rng.uniform(2.0, 15.0)
        roll, pitch = rng.uniform(-0.15, 0.15), rng.uniform(-0.35, 0.35)
        sim.reset(position_m=(0.0, 0.0, -depth))
        pybullet.resetBasePositionAndOrientation(sim.body, [0, 0, -depth], pybullet.getQuaternionFromEuler([roll, pitch, 0]),
                                                 physicsClientId=sim.client)
        params = random_camera(rng, base, fog, vary_water)
        if degrade:
            params = degraded_camera(rng, params)
        cam = Camera(params, sim.client)  # a fresh camera per frame: the reset dropped the diver body
        state = sim.state()
        eye, rot = cam.pose(state)
        if rng.random() < negatives:
            yaw_off = rng.uniform(math.pi / 2, 3 * math.pi / 2)  # behind the camera: nothing in view
            pitch_off = 0.0
        else:
            lo, hi = BEARINGS[bearing] if isinstance(bearing, str) else bearing
            yaw_off = rng.uniform(lo, hi) * half_hfov
            pitch_off = rng.uniform(-0.8, 0.8) * half_vfov
        distance = rng.uniform(min_distance_m, max_distance_m)
        direction_cam = np.array([math.cos(pitch_off) * math.cos(yaw_off), math.cos(pitch_off) * math.sin(yaw_off),
                                  math.sin(pitch_off)])
        position = eye + rot @ direction_cam * distance
        pose = DiverPose(position, float(rng.uniform(-math.pi, math.pi)), np.zeros(3))
        view = cam.target_view(state, pose)
        rgb, mask = cam.render(state, pose, rng)
        if view.box is None:
            mask = np.zeros_like(mask)
        degraded = view.box is not None and view.in_fog and (params.fog_blur_sigma_px > 0 or params.fog_noise_std_dn > 0)
        yield Sample(rgb, mask, view.box, view.in_fog, degraded, params)
    sim.close()
