"""BatchedWorld: N simulated worlds stepped as arrays, the twin of N SimCore runs (coupled model).

Nothing here has equations of its own: the swimmer (its dynamics, actuation delay, autopilot, flipper
allocation, pose integration), the water, the diver and the oracle (its noise-free geometry and its
error model) are sim/'s functions (sim/dynamics.py, sim/diver.py DiverBatch, sim/camera.py
target_views, sim/oracle.py OracleBatch), the very ones SwimmerSim, Diver, Camera and OracleDetector
call with N = 1. What this module adds is SimCore's bookkeeping for N environments: the reset of each
environment from its seed (the same numpy Generators and draws: water default_rng(seed), IMU
default_rng(seed + 7), diver default_rng(seed), oracle default_rng(seed + 1)), command acceptance (a
non-finite command is rejected, an out-of-range one clamped), the command timeout (zero command when
none came for command_timeout_s) and the frame order (the diver moves in the water at its position,
then the swimmer runs its physics substeps).

Per frame k, as in SimCore: ``observe()`` gives the state of frame k, ``step(commands)`` applies the
commands (N, 5: speed, roll, pitch, yaw rate, heave; rows with NaN count as no command) and advances one
control period. Equality with N separate SimCore runs: tests/research/engine/test_twin.py; speed:
tests/benchmarks/bench_twin.py.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sim.camera import TargetViews, attenuation_map, target_views
from sim.core import WorldParams
from sim.diver import DiverBatch
from sim.dynamics import (
    CoupledModel,
    CoupledState,
    clamp_commands,
    coupled_steps,
    delay_steps,
    rotation_matrices,
    warm_up,
    water_draws,
    water_flow,
    water_state,
    world_velocity,
)
from sim.oracle import OracleBatch


@dataclass
class WorldState:
    """The observable state of N worlds at one frame (SI units, world frame unless body is said)."""
    t_s: np.ndarray                   # (N,)
    position_m: np.ndarray            # (N, 3)
    orientation_xyzw: np.ndarray      # (N, 4)
    rotation: np.ndarray              # (N, 3, 3) world-from-body
    linear_velocity_m_s: np.ndarray   # (N, 3)
    angular_velocity_body_rad_s: np.ndarray  # (N, 3)
    command: np.ndarray               # (N, 5) the command the gait follows
    acting_command: np.ndarray        # (N, 5) after the delay and the lag
    diver_position_m: np.ndarray      # (N, 3) as seen (with the fin-kick bob)
    diver_yaw_rad: np.ndarray         # (N,)
    diver_velocity_m_s: np.ndarray    # (N, 3)
    view: TargetViews                 # the oracle's noise-free geometry


SHARED_GROUPS = ("sim", "camera", "diver", "oracle")
"""WorldParams groups one BatchedWorld holds once for all its worlds (the sim's seed aside)."""


def shared_groups_differ(worlds) -> list[str]:
    """The SHARED_GROUPS in which these WorldParams differ (empty: they can share one BatchedWorld)."""
    def group(w: WorldParams, name: str):
        return dataclasses.replace(w.sim, seed=0) if name == "sim" else getattr(w, name)

    return [g for g in SHARED_GROUPS if any(group(w, g) != group(worlds[0], g) for w in worlds)]


class BatchedWorld:
    """N worlds of one scenario, the coupled model; params: one WorldParams for all or one per world (their
    swimmer and water parameters may differ, e.g. failed flippers or a current; camera, diver, oracle and sim
    settings, the sim's seed aside, must be equal: ``shared_groups_differ`` says which differ and the
    constructor refuses them). seeds: one per world."""

    def __init__(self, n: int, seeds, params: WorldParams | list[WorldParams] = WorldParams(), scenario: str | None = None):
        worlds = list(params) if isinstance(params, (list, tuple)) else [params] * n
        if len(worlds) != n:
            raise ValueError(f"{n} worlds need {n} WorldParams, got {len(worlds)}")
        if any(w.swimmer.hydro != "coupled" for w in worlds):
            raise ValueError("BatchedWorld runs the coupled model only")
        differ = shared_groups_differ(worlds)
        if differ:
            raise ValueError(f"BatchedWorld: the worlds' {', '.join(differ)} parameters differ; one batch shares them")
        warm_up()
        self.n = n
        self.worlds = worlds
        w0 = worlds[0]
        self.scenario = scenario or w0.sim.scenario
        self.control_rate_hz = w0.camera.rate_hz
        self.substeps = int(round(w0.sim.physics_rate_hz / self.control_rate_hz))
        self.dt_s = 1.0 / w0.sim.physics_rate_hz
        self.model = CoupledModel.from_params([w.swimmer for w in worlds], self.dt_s)
        self._extra = np.zeros((n, 3))
        self._attenuation = attenuation_map(w0.camera).astype(np.float32)  # as Camera holds it
        self.reset(seeds)

    # -- control ---------------------------------------------------------------------------------------
    def reset(self, seeds, rows=None) -> None:
        """Resets all worlds (rows None) or the given rows with these seeds, as SimCore.reset does."""
        seeds = [int(s) for s in np.atleast_1d(seeds)]
        w0 = self.worlds[0]
        if rows is None:
            if len(seeds) != self.n:
                raise ValueError(f"{self.n} worlds need {self.n} seeds, got {len(seeds)}")
            self.seeds = list(seeds)
            depth = w0.sim.start_depth_m
            self.cs = CoupledState.at_rest(np.tile([0.0, 0.0, -depth], (self.n, 1)), np.zeros(self.n),
                                           delay_steps(w0.swimmer, self.dt_s))
            self.water_on = np.array([self._water_active(w) for w in self.worlds])
            draws = [water_draws(s, w.water, on) for s, w, on in zip(seeds, self.worlds, self.water_on)]
            self.ws = water_state([w.water for w in self.worlds], self.water_on, [d[1] for d in draws],
                                  [d[0] for d in draws], np.array([w.swimmer.gravity_m_s2 for w in self.worlds]))
            self.imu_rngs = [np.random.default_rng(s + 7) for s in seeds]
            self.diver = DiverBatch(self.scenario, seeds, w0.diver, [(w0.diver.start_distance_m, 0.0, -depth)])
            cam = w0.camera
            self.oracle = OracleBatch(w0.oracle, cam.width_px, cam.height_px, [s + 1 for s in seeds], cam.turbidity)
            self.last_command_t_s = np.zeros(self.n)
            self.command_timed_out = np.zeros(self.n, dtype=bool)
            self.utime_base = np.zeros(self.n, dtype=np.int64)
            self.rejected_commands = np.zeros(self.n, dtype=int)
            self.clamped_commands = np.zeros(self.n, dtype=int)
            return
        rows = np.atleast_1d(rows)
        # as SimCore: time keeps growing across a reset, the next frame one control period after the last
        self.utime_base[rows] = self.utime[rows] + int(round(1e6 / self.control_rate_hz))
        fresh = BatchedWorld(len(rows), seeds, [self.worlds[i] for i in rows], self.scenario)
        self.cs.reset_rows(rows, fresh.cs)
        for name in ("on", "current_mean", "current_phase"):
            getattr(self.ws, name)[rows] = getattr(fresh.ws, name)
        for k, i in enumerate(rows):
            self.seeds[i] = seeds[k]
            self.imu_rngs[i] = fresh.imu_rngs[k]
            self.diver.rngs[i] = fresh.diver.rngs[k]
        for name in ("position", "yaw", "t_s", "velocity_body", "drift_m_s", "turn_rate", "segment_end_s"):
            getattr(self.diver, name)[rows] = getattr(fresh.diver, name)
        self.oracle.reset_rows(rows, [s + 1 for s in seeds])
        self.last_command_t_s[rows] = 0.0
        self.command_timed_out[rows] = False
        self.clamped_commands[rows] = 0

    def _water_active(self, w: WorldParams) -> bool:
        mode = w.water.water
        return mode == "on" or (mode == "auto" and self.scenario == "random")

    @property
    def t_s(self) -> np.ndarray:
        return self.cs.steps * self.dt_s

    @property
    def utime(self) -> np.ndarray:
        """Each world's frame time [us], growing across resets (SimCore.utime)."""
        return self.utime_base + np.round(self.t_s * 1e6).astype(np.int64)

    def apply_commands(self, commands: np.ndarray) -> np.ndarray:
        """Sets the commands (N, 5) the gait follows; rows with NaN or inf are rejected (the previous command
        stays, counted), out-of-range ones clamped (counted). Returns which rows were accepted."""
        commands = np.asarray(commands, dtype=float).reshape(self.n, 5)
        ok = np.all(np.isfinite(commands), axis=1)
        self.rejected_commands += ~ok
        clamped, was = clamp_commands(self.model, np.where(ok[:, None], commands, 0.0))
        self.clamped_commands += ok & was
        self.cs.command = np.where(ok[:, None], clamped, self.cs.command)
        self.last_command_t_s = np.where(ok, self.t_s, self.last_command_t_s)
        self.command_timed_out &= ~ok
        return ok

    def advance(self) -> None:
        """One control period for every world: the command timeout, the diver in the water, the physics."""
        t = self.t_s
        timeout = (t - self.last_command_t_s > np.array([w.sim.command_timeout_s for w in self.worlds])) & ~self.command_timed_out
        if np.any(timeout):  # like the robot's driver: no command for too long -> stop
            self.cs.command[timeout] = 0.0
            self.command_timed_out |= timeout
        diver_water, _ = water_flow(self.ws, self.diver.position, t)
        self.diver.step(1.0 / self.control_rate_hz, diver_water)
        noise = np.stack([rng.standard_normal((self.substeps, 4)) for rng in self.imu_rngs])
        coupled_steps(self.model, self.cs, self.ws, noise, self._extra, self.substeps)

    def step(self, commands: np.ndarray | None = None) -> None:
        """apply_commands (when given) then advance."""
        if commands is not None:
            self.apply_commands(commands)
        self.advance()

    # -- observation -----------------------------------------------------------------------------------
    def observe(self) -> WorldState:
        cs = self.cs
        rot = rotation_matrices(cs.quat)
        position, yaw, velocity = self.diver.pose()
        view = target_views(self.worlds[0].camera, self._attenuation, cs.position, rot, position, yaw)
        return WorldState(self.t_s, cs.position.copy(), cs.quat.copy(), rot, world_velocity(cs), cs.nu[:, 3:].copy(),
                          cs.command.copy(), cs.lag.copy(), position, yaw, velocity, view)


    def detect(self, view: TargetViews) -> list[list[tuple[float, float, float, float, float]]]:
        """The oracle's detections (x1, y1, x2, y2, confidence) per world for this frame's view (observe().view),
        through its measured error model (sim/oracle.py OracleBatch): call once per frame, as SimCore's
        outputs() calls its oracle, since each call draws from the worlds' Generators (seed + 1)."""
        return self.oracle.detect(view)


def with_faults(world: WorldParams, faulty) -> WorldParams:
    """world with these failed flippers (one bool per flipper)."""
    return dataclasses.replace(world, swimmer=dataclasses.replace(world.swimmer, flipper_faulty=tuple(bool(f) for f in faulty)))
