"""The Aqua-class swimmer in PyBullet: gait model, actuation delay, hydrodynamics, buoyancy, currents.

One class, SwimmerSim, owns the PyBullet client (DIRECT), passes physicsClientId on every call and
steps physics at a fixed rate that the control rate must divide (gym-pybullet-drones' BaseAviary).

Frames: world z up; body x forward, y left, z up. The robot command's conventions (robot_cmd_t) map to
body angular velocity as omega_body = (roll, pitch, -yaw): positive yaw turns right, positive pitch
pitches the nose down.

Forces per physics step, all in SI units:
- thrust: the gait turns the (delayed, lagged) command into a desired wrench, allocates it to the six
  flippers (least-norm, each flipper thrusting in its body x-z plane at its mount point), saturates each
  flipper and zeroes faulty ones; the resulting forces and their moments r_i x T_i about the centre of
  mass are summed (the same as applying each at its mount point);
- drag: F_i = -1/2 rho C_d,i A_i v_i |v_i| on each body axis for the velocity relative to the water,
  computed in the body frame and rotated to the world frame;
- angular drag: tau_i = -D_i s omega_i in the body frame (s = angular_damping_scale);
- buoyancy: m g B_coef upward at the centre of buoyancy (buoyancy_offset_m above the centre of mass);
  PyBullet applies gravity m g downward.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pybullet

from services.runtime.config import replace
from sim.params import SwimmerParams, WaterParams

FLIPPERS = ("left_front", "left_mid", "left_rear", "right_front", "right_mid", "right_rear")
COMMAND_FIELDS = ("speed_m_s", "roll_rate_rad_s", "pitch_rate_rad_s", "yaw_rate_rad_s", "heave_m_s")


def flipper_mounts(p: SwimmerParams) -> np.ndarray:
    """Mount points of the six flippers in the body frame, order of FLIPPERS [m], shape (6, 3)."""
    left = [(x, p.flipper_y_m, 0.0) for x in p.flipper_x_m]
    right = [(x, -p.flipper_y_m, 0.0) for x in p.flipper_x_m]
    return np.array(left + right)


class GaitModel:
    """Command -> per-flipper thrust (body frame), as the robot's gait controller does it open loop.

    The desired wrench inverts the nominal robot's steady state: forward thrust balances drag at the
    commanded speed, torque balances nominal angular drag at the commanded rate. So on the nominal
    robot the achieved rates equal the commands; more damping or a dead flipper makes them differ.
    Plain Python floats: this runs every physics step, where numpy's per-call overhead dominates.
    """

    def __init__(self, p: SwimmerParams):
        self.params = p
        self.mounts = flipper_mounts(p)
        # columns: (T_x, T_z) of each flipper; rows: F_x, F_z, M_x, M_y, M_z about the centre of mass
        alloc = np.zeros((5, 12))
        for i, (x, y, _z) in enumerate(self.mounts):
            alloc[:, 2 * i] = (1.0, 0.0, 0.0, 0.0, -y)      # T_x: F_x, and M_z = -y T_x
            alloc[:, 2 * i + 1] = (0.0, 1.0, y, -x, 0.0)    # T_z: F_z, M_x = y T_z, M_y = -x T_z
        self.allocation = alloc
        self._alloc_rows = alloc.tolist()
        self._pinv_rows = np.linalg.pinv(alloc).tolist()
        self._k_speed = 0.5 * p.rho_kg_m3 * p.cd_x * p.area_x_m2
        self._k_heave = 0.5 * p.rho_kg_m3 * p.cd_z * p.area_z_m2
        self._k_rate = tuple(float(d) for d in p.angular_damping_nms)
        self._thrust_max = p.flipper_thrust_max_n

    def desired_wrench(self, cmd) -> list[float]:
        """[F_x, F_z, M_x, M_y, M_z] in the body frame [N, N m] for a command (speed, roll, pitch, yaw, heave)."""
        speed, roll, pitch, yaw, heave = cmd
        k = self._k_rate
        return [self._k_speed * speed * abs(speed), self._k_heave * heave * abs(heave),
                k[0] * roll, k[1] * pitch, -k[2] * yaw]

    def flipper_thrusts(self, cmd, faulty) -> list[list[float]]:
        """Thrust [T_x, T_z] per flipper [N], order of FLIPPERS: allocated, saturated, faulty ones zero."""
        w = self.desired_wrench(cmd)
        flat = [row[0] * w[0] + row[1] * w[1] + row[2] * w[2] + row[3] * w[3] + row[4] * w[4]
                for row in self._pinv_rows]
        thrusts = []
        for i in range(6):
            tx, tz = flat[2 * i], flat[2 * i + 1]
            if faulty[i]:
                tx = tz = 0.0
            else:
                norm = math.hypot(tx, tz)
                if norm > self._thrust_max:
                    tx, tz = tx * self._thrust_max / norm, tz * self._thrust_max / norm
            thrusts.append([tx, tz])
        return thrusts

    def body_wrench(self, thrusts) -> list[float]:
        """[F_x, F_z, M_x, M_y, M_z] about the centre of mass of the flipper thrusts, body frame."""
        flat = [v for pair in thrusts for v in pair]
        return [sum(a * t for a, t in zip(row, flat)) for row in self._alloc_rows]


class ActuationDelay:
    """Transport delay (a FIFO of whole physics steps) followed by a first-order lag, per command field."""

    def __init__(self, delay_s: float, tau_s: float, dt_s: float, size: int = 5):
        self.delay_steps = int(round(delay_s / dt_s))
        self.alpha = 1.0 if tau_s <= 0 else 1.0 - math.exp(-dt_s / tau_s)
        self.fifo: deque = deque([(0.0,) * size] * self.delay_steps)
        self.output = [0.0] * size

    def step(self, command) -> list[float]:
        self.fifo.append(command)
        delayed = self.fifo.popleft()
        a = self.alpha
        self.output = [o + a * (d - o) for o, d in zip(self.output, delayed)]
        return self.output


@dataclass
class SwimmerState:
    t_s: float
    position_m: np.ndarray
    orientation_xyzw: np.ndarray
    rotation: np.ndarray
    linear_velocity_m_s: np.ndarray
    angular_velocity_body_rad_s: np.ndarray

    @property
    def depth_m(self) -> float:
        return -float(self.position_m[2])

    @property
    def rpy_rad(self) -> tuple[float, float, float]:
        return tuple(pybullet.getEulerFromQuaternion(self.orientation_xyzw.tolist()))


class SwimmerSim:
    """Owns one PyBullet DIRECT client with the swimmer's rigid body; steps physics at a fixed rate."""

    def __init__(self, params: SwimmerParams = SwimmerParams(), water: WaterParams = WaterParams(),
                 physics_rate_hz: float = 100.0, control_rate_hz: float = 25.0, seed: int = 0):
        ratio = physics_rate_hz / control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError(f"the control rate ({control_rate_hz} Hz) must divide the physics rate "
                             f"({physics_rate_hz} Hz)")
        self.substeps = int(round(ratio))
        self.dt_s = 1.0 / physics_rate_hz
        self.physics_rate_hz = physics_rate_hz
        self.control_rate_hz = control_rate_hz
        self.client = pybullet.connect(pybullet.DIRECT)
        self.extra_force_body_n = (0.0, 0.0, 0.0)
        """Constant external force in the body frame [N]: disturbances and analytic tests."""
        self.configure(params, water)
        self.reset(seed=seed)

    # -- set-up --------------------------------------------------------------------------------------
    def configure(self, params: SwimmerParams, water: WaterParams | None = None) -> None:
        """Sets (new) physical parameters; keeps the body's state."""
        if len(params.flipper_faulty) != 6 or len(params.angular_damping_nms) != 3:
            raise ValueError("flipper_faulty needs 6 entries and angular_damping_nms 3")
        self.params = params
        if water is not None:
            self.water = water
        self.gait = GaitModel(params)
        self.faulty = tuple(bool(f) for f in params.flipper_faulty)
        self.damping = tuple(d * params.angular_damping_scale for d in params.angular_damping_nms)
        p = params
        self._drag_k = tuple(-0.5 * p.rho_kg_m3 * cd * a for cd, a in
                             ((p.cd_x, p.area_x_m2), (p.cd_y, p.area_y_m2), (p.cd_z, p.area_z_m2)))
        w = self.water
        self._water_still = not (any(w.current_m_s) or w.current_variation_m_s or w.wave_amplitude_m)
        self._buoyancy_n = p.mass_kg * p.gravity_m_s2 * p.buoyancy_coef
        self._cmd_low = np.array([-p.speed_max_m_s, -p.rate_max_rad_s, -p.rate_max_rad_s, -p.rate_max_rad_s,
                                  -p.heave_max_m_s])
        self._cmd_high = -self._cmd_low
        if hasattr(self, "body"):
            pybullet.changeDynamics(self.body, -1, mass=p.mass_kg, localInertiaDiagonal=p.inertia_kg_m2,
                                    physicsClientId=self.client)
            pybullet.setGravity(0, 0, -p.gravity_m_s2, physicsClientId=self.client)

    def reset(self, position_m=(0.0, 0.0, -5.0), yaw_rad: float = 0.0, seed: int = 0) -> None:
        c = self.client
        pybullet.resetSimulation(physicsClientId=c)
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.dt_s, numSubSteps=1, physicsClientId=c)
        p = self.params
        pybullet.setGravity(0, 0, -p.gravity_m_s2, physicsClientId=c)
        half = [p.length_m / 2, p.width_m / 2, p.height_m / 2]
        col = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.2, 0.2, 0.25, 1],
                                         physicsClientId=c)
        orn = pybullet.getQuaternionFromEuler([0, 0, yaw_rad])
        self.body = pybullet.createMultiBody(p.mass_kg, col, vis, list(position_m), orn, physicsClientId=c)
        pybullet.changeDynamics(self.body, -1, linearDamping=0.0, angularDamping=0.0,
                                localInertiaDiagonal=p.inertia_kg_m2, physicsClientId=c)
        self.delay = ActuationDelay(p.transport_delay_s, p.lag_tau_s, self.dt_s)
        self.command = (0.0,) * 5
        self.t_s = 0.0
        self.steps = 0
        self.rng = np.random.default_rng(seed)
        self._current_phase = self.rng.uniform(0, 2 * np.pi, size=3)
        self.last_thrusts = [[0.0, 0.0] for _ in range(6)]
        self.rejected_commands = 0
        self.clamped_commands = 0

    def set_faults(self, faulty) -> None:
        self.configure(replace(self.params, flipper_faulty=tuple(bool(f) for f in faulty)))

    # -- commands ------------------------------------------------------------------------------------
    def set_command(self, speed_m_s=0.0, roll_rate_rad_s=0.0, pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0,
                    heave_m_s=0.0) -> bool:
        """Sets the command the gait follows from now on (it takes effect after the delay).

        A command with NaN or inf is rejected (counted, the previous command stays); out-of-range
        values are clamped (counted). Returns False when rejected."""
        cmd = np.array([speed_m_s, roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s, heave_m_s], dtype=float)
        if not np.all(np.isfinite(cmd)):
            self.rejected_commands += 1
            return False
        clamped = np.clip(cmd, self._cmd_low, self._cmd_high)
        if np.any(clamped != cmd):
            self.clamped_commands += 1
        self.command = tuple(float(v) for v in clamped)
        return True

    # -- physics -------------------------------------------------------------------------------------
    def water_velocity(self, position_m: np.ndarray, t_s: float) -> np.ndarray:
        """Current (constant + slow sinusoid) plus wave orbital velocity decaying with depth [m/s]."""
        w = self.water
        v = np.array(w.current_m_s, dtype=float)
        if w.current_variation_m_s:
            v = v + w.current_variation_m_s * np.sin(2 * np.pi * t_s / w.current_period_s + self._current_phase)
        if w.wave_amplitude_m:
            omega = 2 * np.pi / w.wave_period_s
            k = omega**2 / self.params.gravity_m_s2  # deep-water dispersion
            depth = max(0.0, w.surface_z_m - position_m[2])
            amp = w.wave_amplitude_m * omega * math.exp(-k * depth)
            phase = omega * t_s - k * position_m[0]
            v = v + np.array([amp * math.cos(phase), 0.0, amp * math.sin(phase)])
        return v

    def step_physics(self) -> None:
        """One physics step of dt_s: forces from the current state and command, then Bullet integrates."""
        c, body = self.client, self.body
        pos, orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
        (vx, vy, vz), (ax, ay, az) = pybullet.getBaseVelocity(body, physicsClientId=c)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = pybullet.getMatrixFromQuaternion(orn, physicsClientId=c)
        if self._water_still:
            dx, dy, dz = vx, vy, vz
        else:
            wx, wy, wz = self.water_velocity(np.array(pos), self.t_s)
            dx, dy, dz = vx - wx, vy - wy, vz - wz
        # body-frame velocity relative to the water and angular velocity: R^T v
        ub, vb, wb = r0 * dx + r3 * dy + r6 * dz, r1 * dx + r4 * dy + r7 * dz, r2 * dx + r5 * dy + r8 * dz
        pb, qb, rb = r0 * ax + r3 * ay + r6 * az, r1 * ax + r4 * ay + r7 * az, r2 * ax + r5 * ay + r8 * az
        thrusts = self.gait.flipper_thrusts(self.delay.step(self.command), self.faulty)
        self.last_thrusts = thrusts
        tfx, tfz, tmx, tmy, tmz = self.gait.body_wrench(thrusts)
        kx, ky, kz = self._drag_k
        ex, ey, ez = self.extra_force_body_n
        fx = tfx + kx * ub * abs(ub) + ex
        fy = ky * vb * abs(vb) + ey
        fz = tfz + kz * wb * abs(wb) + ez
        dpx, dpy, dpz = self.damping
        mx, my, mz = tmx - dpx * pb, tmy - dpy * qb, tmz - dpz * rb
        # to the world frame; buoyancy up at the centre of buoyancy (lever h along body z)
        b, h = self._buoyancy_n, self.params.buoyancy_offset_m
        force = [r0 * fx + r1 * fy + r2 * fz, r3 * fx + r4 * fy + r5 * fz, r6 * fx + r7 * fy + r8 * fz + b]
        # (h * z_body) x (0, 0, b) = h b (z_y, -z_x, 0), with z_body = (r2, r5, r8)
        torque = [r0 * mx + r1 * my + r2 * mz + h * b * r5, r3 * mx + r4 * my + r5 * mz - h * b * r2,
                  r6 * mx + r7 * my + r8 * mz]
        pybullet.applyExternalForce(body, -1, force, pos, pybullet.WORLD_FRAME, physicsClientId=c)
        pybullet.applyExternalTorque(body, -1, torque, pybullet.WORLD_FRAME, physicsClientId=c)
        pybullet.stepSimulation(physicsClientId=c)
        self.steps += 1
        self.t_s = self.steps * self.dt_s

    def step_control(self) -> SwimmerState:
        """Advances one control period (substeps physics steps) and returns the new state."""
        for _ in range(self.substeps):
            self.step_physics()
        return self.state()

    def state(self) -> SwimmerState:
        c = self.client
        pos, orn = pybullet.getBasePositionAndOrientation(self.body, physicsClientId=c)
        lin, ang = pybullet.getBaseVelocity(self.body, physicsClientId=c)
        rot = np.array(pybullet.getMatrixFromQuaternion(orn, physicsClientId=c)).reshape(3, 3)
        return SwimmerState(self.t_s, np.array(pos), np.array(orn), rot, np.array(lin), rot.T @ np.array(ang))

    def close(self) -> None:
        if self.client is not None and pybullet.isConnected(physicsClientId=self.client):
            pybullet.disconnect(physicsClientId=self.client)
        self.client = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
