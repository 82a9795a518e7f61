"""The Aqua-class swimmer in PyBullet: two hydrodynamic models behind one class.

One class, SwimmerSim, owns the PyBullet client (DIRECT), passes physicsClientId on every call and
steps physics at a fixed rate that the control rate must divide (gym-pybullet-drones' BaseAviary).

Frames: world z up; body x forward, y left, z up, origin at the centre of mass (CG). The robot
command's conventions (robot_cmd_t) map to body angular velocity as omega_body = (roll, pitch, -yaw):
positive yaw turns right, positive pitch pitches the nose down. Every command passes a transport
delay and a first-order lag (ActuationDelay) before it acts.

coupled (default): Fossen's body-frame equations of motion ("Handbook of Marine Craft Hydrodynamics
and Motion Control", 2011, eq. 7.190) with nu = (u, v, w, p, q, r), nu_r = nu - nu_c the velocity
relative to the water (nu_c the current in the body frame) and M = M_RB + M_A diagonal:

    M nu_dot = tau_thrust - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g(eta) + tau_water

- M_RB = diag(m, m, m, I_x, I_y, I_z) (solid box inertia), M_A = diag(X_u', Y_v', Z_w', K_p', M_q', N_r')
  from Lamb's ellipsoid formulas (sim/hydro.py). The heave added mass is about 2.8 times the 17 kg body.
- C_RB(nu) nu = (omega x m v, omega x I omega); C_A(nu_r) nu_r = (omega x A_l v_r, v_r x A_l v_r +
  omega x A_a omega) (Fossen eq. 6.43). The term v_r x A_l v_r is the Munk moment: at a nose-up angle
  of attack it pitches the nose further up (Z_w' > X_u'), destabilising.
- D: quadratic drag -1/2 rho C_d,i A_i v_r,i |v_r,i| per body axis, acting at the centre of pressure
  (the hull centroid, buoyancy_offset_m above the CG), so it also gives moments r_cp x F: sway drag in
  a turn rolls the robot; plus linear angular damping -D_i s omega_i.
- D also holds the lift of the hull and the flippers (sim/hydro.py slender_lift; issue 22), linear in the
  forward flow |u_r| and the local cross-flow, each a slender wing (Jones' C_L_alpha = pi AR / 2, the
  slender-body lift rho pi (span / 2)^2 U^2 alpha of Newman's "Marine Hydrodynamics" ch. 7):
  the hull in heave, K_z = rho pi (width / 2)^2, and in sway, K_y = rho pi (height / 2)^2, both acting at
  its downstream edge x_T = -sign(u_r) L / 2 at the centroid's height h (slender-body theory: the Kutta
  condition's force at the trailing edge, beside the ideal flow's Munk moment), F_z = -K_z |u_r| (w_r - q x_T),
  F_y = -K_y |u_r| (v_r + r x_T - p h); each flipper, a horizontal plate at its hip (x_i, y_i),
  F_z,i = -K_f |u_r| (w_r + p y_i - q x_i), K_f = rho pi (flipper span / 2)^2 (no side force: a lateral flow
  runs along a horizontal plate's span). Linearised about u > 0 these are Z_w = -(K_z + 6 K_f) u,
  M_w = (Z_w' - X_u') u - K_z u L / 2 (Munk moment minus the lift's lever: statically stable, barely),
  M_q = -(K_z L^2 / 4 + K_f sum x_i^2) u, Y_v = -K_y u, N_v = (K_y L / 2 - (Y_v' - X_u')) u,
  N_r = -K_y u L^2 / 4, K_p = -K_f u sum y_i^2 (values: sim/README.md). lift_scale = 0 removes them.
- g(eta): gravity m g at the CG, buoyancy m g B_coef at the hull centroid (the righting lever).
- tau_water: the Froude-Krylov and added-mass force of an accelerating flow (waves),
  (rho V + A_l) a_water, rho V = m B_coef the displaced mass.
- tau_thrust: the flippers (FlipperAllocator), forces in each flipper's body x-z plane at its hip
  (x_i, +-flipper_y_m, buoyancy_offset_m + flipper_z_m), with moments r_i x T_i.

Numerically: the added-mass terms depend on the acceleration, and feeding them back from the last step
(as forces on a Bullet body of mass m) diverges once an added mass exceeds the body's mass, which the
heave added mass does. So the equations are solved here for nu_dot with the whole M (diagonal: one
division per axis), nu is integrated semi-implicitly (velocity first), and PyBullet, with gravity off,
integrates the pose from the new velocity, holds the body for the camera and renders it; Bullet's own
velocity after the step is not used (it would add its gyroscopic term a second time).

The robot's low-level autopilot (Autopilot) closes the loop on the IMU, as Aqua's does: the delayed
command sets body-rate setpoints (roll: hold zero roll angle), a proportional rate loop on the noisy
gyro plus the nominal damping feed-forward gives the desired moments; speed and heave are open loop
(drag feed-forward), as the gait sets them. No integral term: a persistent disturbance (a dead
flipper, more damping) leaves a steady rate error of 1 / (1 + autopilot_rate_gain) of it.

simple: per-axis drag at the CG, no added mass, the gait inverts the nominal robot's steady state
exactly (GaitModel), flippers saturate only at flipper_thrust_max_n: the model of the first releases.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import pybullet

from services.runtime.config import replace
from sim.hydro import ellipsoid_added_mass, slender_lift
from sim.params import HYDRO_MODELS, N_FLIPPERS, PHYSICS_RATE_HZ, WATER_MODES, CameraParams, SwimmerParams, WaterParams


def flipper_mounts(p: SwimmerParams) -> np.ndarray:
    """Mount points of the six flippers in the body frame, order of FLIPPERS [m], shape (6, 3): the
    simple model puts them in the CG's plane, the coupled one at the hips' real height."""
    z = p.buoyancy_offset_m + p.flipper_z_m if p.hydro == "coupled" else 0.0
    left = [(x, p.flipper_y_m, z) for x in p.flipper_x_m]
    right = [(x, -p.flipper_y_m, z) for x in p.flipper_x_m]
    return np.array(left + right)


def allocation_matrix(mounts: np.ndarray) -> np.ndarray:
    """Rows F_x, F_z, M_x, M_y, M_z about the CG; columns (T_x, T_z) of each flipper (its body x-z plane)."""
    alloc = np.zeros((5, 2 * len(mounts)))
    for i, (x, y, z) in enumerate(mounts):
        alloc[:, 2 * i] = (1.0, 0.0, 0.0, z, -y)       # T_x: F_x, M_y = z T_x, M_z = -y T_x
        alloc[:, 2 * i + 1] = (0.0, 1.0, y, -x, 0.0)   # T_z: F_z, M_x = y T_z, M_y = -x T_z
    return alloc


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


def _largest_share(a: list[float], b: list[float], limit: float) -> float:
    """Largest s in [0, 1] with |a + s b| <= limit for 2-vectors a, b (|a| <= limit holds)."""
    bb = b[0] * b[0] + b[1] * b[1]
    if bb == 0.0:
        return 1.0
    ab = a[0] * b[0] + a[1] * b[1]
    aa = a[0] * a[0] + a[1] * a[1]
    # |a + s b|^2 = limit^2: s = (-ab + sqrt(ab^2 - bb (aa - limit^2))) / bb, the positive root
    disc = ab * ab - bb * (aa - limit * limit)
    s = (-ab + math.sqrt(max(0.0, disc))) / bb
    return min(1.0, max(0.0, s))


class FlipperAllocator(FlipperGeometry):
    """Desired body wrench -> per-flipper force (coupled model), with Aqua-like limits.

    Each flipper is a foil oscillating in the flow: the largest force it can give grows with the square
    of the relative flow speed, F_max = 1/2 rho S C (U_f^2 + u_r^2) (U_f the flow its own oscillation
    makes, u_r the forward speed through the water), so control authority grows with speed. All six
    together are bounded by a total budget (the drive's power): the hull's drag at the top speed,
    sum |T_i| <= 1/2 rho C_d,x A_x u_top^2. The wrench is split by levels (SATURATION_PRIORITY), each
    allocated least-norm over the six flippers' (T_x, T_z) and scaled down until every flipper and the
    total fit. A dead flipper gives no force; the gait does not know it (as on the robot).
    """

    def __init__(self, p: SwimmerParams):
        super().__init__(p)
        pinv = np.linalg.pinv(self.alloc)
        # flipper thrust per unit of each wrench component: columns of the pseudo-inverse
        self._unit = [pinv[:, k].tolist() for k in range(5)]
        self._levels = tuple(rows for _level, rows in SATURATION_PRIORITY)
        self._k_force = 0.5 * p.rho_kg_m3 * p.flipper_area_m2 * p.flipper_force_coef
        self._flap2 = p.flipper_flap_speed_m_s ** 2
        self.budget_n = p.drag_coefs()[0] * p.speed_top_m_s ** 2
        self.shares = [1.0] * len(self._levels)
        """Share of each priority level served in the last call (1: in full) [-]."""

    def flipper_limit_n(self, forward_flow_m_s: float) -> float:
        return self._k_force * (self._flap2 + forward_flow_m_s * forward_flow_m_s)

    def thrusts(self, wrench, forward_flow_m_s: float, faulty) -> list[list[float]]:
        """[T_x, T_z] per flipper [N], order of FLIPPERS, for the desired [F_x, F_z, M_x, M_y, M_z]."""
        limit = self.flipper_limit_n(forward_flow_m_s)
        parts = []
        for rows in self._levels:
            part = [0.0] * (2 * N_FLIPPERS)
            for k in rows:
                wk, unit = wrench[k], self._unit[k]
                if wk:
                    for j in range(2 * N_FLIPPERS):
                        part[j] += unit[j] * wk
            parts.append(part)
        acc = [sum(col) for col in zip(*parts)]
        norms = [math.hypot(acc[2 * i], acc[2 * i + 1]) for i in range(N_FLIPPERS)]
        if max(norms) <= limit and sum(norms) <= self.budget_n:  # the usual case: everything fits
            self.shares = [1.0] * len(parts)
        else:
            acc = [0.0] * (2 * N_FLIPPERS)
            for level, part in enumerate(parts):
                share = 1.0
                for i in range(N_FLIPPERS):
                    share = min(share, _largest_share(acc[2 * i:2 * i + 2], part[2 * i:2 * i + 2], limit))
                if self._total(acc, part, share) > self.budget_n:  # convex in the share: bisect the budget
                    lo, hi = 0.0, share
                    for _ in range(20):
                        mid = 0.5 * (lo + hi)
                        lo, hi = (mid, hi) if self._total(acc, part, mid) <= self.budget_n else (lo, mid)
                    share = lo
                self.shares[level] = share
                for j in range(2 * N_FLIPPERS):
                    acc[j] += share * part[j]
        return [[0.0, 0.0] if faulty[i] else [acc[2 * i], acc[2 * i + 1]] for i in range(N_FLIPPERS)]

    @staticmethod
    def _total(acc, part, share) -> float:
        return sum(math.hypot(acc[2 * i] + share * part[2 * i], acc[2 * i + 1] + share * part[2 * i + 1])
                   for i in range(N_FLIPPERS))


class Autopilot:
    """The robot's low-level controller (coupled model): body-rate setpoints from the delayed command
    (roll: hold zero roll), a proportional loop on the gyro with the nominal damping as feed-forward
    for the moments, open-loop drag feed-forward for speed and heave (the gait's amplitude)."""

    def __init__(self, p: SwimmerParams, rotational_inertia_kg_m2):
        self._k_speed, _, self._k_heave = p.drag_coefs()
        self._ff = tuple(float(d) for d in p.angular_damping_nms)  # the nominal robot's damping
        # gain per axis for the closed-loop time constant: (I + I_a) / (D + K) = tau
        self._kp = tuple(max(0.0, i / p.autopilot_tau_s - d) if p.autopilot_tau_s > 0 else 0.0
                         for i, d in zip(rotational_inertia_kg_m2, self._ff))
        self._k_roll = p.autopilot_roll_gain_1_s

    def wrench(self, cmd, gyro_body, roll_rad: float) -> list[float]:
        """[F_x, F_z, M_x, M_y, M_z] for a command (speed, roll, pitch, yaw, heave), the measured body
        rates [rad/s] and roll angle [rad]."""
        speed, roll_rate, pitch_rate, yaw_rate, heave = cmd
        setpoint = (roll_rate - self._k_roll * roll_rad, pitch_rate, -yaw_rate)
        m = [ff * sp + kp * (sp - g) for ff, kp, sp, g in zip(self._ff, self._kp, setpoint, gyro_body)]
        return [self._k_speed * speed * abs(speed), self._k_heave * heave * abs(heave), m[0], m[1], m[2]]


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
        self.added_mass = ellipsoid_added_mass(*params.hull_semi_axes_m, params.rho_kg_m3)
        m, inertia = params.mass_kg, params.inertia_kg_m2
        self._mass_diag = tuple(m + a for a in self.added_mass.linear) + tuple(
            i + a for i, a in zip(inertia, self.added_mass.angular))
        self.autopilot = Autopilot(params, self._mass_diag[3:])
        self.faulty = tuple(bool(f) for f in params.flipper_faulty)
        self.damping = tuple(d * params.angular_damping_scale for d in params.angular_damping_nms)
        p = params
        self.lift = slender_lift(p.length_m, p.width_m, p.height_m, p.flipper_area_m2 / p.flipper_span_m,
                                 p.flipper_span_m, p.rho_kg_m3)
        s = p.lift_scale
        self._lift_k = (s * self.lift.hull_heave_kg_m, s * self.lift.hull_sway_kg_m, s * self.lift.flipper_kg_m)
        mounts = flipper_mounts(p)
        xs, ys = mounts[:, 0], mounts[:, 1]
        # sums over the six flippers for their lift's force and moments (module docstring)
        self._fin_sums = tuple(float(v) for v in (len(xs), ys.sum(), xs.sum(), (ys * ys).sum(), (xs * ys).sum(),
                                                  (xs * xs).sum()))
        self._drag_k = tuple(-k for k in p.drag_coefs())
        self._buoyancy_n = p.mass_kg * p.gravity_m_s2 * p.buoyancy_coef
        self._cmd_low = np.array([-p.speed_max_m_s, -p.rate_max_rad_s, -p.rate_max_rad_s, -p.rate_max_rad_s,
                                  -p.heave_max_m_s])
        self._cmd_high = -self._cmd_low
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
        orn = pybullet.getQuaternionFromEuler([0, 0, yaw_rad])
        self.body = pybullet.createMultiBody(p.mass_kg, col, vis, list(position_m), orn, physicsClientId=c)
        self._set_body_dynamics()
        self.delay = ActuationDelay(p.transport_delay_s, p.lag_tau_s, self.dt_s)
        self.command = (0.0,) * 5
        self.t_s = 0.0
        self.steps = 0
        self.rng = np.random.default_rng(seed)
        w = self.water
        self._current_phase = self.rng.uniform(0, 2 * np.pi, size=3)
        drawn = self.rng.uniform(-1.0, 1.0, size=3) * np.asarray(w.current_max_m_s, dtype=float)
        self.water_on = bool(water_on)
        if not draw_current:
            drawn = np.zeros(3)
        self.current_mean_m_s = (np.asarray(w.current_m_s, dtype=float) + drawn) if water_on else np.zeros(3)
        self.imu_rng = np.random.default_rng(seed + 7)
        self.nu = [0.0] * 6  # coupled model: body-frame velocity (u, v, w, p, q, r) [m/s, rad/s]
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

    # -- water ---------------------------------------------------------------------------------------
    def water_flow(self, position_m, t_s: float) -> tuple[list[float], list[float]]:
        """Water velocity [m/s] and its local acceleration [m/s^2] at a world point, world frame: the
        mean current plus a slow sinusoid per axis, plus linear deep-water waves travelling along
        world x, whose orbital velocity a omega exp(-k d) falls with the depth d below the surface
        (k = omega^2 / g, the deep-water dispersion relation; Airy theory)."""
        w = self.water
        if not self.water_on:
            return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        vel = self.current_mean_m_s.tolist()
        acc = [0.0, 0.0, 0.0]
        if w.current_variation_m_s:
            omega_c = 2 * math.pi / w.current_period_s
            for i in range(3):
                phase = omega_c * t_s + self._current_phase[i]
                vel[i] += w.current_variation_m_s * math.sin(phase)
                acc[i] += w.current_variation_m_s * omega_c * math.cos(phase)
        if w.wave_amplitude_m:
            omega = 2 * math.pi / w.wave_period_s
            k = omega * omega / self.params.gravity_m_s2
            depth = max(0.0, w.surface_z_m - position_m[2])
            amp = w.wave_amplitude_m * omega * math.exp(-k * depth)
            theta = k * position_m[0] - omega * t_s
            cos_t, sin_t = math.cos(theta), math.sin(theta)
            vel[0] += amp * cos_t
            vel[2] += amp * sin_t
            acc[0] += amp * omega * sin_t
            acc[2] -= amp * omega * cos_t
        return vel, acc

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
        """Fossen's equations in the body frame (module docstring) solved for nu_dot, nu integrated
        semi-implicitly, then Bullet integrates the pose from the new velocity."""
        c, body, p = self.client, self.body, self.params
        pos, orn = pybullet.getBasePositionAndOrientation(body, physicsClientId=c)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = pybullet.getMatrixFromQuaternion(orn, physicsClientId=c)
        u, v, w, pr, qr, rr = self.nu
        # the water in the body frame (R^T x); its body-frame rate of change adds -omega x nu_c
        (wx, wy, wz), (awx, awy, awz) = self.water_flow(pos, self.t_s)
        cu, cv, cw = r0 * wx + r3 * wy + r6 * wz, r1 * wx + r4 * wy + r7 * wz, r2 * wx + r5 * wy + r8 * wz
        au, av, aw = r0 * awx + r3 * awy + r6 * awz, r1 * awx + r4 * awy + r7 * awz, r2 * awx + r5 * awy + r8 * awz
        ur, vr, wr = u - cu, v - cv, w - cw
        # the IMU: gyro and roll angle with white noise; roll = atan2(R_zy, R_zz)
        n = self.imu_rng.standard_normal(4)
        gn, rn = p.gyro_noise_rad_s, p.roll_noise_rad
        gyro = (pr + gn * n[0], qr + gn * n[1], rr + gn * n[2])
        roll = math.atan2(r7, r8) + rn * n[3]
        wrench = self.autopilot.wrench(self.delay.step(self.command), gyro, roll)
        thrusts = self.allocator.thrusts(wrench, ur, self.faulty)
        tfx, tfz, tmx, tmy, tmz = self.allocator.body_wrench(thrusts)
        a1, a2, a3 = self.added_mass.linear
        m = p.mass_kg
        m_u, m_v, m_w, i_p, i_q, i_r = self._mass_diag
        h = p.buoyancy_offset_m
        # drag at the centre of pressure (0, 0, h): force and moment (0, 0, h) x F = (-h F_y, h F_x, 0)
        kx, ky, kz = self._drag_k
        fdx, fdy, fdz = kx * ur * abs(ur), ky * vr * abs(vr), kz * wr * abs(wr)
        # gravity at the CG, buoyancy at the centroid; world up in the body frame is R^T e_z = (r6, r7, r8)
        b = self._buoyancy_n
        net = b - m * p.gravity_m_s2
        # Coriolis-centripetal: rigid body on nu, added mass on nu_r
        px_, py_, pz_ = m * u + a1 * ur, m * v + a2 * vr, m * w + a3 * wr
        qx_, qy_, qz_ = a1 * ur, a2 * vr, a3 * wr
        lx, ly, lz = i_p * pr, i_q * qr, i_r * rr
        # flow acceleration: Froude-Krylov rho V a plus M_A nu_c_dot, nu_c_dot = a_b - omega x nu_c
        rho_v = m * p.buoyancy_coef
        dcu, dcv, dcw = au - (qr * cw - rr * cv), av - (rr * cu - pr * cw), aw - (pr * cv - qr * cu)
        ex, ey, ez = self.extra_force_body_n
        fx = tfx + fdx + net * r6 - (qr * pz_ - rr * py_) + rho_v * au + a1 * dcu + ex
        fy = fdy + net * r7 - (rr * px_ - pr * pz_) + rho_v * av + a2 * dcv + ey
        fz = tfz + fdz + net * r8 - (pr * py_ - qr * px_) + rho_v * aw + a3 * dcw + ez
        dpx, dpy, dpz = self.damping
        mx = tmx - h * fdy - h * b * r7 - dpx * pr - (qr * lz - rr * ly) - (vr * qz_ - wr * qy_)
        my = tmy + h * fdx + h * b * r6 - dpy * qr - (rr * lx - pr * lz) - (wr * qx_ - ur * qz_)
        mz = tmz - dpz * rr - (pr * ly - qr * lx) - (ur * qy_ - vr * qx_)
        # lift (sim/hydro.py slender_lift), linear in the forward flow |u_r| and the local cross-flow
        k_lz, k_ly, k_lf = self._lift_k
        if k_lz or k_ly or k_lf:
            ua = abs(ur)
            # the hull's: at the downstream edge x_T of the hull's centre plane, height h; there the cross-flow
            # is v_r + r x_T - p h and w_r - q x_T ((omega x r) at (x_T, 0, h))
            x_t = -0.5 * p.length_m if ur >= 0.0 else 0.5 * p.length_m
            flz = -k_lz * ua * (wr - qr * x_t)
            fly = -k_ly * ua * (vr + rr * x_t - pr * h)
            # the flippers': at each hip (x_i, y_i), heave cross-flow w_r + p y_i - q x_i; summed over the six
            n_f, sy, sx, syy, sxy, sxx = self._fin_sums
            kf = k_lf * ua
            ffz = -kf * (n_f * wr + sy * pr - sx * qr)
            fy += fly
            fz += flz + ffz
            mx += -h * fly - kf * (sy * wr + syy * pr - sxy * qr)
            my += -x_t * flz + kf * (sx * wr + sxy * pr - sxx * qr)
            mz += x_t * fly
        dt = self.dt_s
        self.nu = nu = [u + dt * fx / m_u, v + dt * fy / m_v, w + dt * fz / m_w,
                        pr + dt * mx / i_p, qr + dt * my / i_q, rr + dt * mz / i_r]
        vel = [r0 * nu[0] + r1 * nu[1] + r2 * nu[2], r3 * nu[0] + r4 * nu[1] + r5 * nu[2],
               r6 * nu[0] + r7 * nu[1] + r8 * nu[2]]
        ang = [r0 * nu[3] + r1 * nu[4] + r2 * nu[5], r3 * nu[3] + r4 * nu[4] + r5 * nu[5],
               r6 * nu[3] + r7 * nu[4] + r8 * nu[5]]
        pybullet.resetBaseVelocity(body, vel, ang, physicsClientId=c)
        pybullet.stepSimulation(physicsClientId=c)

    def step_control(self) -> SwimmerState:
        """Advances one control period (substeps physics steps) and returns the new state."""
        for _ in range(self.substeps):
            self.step_physics()
        return self.state()

    def state(self) -> SwimmerState:
        c = self.client
        pos, orn = pybullet.getBasePositionAndOrientation(self.body, physicsClientId=c)
        rot = np.array(pybullet.getMatrixFromQuaternion(orn, physicsClientId=c)).reshape(3, 3)
        if self.coupled:  # the dynamics' own velocity, not Bullet's after its step
            return SwimmerState(self.t_s, np.array(pos), np.array(orn), rot, rot @ np.array(self.nu[:3]),
                                np.array(self.nu[3:]))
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
