"""The target: a human-sized diver moved kinematically by named, seeded scenarios.

The random scenario follows the paper's study 1 and its released diver controller (khalilv/aqua_mrl,
``diver_controller.py``): the diver moves in all three directions at short-term constant speeds,
redrawn every 5 s (forward 0.5-0.775 m/s, lateral and vertical up to 0.35 m/s), its vertical speed
reversed at the edges of the 6-12 m depth band, inside a bounded square. On top of its swimming it
bobs with its fin kicks (a sinusoidal heave of a few cm at about 1 Hz), and it drifts with the water
(the simulator passes the water velocity at its position). Scripted scenarios: straight, circle,
stop_and_go, sudden_turn, static.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.runtime.config import param

# Diver geometry, boxes in the diver frame (x toward the head, y left, z up; swimming prone):
# (name, centre xyz [m], half extents xyz [m], rgba). About 1.9 m long with fins, 0.6 m across the arms.
SUIT_RGBA = (0.95, 0.62, 0.08, 1.0)
DIVER_BOXES = (
    ("torso", (0.0, 0.0, 0.0), (0.32, 0.20, 0.13), SUIT_RGBA),
    ("head", (0.45, 0.0, 0.02), (0.11, 0.10, 0.11), (0.15, 0.15, 0.15, 1.0)),
    ("tank", (0.02, 0.0, 0.21), (0.28, 0.09, 0.09), (0.75, 0.75, 0.78, 1.0)),
    ("left_arm", (0.52, 0.25, -0.02), (0.26, 0.05, 0.05), SUIT_RGBA),
    ("right_arm", (0.52, -0.25, -0.02), (0.26, 0.05, 0.05), SUIT_RGBA),
    ("left_leg", (-0.70, 0.10, 0.0), (0.38, 0.07, 0.07), SUIT_RGBA),
    ("right_leg", (-0.70, -0.10, 0.0), (0.38, 0.07, 0.07), SUIT_RGBA),
    ("left_fin", (-1.20, 0.11, 0.0), (0.14, 0.09, 0.015), (0.05, 0.05, 0.05, 1.0)),
    ("right_fin", (-1.20, -0.11, 0.0), (0.14, 0.09, 0.015), (0.05, 0.05, 0.05, 1.0)),
)


def box_corners(centre, half) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return np.asarray(centre, dtype=float) + signs * np.asarray(half, dtype=float)


DIVER_CORNERS = np.concatenate([box_corners(c, h) for _n, c, h, _rgba in DIVER_BOXES])
"""All box corners in the diver frame, shape (72, 3): the projected box of the diver is theirs."""


@dataclass(frozen=True)
class DiverParams:
    forward_speed_m_s: tuple[float, ...] = param((0.5, 0.775), "range of forward (heading) speed per segment [m/s]")
    lateral_speed_max_m_s: float = param(0.35, "largest lateral speed per segment [m/s]")
    vertical_speed_max_m_s: float = param(0.35, "largest vertical speed per segment [m/s]")
    segment_s: tuple[float, ...] = param((5.0, 5.0), "range of segment durations [s]")
    turn_rate_max_rad_s: float = param(0.25, "largest heading change rate per segment [rad/s]")
    bound_xy_m: float = param(60.0, "half-size of the square the diver stays in [m]")
    depth_band_m: tuple[float, ...] = param((6.0, 12.0), "depth band the diver stays in [m]")
    start_distance_m: float = param(3.0, "initial distance ahead of the robot [m]")
    bob_amplitude_m: float = param(0.03, "fin-kick bob: heave amplitude of the swimming diver [m]")
    bob_frequency_hz: float = param(1.0, "fin-kick bob frequency [Hz]")


@dataclass
class DiverPose:
    position_m: np.ndarray
    yaw_rad: float
    velocity_m_s: np.ndarray


class DiverBatch:
    """N divers of one scenario moved one control period at a time, as arrays (first axis: the diver);
    each draws its random segments from its own numpy Generator (default_rng(seed)), so a diver of a
    batch and a Diver of the same seed move alike. Diver is this with N = 1; the batched twin
    (research/engine/twin.py) uses it with N environments."""

    def __init__(self, scenario: str, seeds, params: DiverParams = DiverParams(), start_m=((3.0, 0.0, -5.0),),
                 start_yaw_rad=0.0):
        if scenario not in SCENARIOS:
            raise KeyError(f"unknown scenario {scenario!r}; valid: {', '.join(sorted(SCENARIOS))}")
        seeds = [int(s) for s in np.atleast_1d(seeds)]
        n = len(seeds)
        self.scenario = scenario
        self.params = params
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.position = np.array(np.broadcast_to(np.asarray(start_m, dtype=float), (n, 3)))
        self.yaw = np.array(np.broadcast_to(np.asarray(start_yaw_rad, dtype=float), (n,)))
        self.t_s = np.zeros(n)
        self.velocity_body = np.zeros((n, 3))  # forward, lateral (left), vertical (up) [m/s]
        self.drift_m_s = np.zeros((n, 3))  # the water's velocity at the diver, world frame [m/s]
        self.turn_rate = np.zeros(n)
        self.segment_end_s = np.zeros(n)
        self._step = SCENARIOS[scenario]

    @property
    def n(self) -> int:
        return len(self.yaw)

    def swimming_velocity_world(self) -> np.ndarray:
        """The scenario's body-frame swimming velocity (forward, left, up) turned by the heading (N, 3) [m/s]."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        forward, left, up = self.velocity_body[:, 0], self.velocity_body[:, 1], self.velocity_body[:, 2]
        return np.stack([c * forward - s * left, s * forward + c * left, up], axis=1)

    def pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the divers are seen (N, 3), their headings (N,) and velocities (N, 3): the swimming position
        plus the fin-kick bob (only while swimming)."""
        velocity = self.swimming_velocity_world() + self.drift_m_s
        position = self.position.copy()
        swimming = self.velocity_body[:, 0] > 0
        omega = 2 * math.pi * self.params.bob_frequency_hz
        a = self.params.bob_amplitude_m
        position[:, 2] += np.where(swimming, a * np.sin(omega * self.t_s), 0.0)
        velocity[:, 2] += np.where(swimming, a * omega * np.cos(omega * self.t_s), 0.0)
        return position, self.yaw.copy(), velocity

    def step(self, dt_s: float, water_m_s=None) -> None:
        """One period of dt_s: the scenario sets the swimming velocity; the water (world frame (N, 3) [m/s])
        carries the divers on top of it."""
        self._step(self, dt_s)
        self.drift_m_s = np.zeros((self.n, 3)) if water_m_s is None else np.array(water_m_s, dtype=float).reshape(-1, 3)
        self.position = self.position + dt_s * (self.swimming_velocity_world() + self.drift_m_s)
        self.yaw = self.yaw + self.turn_rate * dt_s
        self.t_s = self.t_s + dt_s
        self._keep_in_bounds()

    def _keep_in_bounds(self) -> None:
        p = self.params
        lo, hi = -p.depth_band_m[1], -p.depth_band_m[0]
        z, vz = self.position[:, 2], self.velocity_body[:, 2]
        flip = (z < lo) & (vz < 0) | (z > hi) & (vz > 0)
        self.velocity_body[:, 2] = np.where(flip, -vz, vz)
        self.position[:, 2] = np.minimum(hi + 0.5, np.maximum(lo - 0.5, z))
        x, y = self.position[:, 0], self.position[:, 1]
        out = np.hypot(x, y) > p.bound_xy_m
        if np.any(out):
            # outside the square: turn back toward the centre at the largest turn rate, as a swimmer does,
            # until heading there (a U-turn of radius speed / rate, about 3 m); never an instant about-turn
            e = np.arctan2(-y, -x) - self.yaw
            heading_error = e - np.round(e / math.tau) * math.tau  # IEEE remainder: in [-pi, pi]
            turn = np.where(np.abs(heading_error) > 0.05, np.copysign(p.turn_rate_max_rad_s, heading_error), 0.0)
            self.turn_rate = np.where(out, turn, self.turn_rate)


class Diver:
    """Moves one diver one control period at a time; ``scenario`` picks how (a DiverBatch with N = 1)."""

    def __init__(self, scenario: str, seed: int, params: DiverParams = DiverParams(),
                 start_m=(3.0, 0.0, -5.0), start_yaw_rad: float = 0.0):
        self.batch = DiverBatch(scenario, [seed], params, [start_m], start_yaw_rad)
        self.scenario = scenario
        self.params = params

    @property
    def rng(self) -> np.random.Generator:
        return self.batch.rngs[0]

    @property
    def position(self) -> np.ndarray:
        return self.batch.position[0]

    @property
    def yaw(self) -> float:
        return float(self.batch.yaw[0])

    @property
    def t_s(self) -> float:
        return float(self.batch.t_s[0])

    @property
    def velocity_body(self) -> np.ndarray:
        return self.batch.velocity_body[0]

    @property
    def drift_m_s(self) -> np.ndarray:
        return self.batch.drift_m_s[0]

    @property
    def turn_rate(self) -> float:
        return float(self.batch.turn_rate[0])

    @property
    def segment_end_s(self) -> float:
        return float(self.batch.segment_end_s[0])

    def swimming_velocity_world(self) -> np.ndarray:
        return self.batch.swimming_velocity_world()[0]

    @property
    def pose(self) -> DiverPose:
        """Where the diver is seen: its swimming position plus the fin-kick bob (only while it swims)."""
        position, yaw, velocity = self.batch.pose()
        return DiverPose(position[0], float(yaw[0]), velocity[0])

    def step(self, dt_s: float, water_m_s=(0.0, 0.0, 0.0)) -> DiverPose:
        """One period of dt_s: the scenario sets the swimming velocity; the water (world frame [m/s])
        carries the diver on top of it."""
        self.batch.step(dt_s, np.asarray(water_m_s, dtype=float)[None])
        return self.pose


def _random(d: DiverBatch, dt_s: float) -> None:
    p = d.params
    for i in np.flatnonzero(d.t_s >= d.segment_end_s):
        rng = d.rngs[i]
        d.velocity_body[i] = (rng.uniform(*p.forward_speed_m_s),
                              rng.uniform(-p.lateral_speed_max_m_s, p.lateral_speed_max_m_s),
                              rng.uniform(-p.vertical_speed_max_m_s, p.vertical_speed_max_m_s))
        d.turn_rate[i] = rng.uniform(-p.turn_rate_max_rad_s, p.turn_rate_max_rad_s)
        d.segment_end_s[i] = d.t_s[i] + rng.uniform(*p.segment_s)


STRAIGHT_SPEED_M_S = 0.6
"""The straight scenario's diver speed [m/s]."""


def _straight(d: DiverBatch, dt_s: float) -> None:
    d.velocity_body[:] = (STRAIGHT_SPEED_M_S, 0.0, 0.0)
    d.turn_rate[:] = 0.0


def _circle(d: DiverBatch, dt_s: float) -> None:
    d.velocity_body[:] = (0.6, 0.0, 0.0)
    d.turn_rate[:] = 0.6 / 8.0  # 8 m radius


def _stop_and_go(d: DiverBatch, dt_s: float) -> None:
    moving = np.mod(d.t_s, 10.0) < 6.0
    d.velocity_body[:] = 0.0
    d.velocity_body[:, 0] = np.where(moving, 0.7, 0.0)
    d.turn_rate[:] = 0.0


def _sudden_turn(d: DiverBatch, dt_s: float) -> None:
    """Straight for 8 s, then a 60 deg turn to the left and a slow climb."""
    d.turn_rate[:] = 0.0
    before = d.t_s < 8.0
    d.velocity_body[before] = (0.6, 0.0, 0.0)
    turning = ~before & (d.segment_end_s == 0.0)
    d.yaw[turning] += math.radians(60.0)
    d.velocity_body[turning] = (0.6, 0.0, 0.15)
    d.segment_end_s[turning] = d.t_s[turning]


def _static(d: DiverBatch, dt_s: float) -> None:
    d.velocity_body[:] = 0.0
    d.turn_rate[:] = 0.0


DEFAULT_SCENARIO = "random"
"""The scenario of a run that names none."""
SCENARIOS = {
    "random": _random,
    "straight": _straight,
    "circle": _circle,
    "stop_and_go": _stop_and_go,
    "sudden_turn": _sudden_turn,
    "static": _static,
}
"""Named scenarios; each is a function that sets the diver's body velocity and turn rate."""
