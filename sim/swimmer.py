"""The Aqua-class swimmer: two hydrodynamic models behind one class, SwimmerSim, which owns the
PyBullet client (DIRECT) as gym-pybullet-drones' BaseAviary does.

coupled (default): Fossen's 6-DOF body-frame equations with Lamb's added mass, the Munk moment, drag at
the centre of pressure, slender-wing lift of hull and flippers, flipper force limits and the robot's
rate-loop autopilot, stepped by sim/dynamics.py (N = 1; PyBullet only holds the pose the camera
renders). simple: the first releases' per-axis model, integrated by Bullet. The equations, frames,
signs and every coefficient's source: sim/README.md.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pybullet

from services.runtime.config import replace
from sim.dynamics import (
    LEVEL_ROWS,
    N_LEVELS,
    CoupledModel,
    CoupledState,
    added_mass,
    allocate,
    allocation_matrix,
    clamp_commands,
    coupled_steps,
    flipper_mounts,
    rotation_matrices,
    warm_up,
    water_draws,
    water_flow,
    water_state,
    world_velocity,
)
from sim.hydro import slender_lift
from sim.params import HYDRO_MODELS, N_FLIPPERS, PHYSICS_RATE_HZ, WATER_MODES, CameraParams, SwimmerParams, WaterParams


class FlipperGeometry:
    """The flippers' allocation matrix for one set of parameters and the body wrench of their thrusts."""

    def __init__(self, p: SwimmerParams):
        self.alloc = allocation_matrix(flipper_mounts(p))
        self._alloc_rows = self.alloc.tolist()

    def body_wrench(self, thrusts) -> list[float]:
        """[F_x, F_z, M_x, M_y, M_z] about the centre of mass of the flipper thrusts, body frame."""
        flat = [v for pair in thrusts for v in pair]
        return [sum(a * t for a, t in zip(row, flat)) for row in self._alloc_rows]


class GaitModel(FlipperGeometry):
    """Command -> per-flipper thrust (body frame), as the robot's gait controller does it open loop.

    The desired wrench inverts the nominal robot's steady state: forward thrust balances drag at the
    commanded speed, torque balances nominal angular drag at the commanded rate. So on the nominal
    robot the achieved rates equal the commands; more damping or a dead flipper makes them differ.
    Plain Python floats: this runs every physics step, where numpy's per-call overhead dominates.
    """

    def __init__(self, p: SwimmerParams):
        super().__init__(p)
        self.params = p
        self._pinv_rows = np.linalg.pinv(self.alloc).tolist()
        self._k_speed, _, self._k_heave = p.drag_coefs()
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
        for i in range(N_FLIPPERS):
            tx, tz = flat[2 * i], flat[2 * i + 1]
            if faulty[i]:
                tx = tz = 0.0
            else:
                norm = math.hypot(tx, tz)
                if norm > self._thrust_max:
                    tx, tz = tx * self._thrust_max / norm, tz * self._thrust_max / norm
            thrusts.append([tx, tz])
        return thrusts


SATURATION_PRIORITY = (("roll moment", (2,)), ("pitch and yaw moments", (3, 4)), ("heave force", (1,)),
                       ("forward force", (0,)))
"""(level, its rows of the wrench [F_x, F_z, M_x, M_y, M_z]) in the order in which the coupled model's
flippers serve the desired wrench when it exceeds their limits: each level gets the largest share (0..1)
of its part that still fits after the levels before it, so the robot keeps its attitude and steering and
gives up speed first."""
assert tuple(rows for _level, rows in SATURATION_PRIORITY) == LEVEL_ROWS


class FlipperAllocator(FlipperGeometry):
    """Desired body wrench -> per-flipper force (coupled model), with Aqua-like limits.

    Each flipper is a foil oscillating in the flow: the largest force it can give grows with the square
    of the relative flow speed, F_max = 1/2 rho S C (U_f^2 + u_r^2) (U_f the flow its own oscillation
    makes, u_r the forward speed through the water), so control authority grows with speed. All six
    together are bounded by a total budget (the drive's power): the hull's drag at the top speed,
    sum |T_i| <= 1/2 rho C_d,x A_x u_top^2. The wrench is split by levels (SATURATION_PRIORITY), each
    allocated least-norm over the six flippers' (T_x, T_z) and scaled down until every flipper and the
    total fit. A dead flipper gives no force; the gait does not know it (as on the robot). The arithmetic
    is sim/dynamics.py's allocate with N = 1 (the coupled model and the batched twin call it).
    """

    def __init__(self, p: SwimmerParams):
        super().__init__(p)
        self._model = CoupledModel.from_params([replace(p, flipper_faulty=(False,) * N_FLIPPERS)], 1.0)
        self.budget_n = float(self._model.budget_n[0])
        self.shares = [1.0] * N_LEVELS
        """Share of each priority level served in the last call (1: in full) [-]."""

    def flipper_limit_n(self, forward_flow_m_s: float) -> float:
        m = self._model
        return float(m.k_force[0] * (m.flap2[0] + forward_flow_m_s * forward_flow_m_s))

    def thrusts(self, wrench, forward_flow_m_s: float, faulty) -> list[list[float]]:
        """[T_x, T_z] per flipper [N], order of FLIPPERS, for the desired [F_x, F_z, M_x, M_y, M_z]."""
        shares = np.ones((1, N_LEVELS))
        flat = allocate(self._model, np.array([wrench], dtype=float), np.array([float(forward_flow_m_s)]), shares)[0]
        self.shares = shares[0].tolist()
        return [[0.0, 0.0] if faulty[i] else [float(flat[2 * i]), float(flat[2 * i + 1])] for i in range(N_FLIPPERS)]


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
                 physics_rate_hz: float = PHYSICS_RATE_HZ, control_rate_hz: float = CameraParams.rate_hz, seed: int = 0):
        ratio = physics_rate_hz / control_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError(f"the control rate ({control_rate_hz} Hz) must divide the physics rate "
                             f"({physics_rate_hz} Hz)")
        self.substeps = int(round(ratio))
        self.dt_s = 1.0 / physics_rate_hz
        self.physics_rate_hz = physics_rate_hz
        self.control_rate_hz = control_rate_hz
        warm_up()  # the kernels compiled or loaded now, not in the first frame
        self.client = pybullet.connect(pybullet.DIRECT)
        self.extra_force_body_n = (0.0, 0.0, 0.0)
        """Constant external force in the body frame [N]: disturbances and analytic tests."""
        self.body: int | None = None
        """PyBullet body id; made by reset."""
        self.rejected_commands = 0
        """Commands with NaN or inf, rejected, since the simulator started (across resets) [count]."""
        self.configure(params, water)
        self.reset(seed=seed)

    # -- set-up --------------------------------------------------------------------------------------
    def configure(self, params: SwimmerParams, water: WaterParams | None = None) -> None:
        """Sets (new) physical parameters; keeps the body's state."""
        if len(params.flipper_faulty) != N_FLIPPERS or len(params.angular_damping_nms) != 3:
            raise ValueError(f"flipper_faulty needs {N_FLIPPERS} entries and angular_damping_nms 3")
        if params.hydro not in HYDRO_MODELS:
            raise ValueError(f"unknown hydro model {params.hydro!r}; valid: {', '.join(HYDRO_MODELS)}")
        water = self.water if water is None else water
        if water.water not in WATER_MODES:
            raise ValueError(f"unknown water mode {water.water!r}; valid: {', '.join(WATER_MODES)}")
        self.params, self.water = params, water
        self.coupled = params.hydro == "coupled"
        self.gait = GaitModel(params)
        self.allocator = FlipperAllocator(params)
        self.added_mass = added_mass(params)
        # the coupled model's constants (sim/dynamics.py, N = 1); the delay line keeps its length until a reset
        self.model = CoupledModel.from_params([params], self.dt_s)
        cs = getattr(self, "cs", None)
        if cs is not None:
            self.model.delay_steps = cs.fifo.shape[1]
            self.ws = water_state([water], self.ws.on, self.ws.current_mean, self.ws.current_phase, params.gravity_m_s2)
        self._mass_diag = tuple(float(v) for v in self.model.mass_diag[0])
        self.faulty = tuple(bool(f) for f in params.flipper_faulty)
        self.damping = tuple(d * params.angular_damping_scale for d in params.angular_damping_nms)
        p = params
        self.lift = slender_lift(p.length_m, p.width_m, p.height_m, p.flipper_area_m2 / p.flipper_span_m,
                                 p.flipper_span_m, p.rho_kg_m3)
        self._drag_k = tuple(-k for k in p.drag_coefs())
        self._buoyancy_n = p.mass_kg * p.gravity_m_s2 * p.buoyancy_coef
        if self.body is not None:
            self._set_body_dynamics()

    def _set_body_dynamics(self) -> None:
        """Bullet's mass, inertia and gravity: the simple model lets Bullet integrate the rigid body; the
        coupled one solves the dynamics itself, so Bullet gets no gravity and an isotropic inertia
        (no gyroscopic term of its own) and only integrates the pose."""
        p, c = self.params, self.client
        inertia = (1.0, 1.0, 1.0) if self.coupled else p.inertia_kg_m2
        pybullet.changeDynamics(self.body, -1, mass=p.mass_kg, localInertiaDiagonal=inertia, linearDamping=0.0,
                                angularDamping=0.0, physicsClientId=c)
        pybullet.setGravity(0, 0, 0 if self.coupled else -p.gravity_m_s2, physicsClientId=c)

    def water_active(self, scenario: str) -> bool:
        """Whether currents and waves act in this scenario (WaterParams.water)."""
        mode = self.water.water
        return mode == "on" or (mode == "auto" and scenario == "random")

    def reset(self, position_m=(0.0, 0.0, -5.0), yaw_rad: float = 0.0, seed: int = 0,
              water_on: bool = False, draw_current: bool = True) -> None:
        """Puts the robot at rest; water_on turns the water on with the mean current current_m_s plus,
        when draw_current, a seeded uniform draw within +-current_max_m_s (the random scenario's); without
        the draw the mean current is current_m_s exactly (scripted runs, sim.step_response)."""
        c = self.client
        pybullet.resetSimulation(physicsClientId=c)
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.dt_s, numSubSteps=1, physicsClientId=c)
        p = self.params
        half = [p.length_m / 2, p.width_m / 2, p.height_m / 2]
        col = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.2, 0.2, 0.25, 1],
                                         physicsClientId=c)
        self.delay = ActuationDelay(p.transport_delay_s, p.lag_tau_s, self.dt_s)
        # the coupled model's state (sim/dynamics.py, N = 1): pose, body velocity, delay line, lag
        self.model.delay_steps = self.delay.delay_steps
        self.cs = CoupledState.at_rest(np.array([position_m], dtype=float), np.array([yaw_rad]), self.delay.delay_steps)
        self.body = pybullet.createMultiBody(p.mass_kg, col, vis, list(position_m), self.cs.quat[0].tolist(),
                                             physicsClientId=c)
        self._set_body_dynamics()
        self.command = (0.0,) * 5
        self.t_s = 0.0
        self.steps = 0
        self.water_on = bool(water_on)
        self._current_phase, self.current_mean_m_s = water_draws(seed, self.water, self.water_on, draw_current)
        self.ws = water_state([self.water], [self.water_on], [self.current_mean_m_s], [self._current_phase],
                              p.gravity_m_s2)
        self.imu_rng = np.random.default_rng(seed + 7)
        self.clamped_commands = 0

    @property
    def nu(self) -> list[float]:
        """Coupled model: body-frame velocity (u, v, w, p, q, r) [m/s, rad/s]."""
        return self.cs.nu[0].tolist()

    @nu.setter
    def nu(self, value) -> None:
        self.cs.nu[0] = value

    def set_pose(self, position_m, orientation_xyzw) -> None:
        """Puts the body at a pose (world position [m], quaternion xyzw), keeping its velocity."""
        self.cs.position[0] = position_m
        self.cs.quat[0] = np.asarray(orientation_xyzw, dtype=float) / np.linalg.norm(orientation_xyzw)
        pybullet.resetBasePositionAndOrientation(self.body, list(position_m), self.cs.quat[0].tolist(),
                                                 physicsClientId=self.client)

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
        clamped, was_clamped = clamp_commands(self.model, cmd[None])
        clamped = clamped[0]
        if was_clamped[0]:
            self.clamped_commands += 1
        self.command = tuple(float(v) for v in clamped)
        self.cs.command[0] = self.command
        return True

    # -- water ---------------------------------------------------------------------------------------
    def water_flow(self, position_m, t_s: float) -> tuple[list[float], list[float]]:
        """Water velocity [m/s] and its local acceleration [m/s^2] at a world point, world frame: the
        mean current plus a slow sinusoid per axis, plus linear deep-water waves travelling along
        world x, whose orbital velocity a omega exp(-k d) falls with the depth d below the surface
        (k = omega^2 / g, the deep-water dispersion relation; Airy theory)."""
        vel, acc = water_flow(self.ws, np.array([position_m], dtype=float), np.array([t_s], dtype=float))
        return vel[0].tolist(), acc[0].tolist()

    def water_velocity(self, position_m, t_s: float) -> np.ndarray:
        """Water velocity at a world point [m/s] (water_flow without the acceleration)."""
        return np.array(self.water_flow(position_m, t_s)[0])

    # -- physics -------------------------------------------------------------------------------------
    def step_physics(self) -> None:
        """One physics step of dt_s with the configured hydrodynamic model."""
        if self.coupled:
            self._step_coupled()
        else:
            self._step_simple()
        self.steps += 1
        self.t_s = self.steps * self.dt_s

    def _step_simple(self) -> None:
        """Forces from the current state and command, then Bullet integrates the rigid body."""
        c, body = self.client, self.body
        pos, orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
        (vx, vy, vz), (ax, ay, az) = pybullet.getBaseVelocity(body, physicsClientId=c)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = pybullet.getMatrixFromQuaternion(orn, physicsClientId=c)
        (wx, wy, wz), _ = self.water_flow(pos, self.t_s)
        dx, dy, dz = vx - wx, vy - wy, vz - wz
        # body-frame velocity relative to the water and angular velocity: R^T v
        ub, vb, wb = r0 * dx + r3 * dy + r6 * dz, r1 * dx + r4 * dy + r7 * dz, r2 * dx + r5 * dy + r8 * dz
        pb, qb, rb = r0 * ax + r3 * ay + r6 * az, r1 * ax + r4 * ay + r7 * az, r2 * ax + r5 * ay + r8 * az
        thrusts = self.gait.flipper_thrusts(self.delay.step(self.command), self.faulty)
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

    def _step_coupled(self) -> None:
        """Fossen's equations in the body frame (module docstring), sim/dynamics.py's coupled_step with N = 1
        (our own integrator); PyBullet only holds the resulting pose for the camera."""
        cs = self.cs
        coupled_steps(self.model, cs, self.ws, self.imu_rng.standard_normal(4).reshape(1, 1, 4),
                      np.array([self.extra_force_body_n], dtype=float))
        self.allocator.shares = cs.shares[0].tolist()
        pybullet.resetBasePositionAndOrientation(self.body, cs.position[0].tolist(), cs.quat[0].tolist(),
                                                 physicsClientId=self.client)

    def step_control(self) -> SwimmerState:
        """Advances one control period (substeps physics steps) and returns the new state."""
        for _ in range(self.substeps):
            self.step_physics()
        return self.state()

    def state(self) -> SwimmerState:
        c = self.client
        if self.coupled:  # the dynamics' own pose and velocity (sim/dynamics.py)
            cs = self.cs
            return SwimmerState(self.t_s, cs.position[0].copy(), cs.quat[0].copy(), rotation_matrices(cs.quat)[0],
                                world_velocity(cs)[0], cs.nu[0, 3:].copy())
        pos, orn = pybullet.getBasePositionAndOrientation(self.body, physicsClientId=c)
        rot = np.array(pybullet.getMatrixFromQuaternion(orn, physicsClientId=c)).reshape(3, 3)
        lin, ang = pybullet.getBaseVelocity(self.body, physicsClientId=c)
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
