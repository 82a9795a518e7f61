"""The coupled swimmer's equations and its water, written once for arrays of N swimmers (numpy broadcasting).

One source of the equations: SwimmerSim (sim/swimmer.py) steps these functions with N = 1 and only hands
the resulting pose to PyBullet (resetBasePositionAndOrientation) for the camera to render; the batched
twin (research/engine/twin.py) steps the same functions with N environments. The equations are those of
swimmer.py's module docstring (Fossen's body-frame form with Lamb's added mass, the Munk moment, drag at
the centre of pressure, slender-wing lift, the flippers' priority allocation with per-flipper limits and
a total budget, the autopilot on a noisy IMU); every array's first axis is the environment.

Integration, per physics step of dt (our own, independent of Bullet's integrator):

- velocity first (semi-implicit Euler): nu_{k+1} = nu_k + dt M^{-1} f(nu_k, eta_k), M diagonal;
- position with the new velocity in the world frame through the old attitude: p_{k+1} = p_k + dt R(q_k) v_{k+1};
- attitude with the exact exponential map of the new body rate over the step (constant over dt):
  q_{k+1} = normalise(q_k (x) dq), dq = (sin(|w| dt / 2) w / |w|, cos(|w| dt / 2)) (xyzw, Hamilton product,
  body-frame rate: right multiplication). sin(|w| dt / 2) / |w| is written 0.5 dt sinc(|w| dt / (2 pi)),
  so a zero rate needs no branch. This is what Bullet did with the velocity we set (its integrateTransform
  applies the same map from the left with the world-frame rate R w, which is the same rotation).

The actuation delay is a ring buffer of whole physics steps followed by a first-order lag (ActuationDelay
of the first releases, same arithmetic). The IMU noise comes from one numpy Generator per environment
(seed + 7), 4 standard normals per physics step in the order gyro x, y, z, roll: the twin draws a control
period's worth at once per environment, which gives the same numbers as SwimmerSim's 4 per step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.hydro import ellipsoid_added_mass, slender_lift
from sim.params import N_FLIPPERS, SwimmerParams, WaterParams

N_LEVELS = 4
"""Priority levels of the flippers' allocation (sim/swimmer.py SATURATION_PRIORITY)."""
LEVEL_ROWS = ((2,), (3, 4), (1,), (0,))
"""Rows of the wrench [F_x, F_z, M_x, M_y, M_z] per priority level, in order: roll; pitch and yaw; heave; forward."""
BISECTION_STEPS = 20
"""Bisection steps of the share that fits the total budget."""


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


def mass_diagonal(p: SwimmerParams) -> tuple[float, ...]:
    """Diagonal of M = M_RB + M_A: m + X_u', m + Y_v', m + Z_w', I_x + K_p', I_y + M_q', I_z + N_r'."""
    am = ellipsoid_added_mass(*p.hull_semi_axes_m, p.rho_kg_m3)
    return tuple(p.mass_kg + a for a in am.linear) + tuple(i + a for i, a in zip(p.inertia_kg_m2, am.angular))


def delay_steps(p: SwimmerParams, dt_s: float) -> int:
    return int(round(p.transport_delay_s / dt_s))


@dataclass
class CoupledModel:
    """The coupled model's constants for N swimmers, one row per environment (from_params)."""
    dt_s: float
    delay_steps: int
    lag_alpha: np.ndarray      # (N,) first-order lag's step factor
    mass: np.ndarray           # (N,) m
    mass_diag: np.ndarray      # (N, 6)
    added_lin: np.ndarray      # (N, 3) X_u', Y_v', Z_w'
    drag_k: np.ndarray         # (N, 3) -1/2 rho C_d A
    buoyancy_n: np.ndarray     # (N,) m g B
    net_n: np.ndarray          # (N,) m g B - m g
    rho_v: np.ndarray          # (N,) displaced mass m B
    h: np.ndarray              # (N,) centre of pressure above the CG
    half_length: np.ndarray    # (N,) L / 2
    damping: np.ndarray        # (N, 3) angular damping (scaled)
    lift_k: np.ndarray         # (N, 3) K_z, K_y, K_f (scaled)
    fin_sums: np.ndarray       # (N, 6) n, sum y, sum x, sum y^2, sum x y, sum x^2
    gyro_noise: np.ndarray     # (N,)
    roll_noise: np.ndarray     # (N,)
    k_speed: np.ndarray        # (N,) autopilot's drag feed-forward, forward
    k_heave: np.ndarray        # (N,)
    ff: np.ndarray             # (N, 3) nominal damping feed-forward
    kp: np.ndarray             # (N, 3) rate-loop gains
    k_roll: np.ndarray         # (N,) roll hold gain
    unit: np.ndarray           # (N, 5, 12) flipper thrusts per unit of each wrench component
    alloc: np.ndarray          # (N, 5, 12) allocation matrix
    k_force: np.ndarray        # (N,) 1/2 rho S C
    flap2: np.ndarray          # (N,) U_f^2
    budget_n: np.ndarray       # (N,) total thrust budget
    working: np.ndarray        # (N, 6) 1.0 for a working flipper, 0.0 for a failed one
    cmd_low: np.ndarray        # (N, 5) command saturation
    cmd_high: np.ndarray       # (N, 5)

    @property
    def n(self) -> int:
        return len(self.mass)

    @classmethod
    def from_params(cls, params: list[SwimmerParams], dt_s: float) -> CoupledModel:
        rows = [_model_row(p, dt_s) for p in params]
        steps = {r.pop("delay_steps") for r in rows}
        if len(steps) != 1:
            raise ValueError(f"one transport delay for all environments, got {sorted(steps)} steps")
        return cls(dt_s=dt_s, delay_steps=steps.pop(), **{k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]})


def _model_row(p: SwimmerParams, dt_s: float) -> dict:
    am = ellipsoid_added_mass(*p.hull_semi_axes_m, p.rho_kg_m3)
    diag = mass_diagonal(p)
    lift = slender_lift(p.length_m, p.width_m, p.height_m, p.flipper_area_m2 / p.flipper_span_m, p.flipper_span_m,
                        p.rho_kg_m3)
    s = p.lift_scale
    mounts = flipper_mounts(p)
    xs, ys = mounts[:, 0], mounts[:, 1]
    k = p.drag_coefs()
    ff = [float(d) for d in p.angular_damping_nms]
    kp = [max(0.0, i / p.autopilot_tau_s - d) if p.autopilot_tau_s > 0 else 0.0 for i, d in zip(diag[3:], ff)]
    alloc = allocation_matrix(mounts)
    b = p.mass_kg * p.gravity_m_s2 * p.buoyancy_coef
    low = [-p.speed_max_m_s, -p.rate_max_rad_s, -p.rate_max_rad_s, -p.rate_max_rad_s, -p.heave_max_m_s]
    return dict(
        delay_steps=delay_steps(p, dt_s),
        lag_alpha=1.0 if p.lag_tau_s <= 0 else 1.0 - math.exp(-dt_s / p.lag_tau_s),
        mass=p.mass_kg, mass_diag=diag, added_lin=am.linear, drag_k=[-v for v in k], buoyancy_n=b,
        net_n=b - p.mass_kg * p.gravity_m_s2, rho_v=p.mass_kg * p.buoyancy_coef, h=p.buoyancy_offset_m,
        half_length=0.5 * p.length_m, damping=[d * p.angular_damping_scale for d in p.angular_damping_nms],
        lift_k=[s * lift.hull_heave_kg_m, s * lift.hull_sway_kg_m, s * lift.flipper_kg_m],
        fin_sums=[len(xs), ys.sum(), xs.sum(), (ys * ys).sum(), (xs * ys).sum(), (xs * xs).sum()],
        gyro_noise=p.gyro_noise_rad_s, roll_noise=p.roll_noise_rad, k_speed=k[0], k_heave=k[2], ff=ff, kp=kp,
        k_roll=p.autopilot_roll_gain_1_s, unit=np.linalg.pinv(alloc).T, alloc=alloc,
        k_force=0.5 * p.rho_kg_m3 * p.flipper_area_m2 * p.flipper_force_coef, flap2=p.flipper_flap_speed_m_s ** 2,
        budget_n=k[0] * p.speed_top_m_s ** 2, working=[0.0 if f else 1.0 for f in p.flipper_faulty],
        cmd_low=low, cmd_high=[-v for v in low])


@dataclass
class CoupledState:
    """The state of N coupled swimmers (world z up, body x forward, y left, z up)."""
    position: np.ndarray       # (N, 3) world [m]
    quat: np.ndarray           # (N, 4) orientation, xyzw
    nu: np.ndarray             # (N, 6) body velocity (u, v, w, p, q, r) [m/s, rad/s]
    command: np.ndarray        # (N, 5) the command the gait follows (speed, roll, pitch, yaw, heave)
    fifo: np.ndarray           # (N, D, 5) transport delay: commands of the last D physics steps
    fifo_pos: np.ndarray       # (N,) int: slot of the oldest command in fifo
    lag: np.ndarray            # (N, 5) the first-order lag's output: the command that acts
    steps: np.ndarray          # (N,) int physics steps since reset
    shares: np.ndarray         # (N, 4) share of each priority level served in the last step

    @classmethod
    def at_rest(cls, position_m: np.ndarray, yaw_rad: np.ndarray, delay: int) -> CoupledState:
        position_m = np.array(position_m, dtype=float).reshape(-1, 3)
        n = len(position_m)
        yaw = np.broadcast_to(np.asarray(yaw_rad, dtype=float), (n,))
        quat = np.zeros((n, 4))
        quat[:, 2], quat[:, 3] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
        return cls(position_m, quat, np.zeros((n, 6)), np.zeros((n, 5)), np.zeros((n, delay, 5)),
                   np.zeros(n, dtype=int), np.zeros((n, 5)), np.zeros(n, dtype=int), np.ones((n, N_LEVELS)))

    def reset_rows(self, rows: np.ndarray, other: CoupledState) -> None:
        """Copies the state of other (len(rows) swimmers) into rows."""
        for name in ("position", "quat", "nu", "command", "fifo", "fifo_pos", "lag", "steps", "shares"):
            getattr(self, name)[rows] = getattr(other, name)


def rotation_rows(quat: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rotation matrix world-from-body of unit quaternions (N, 4) xyzw, row-major r0..r8, each (N,)."""
    x, y, z, w = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


def rotation_matrices(quat: np.ndarray) -> np.ndarray:
    """(N, 3, 3) world-from-body rotations of (N, 4) xyzw quaternions."""
    return np.stack(rotation_rows(quat), axis=1).reshape(-1, 3, 3)


def clamp_commands(model: CoupledModel, cmd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commands (N, 5) clipped to the saturation; and which rows were clamped (N,) bool. Callers reject
    non-finite commands before (SwimmerSim.set_command)."""
    clipped = np.minimum(np.maximum(cmd, model.cmd_low), model.cmd_high)
    return clipped, np.any(clipped != cmd, axis=1)


def actuation_step(model: CoupledModel, s: CoupledState) -> np.ndarray:
    """One physics step of the transport delay and the lag; returns the acting command (N, 5)."""
    if model.delay_steps:
        rows = np.arange(len(s.fifo_pos))
        delayed = s.fifo[rows, s.fifo_pos].copy()
        s.fifo[rows, s.fifo_pos] = s.command
        s.fifo_pos = (s.fifo_pos + 1) % model.delay_steps
    else:
        delayed = s.command
    s.lag = s.lag + model.lag_alpha[:, None] * (delayed - s.lag)
    return s.lag


def autopilot_wrench(model: CoupledModel, cmd: np.ndarray, gyro: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """[F_x, F_z, M_x, M_y, M_z] (N, 5) for commands (N, 5), measured body rates (N, 3) and roll (N,)."""
    speed, heave = cmd[:, 0], cmd[:, 4]
    setpoint = np.stack([cmd[:, 1] - model.k_roll * roll, cmd[:, 2], -cmd[:, 3]], axis=1)
    m = model.ff * setpoint + model.kp * (setpoint - gyro)
    return np.concatenate([np.stack([model.k_speed * speed * np.abs(speed), model.k_heave * heave * np.abs(heave)],
                                    axis=1), m], axis=1)


def _largest_share(ax, az, bx, bz, limit):
    """Largest s in [0, 1] with |a + s b| <= limit for 2-vectors a, b (|a| <= limit holds), elementwise."""
    bb = bx * bx + bz * bz
    ab = ax * bx + az * bz
    aa = ax * ax + az * az
    disc = ab * ab - bb * (aa - limit * limit)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-ab + np.sqrt(np.maximum(0.0, disc))) / bb
    return np.where(bb == 0.0, 1.0, np.minimum(1.0, np.maximum(0.0, s)))


def _total(acc: np.ndarray, part: np.ndarray, share: np.ndarray) -> np.ndarray:
    """sum over flippers |acc_i + share part_i| (acc, part (M, 12), share (M,))."""
    t = acc + share[:, None] * part
    return np.hypot(t[:, 0::2], t[:, 1::2]).sum(axis=1)


def allocate(model: CoupledModel, wrench: np.ndarray, forward_flow: np.ndarray, shares: np.ndarray) -> np.ndarray:
    """Flipper thrusts (N, 12) [T_x, T_z per flipper] for desired wrenches (N, 5) (FlipperAllocator): each
    priority level allocated least-norm, scaled by the largest share that keeps every flipper within its
    flow-dependent limit and the total within the budget; failed flippers give nothing. Writes shares (N, 4)."""
    limit = model.k_force * (model.flap2 + forward_flow * forward_flow)
    parts = np.stack([sum(model.unit[:, k] * wrench[:, k, None] for k in rows) for rows in LEVEL_ROWS], axis=1)
    acc = parts.sum(axis=1)
    norms = np.hypot(acc[:, 0::2], acc[:, 1::2])
    over = (norms.max(axis=1) > limit) | (norms.sum(axis=1) > model.budget_n)
    shares[:] = 1.0
    if np.any(over):
        idx = np.flatnonzero(over)
        lim, budget, sub = limit[idx], model.budget_n[idx], parts[idx]
        acc_o = np.zeros((len(idx), 2 * N_FLIPPERS))
        for level in range(N_LEVELS):
            part = sub[:, level]
            share = _largest_share(acc_o[:, 0::2], acc_o[:, 1::2], part[:, 0::2], part[:, 1::2], lim[:, None])
            share = np.minimum(1.0, share.min(axis=1))
            need = _total(acc_o, part, share) > budget
            if np.any(need):  # convex in the share: bisect the budget
                lo, hi = np.zeros_like(share), share.copy()
                for _ in range(BISECTION_STEPS):
                    mid = 0.5 * (lo + hi)
                    ok = _total(acc_o, part, mid) <= budget
                    lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
                share = np.where(need, lo, share)
            shares[idx, level] = share
            acc_o = acc_o + share[:, None] * part
        acc[idx] = acc_o
    return acc * np.repeat(model.working, 2, axis=1)


def body_wrench(model: CoupledModel, thrusts: np.ndarray) -> np.ndarray:
    """[F_x, F_z, M_x, M_y, M_z] (N, 5) about the CG of flipper thrusts (N, 12)."""
    return (model.alloc * thrusts[:, None, :]).sum(axis=2)


def integrate_pose(s: CoupledState, rot: tuple[np.ndarray, ...], dt_s: float) -> None:
    """Position with the new velocity through the old attitude rot, attitude by the exponential map of the
    new body rate (module docstring)."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rot
    u, v, w = s.nu[:, 0], s.nu[:, 1], s.nu[:, 2]
    s.position = s.position + dt_s * np.stack([r0 * u + r1 * v + r2 * w, r3 * u + r4 * v + r5 * w,
                                               r6 * u + r7 * v + r8 * w], axis=1)
    omega = s.nu[:, 3:]
    rate = np.sqrt((omega * omega).sum(axis=1))
    half = 0.5 * dt_s * rate
    dv = omega * (0.5 * dt_s * np.sinc(half / np.pi))[:, None]  # sin(|w| dt / 2) w / |w|
    dw = np.cos(half)
    q = s.quat
    qv, qw = q[:, :3], q[:, 3]
    new = np.empty_like(q)
    new[:, :3] = qw[:, None] * dv + dw[:, None] * qv + np.cross(qv, dv)
    new[:, 3] = qw * dw - (qv * dv).sum(axis=1)
    s.quat = new / np.sqrt((new * new).sum(axis=1))[:, None]


def coupled_step(model: CoupledModel, s: CoupledState, water_vel: np.ndarray, water_acc: np.ndarray,
                 noise: np.ndarray, extra_force: np.ndarray | None = None) -> None:
    """One physics step of dt for N swimmers: Fossen's equations (sim/swimmer.py docstring) solved for
    nu_dot, then integrate_pose. water_vel, water_acc (N, 3): the water at each swimmer, world frame;
    noise (N, 4) standard normals for the IMU; extra_force (N, 3) a constant body-frame force [N]."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rot = rotation_rows(s.quat)
    nu = s.nu
    u, v, w, pr, qr, rr = nu[:, 0], nu[:, 1], nu[:, 2], nu[:, 3], nu[:, 4], nu[:, 5]
    # the water in the body frame (R^T x); its body-frame rate of change adds -omega x nu_c
    wx, wy, wz = water_vel[:, 0], water_vel[:, 1], water_vel[:, 2]
    awx, awy, awz = water_acc[:, 0], water_acc[:, 1], water_acc[:, 2]
    cu, cv, cw = r0 * wx + r3 * wy + r6 * wz, r1 * wx + r4 * wy + r7 * wz, r2 * wx + r5 * wy + r8 * wz
    au, av, aw = r0 * awx + r3 * awy + r6 * awz, r1 * awx + r4 * awy + r7 * awz, r2 * awx + r5 * awy + r8 * awz
    ur, vr, wr = u - cu, v - cv, w - cw
    # the IMU: gyro and roll angle with white noise; roll = atan2(R_zy, R_zz)
    gyro = nu[:, 3:] + model.gyro_noise[:, None] * noise[:, :3]
    roll = np.arctan2(r7, r8) + model.roll_noise * noise[:, 3]
    wrench = autopilot_wrench(model, actuation_step(model, s), gyro, roll)
    tfx, tfz, tmx, tmy, tmz = body_wrench(model, allocate(model, wrench, ur, s.shares)).T
    a1, a2, a3 = model.added_lin.T
    m = model.mass
    m_u, m_v, m_w, i_p, i_q, i_r = model.mass_diag.T
    h = model.h
    # drag at the centre of pressure (0, 0, h): force and moment (0, 0, h) x F = (-h F_y, h F_x, 0)
    kx, ky, kz = model.drag_k.T
    fdx, fdy, fdz = kx * ur * np.abs(ur), ky * vr * np.abs(vr), kz * wr * np.abs(wr)
    # gravity at the CG, buoyancy at the centroid; world up in the body frame is R^T e_z = (r6, r7, r8)
    b, net = model.buoyancy_n, model.net_n
    # Coriolis-centripetal: rigid body on nu, added mass on nu_r
    px_, py_, pz_ = m * u + a1 * ur, m * v + a2 * vr, m * w + a3 * wr
    qx_, qy_, qz_ = a1 * ur, a2 * vr, a3 * wr
    lx, ly, lz = i_p * pr, i_q * qr, i_r * rr
    # flow acceleration: Froude-Krylov rho V a plus M_A nu_c_dot, nu_c_dot = a_b - omega x nu_c
    rho_v = model.rho_v
    dcu, dcv, dcw = au - (qr * cw - rr * cv), av - (rr * cu - pr * cw), aw - (pr * cv - qr * cu)
    fx = tfx + fdx + net * r6 - (qr * pz_ - rr * py_) + rho_v * au + a1 * dcu
    fy = fdy + net * r7 - (rr * px_ - pr * pz_) + rho_v * av + a2 * dcv
    fz = tfz + fdz + net * r8 - (pr * py_ - qr * px_) + rho_v * aw + a3 * dcw
    if extra_force is not None:
        fx, fy, fz = fx + extra_force[:, 0], fy + extra_force[:, 1], fz + extra_force[:, 2]
    dpx, dpy, dpz = model.damping.T
    mx = tmx - h * fdy - h * b * r7 - dpx * pr - (qr * lz - rr * ly) - (vr * qz_ - wr * qy_)
    my = tmy + h * fdx + h * b * r6 - dpy * qr - (rr * lx - pr * lz) - (wr * qx_ - ur * qz_)
    mz = tmz - dpz * rr - (pr * ly - qr * lx) - (ur * qy_ - vr * qx_)
    # lift (sim/hydro.py slender_lift), linear in the forward flow |u_r| and the local cross-flow
    k_lz, k_ly, k_lf = model.lift_k.T
    ua = np.abs(ur)
    # the hull's: at the downstream edge x_T of the hull's centre plane, height h; there the cross-flow
    # is v_r + r x_T - p h and w_r - q x_T ((omega x r) at (x_T, 0, h))
    x_t = np.where(ur >= 0.0, -model.half_length, model.half_length)
    flz = -k_lz * ua * (wr - qr * x_t)
    fly = -k_ly * ua * (vr + rr * x_t - pr * h)
    # the flippers': at each hip (x_i, y_i), heave cross-flow w_r + p y_i - q x_i; summed over the six
    n_f, sy, sx, syy, sxy, sxx = model.fin_sums.T
    kf = k_lf * ua
    ffz = -kf * (n_f * wr + sy * pr - sx * qr)
    fy = fy + fly
    fz = fz + flz + ffz
    mx = mx - h * fly - kf * (sy * wr + syy * pr - sxy * qr)
    my = my - x_t * flz + kf * (sx * wr + sxy * pr - sxx * qr)
    mz = mz + x_t * fly
    dt = model.dt_s
    s.nu = np.stack([u + dt * fx / m_u, v + dt * fy / m_v, w + dt * fz / m_w,
                     pr + dt * mx / i_p, qr + dt * my / i_q, rr + dt * mz / i_r], axis=1)
    integrate_pose(s, rot, dt)
    s.steps = s.steps + 1


# -- water ------------------------------------------------------------------------------------------------
@dataclass
class WaterState:
    """The water of N environments: on or off, the mean current and the slow variation's phases."""
    on: np.ndarray             # (N,) bool
    current_mean: np.ndarray   # (N, 3) world [m/s]
    current_phase: np.ndarray  # (N, 3) [rad]
    variation: np.ndarray      # (N,) amplitude of the slow variation [m/s]
    omega_c: np.ndarray        # (N,) its angular frequency [rad/s]
    wave_amp: np.ndarray       # (N,) orbital speed at the surface a omega [m/s]
    omega: np.ndarray          # (N,) wave angular frequency [rad/s]
    k: np.ndarray              # (N,) wave number omega^2 / g [1/m]
    surface_z: np.ndarray      # (N,) [m]


def water_draws(seed: int, water: WaterParams, water_on: bool, draw_current: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The phases of the slow current variation and the mean current of a reset with this seed (the
    random scenario's uniform draw within +-current_max_m_s, unless draw_current is False): what
    SwimmerSim.reset draws, from numpy's default_rng(seed), in this order."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    drawn = rng.uniform(-1.0, 1.0, size=3) * np.asarray(water.current_max_m_s, dtype=float)
    if not draw_current:
        drawn = np.zeros(3)
    mean = (np.asarray(water.current_m_s, dtype=float) + drawn) if water_on else np.zeros(3)
    return phase, mean


def water_state(waters: list[WaterParams], on, means, phases, gravity_m_s2) -> WaterState:
    """WaterState of N environments from their parameters, on flags, mean currents and phases."""
    def col(f):
        return np.array([f(w) for w in waters], dtype=float)
    omega = col(lambda w: 2 * math.pi / w.wave_period_s if w.wave_period_s > 0 else 0.0)
    g = np.broadcast_to(np.asarray(gravity_m_s2, dtype=float), omega.shape)
    return WaterState(on=np.array(on, dtype=bool).reshape(-1), current_mean=np.array(means, dtype=float).reshape(-1, 3),
                      current_phase=np.array(phases, dtype=float).reshape(-1, 3),
                      variation=col(lambda w: w.current_variation_m_s),
                      omega_c=col(lambda w: 2 * math.pi / w.current_period_s if w.current_period_s > 0 else 0.0),
                      wave_amp=col(lambda w: w.wave_amplitude_m) * omega, omega=omega, k=omega * omega / g,
                      surface_z=col(lambda w: w.surface_z_m))


def water_flow(ws: WaterState, position: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Water velocity (N, 3) [m/s] and its local acceleration (N, 3) [m/s^2] at world points (N, 3), world
    frame: the mean current plus a slow sinusoid per axis, plus linear deep-water waves travelling along
    world x, whose orbital velocity a omega exp(-k d) falls with the depth d below the surface
    (k = omega^2 / g, the deep-water dispersion relation; Airy theory). Zero where the water is off."""
    t = np.asarray(t_s, dtype=float).reshape(-1)
    phase = ws.omega_c[:, None] * t[:, None] + ws.current_phase
    vel = ws.current_mean + ws.variation[:, None] * np.sin(phase)
    acc = (ws.variation * ws.omega_c)[:, None] * np.cos(phase)
    depth = np.maximum(0.0, ws.surface_z - position[:, 2])
    amp = ws.wave_amp * np.exp(-ws.k * depth)
    theta = ws.k * position[:, 0] - ws.omega * t
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    vel[:, 0] += amp * cos_t
    vel[:, 2] += amp * sin_t
    acc[:, 0] += amp * ws.omega * sin_t
    acc[:, 2] -= amp * ws.omega * cos_t
    on = ws.on[:, None]
    return np.where(on, vel, 0.0), np.where(on, acc, 0.0)


def world_velocity(s: CoupledState) -> np.ndarray:
    """Linear velocity in the world frame (N, 3), R(q) v_body [m/s]."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rotation_rows(s.quat)
    u, v, w = s.nu[:, 0], s.nu[:, 1], s.nu[:, 2]
    return np.stack([r0 * u + r1 * v + r2 * w, r3 * u + r4 * v + r5 * w, r6 * u + r7 * v + r8 * w], axis=1)
