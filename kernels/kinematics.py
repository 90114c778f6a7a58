"""Kinematic rigid bodies: pose and twist of every body from the device step counter (graph capturable).

Body motion law (``warpdem.engine.bodies.Kinematics``), with X a point in the body frame (the mesh as given, t = 0):

    x(t) = R(t) (X − c) + c + d(t)

R(t): rotation by θ(t) about the unit axis a through the point c, with the angular speed ramped linearly from
0 to ω over the start-up time T:  θ = ω t² / (2T) for t < T, θ = ω (t − T/2) after (θ = ω t when T = 0).
d(t): translation = v t  +  ∫₀ᵗ v_table  +  A (sin(2π f t + φ) − sin φ), the oscillation measured from the
initial pose so the mesh is where the user put it at t = 0.
Velocity of a body point at x: v(t) + ω(t) a × (x − c − d(t)).
"""

import warp as wp

from warpdem.kernels.mesh_contacts import MeshBodyReaction, MeshBodyState

wp.set_module_options({"enable_backward": False})

TWO_PI = wp.constant(wp.float64(6.283185307179586))


@wp.func
def rotation_angle(t: wp.float64, angular_speed: float, ramp_time: float):
    """θ(t) [rad] reduced to [0, 2π) in float64 (so long runs keep full float32 precision of the pose) and the
    current angular speed ω(t) [rad/s] of a rotation ramped linearly from rest over ``ramp_time`` [s]."""
    w = wp.float64(angular_speed)
    ramp = wp.float64(ramp_time)
    theta = w * t
    rate = angular_speed
    if t < ramp:
        theta = w * t * t / (wp.float64(2.0) * ramp)
        rate = angular_speed * float(t / ramp)
    elif ramp > wp.float64(0.0):
        theta = w * (t - ramp / wp.float64(2.0))
    theta = theta - TWO_PI * wp.floor(theta / TWO_PI)
    return float(theta), rate


@wp.func
def table_motion(
    t: wp.float64,
    start: int,
    end: int,
    table_time: wp.array(dtype=float),
    table_velocity: wp.array(dtype=wp.vec3),
    table_displacement: wp.array(dtype=wp.vec3),
):
    """Displacement ∫₀ᵗ v [m] and velocity v(t) [m/s] of a piecewise-linear velocity table (knots start..end-1,
    the first at t = 0; the last velocity is held after the last knot). An empty table gives zeros."""
    if end <= start:
        return wp.vec3(0.0), wp.vec3(0.0)
    k = start
    while k + 1 < end and wp.float64(table_time[k + 1]) <= t:
        k += 1
    tau = float(t - wp.float64(table_time[k]))
    v0 = table_velocity[k]
    if k + 1 == end:
        return table_displacement[k] + v0 * tau, v0
    span = table_time[k + 1] - table_time[k]
    slope = (table_velocity[k + 1] - v0) / span
    return table_displacement[k] + v0 * tau + slope * (0.5 * tau * tau), v0 + slope * tau


@wp.struct
class BodyKinematics:
    """The motion law of each kinematic body (:class:`warpdem.engine.bodies.Kinematics`), shape [body_count] unless
    noted; the velocity tables of all bodies concatenated, body b's knots from table_start[b] to table_start[b + 1]."""

    axis_point: wp.array(dtype=wp.vec3)
    """Point c on the rotation axis, body frame at t = 0 [m]."""
    axis_direction: wp.array(dtype=wp.vec3)
    """Unit axis a (zero: no rotation)."""
    angular_speed: wp.array(dtype=float)
    """ω after the start-up ramp [rad/s]."""
    ramp_time: wp.array(dtype=float)
    """T of the linear start-up from rest [s]."""
    velocity: wp.array(dtype=wp.vec3)
    """Constant translation velocity [m/s]."""
    oscillation_amplitude: wp.array(dtype=wp.vec3)
    """A times the unit oscillation direction [m]."""
    oscillation_frequency: wp.array(dtype=float)
    """f [Hz] (0: no oscillation)."""
    oscillation_phase: wp.array(dtype=float)
    """φ [rad]."""
    table_start: wp.array(dtype=wp.int32)
    """First knot of each body's velocity table, shape [body_count + 1]."""
    table_time: wp.array(dtype=float)
    """Knot times [s], shape [knots] (at least one entry)."""
    table_velocity: wp.array(dtype=wp.vec3)
    """Knot velocities [m/s], shape [knots]."""
    table_displacement: wp.array(dtype=wp.vec3)
    """∫₀^{t_k} v dt at each knot [m], shape [knots]."""


@wp.kernel
def update_body_poses(
    # Model:
    dt: wp.float64,
    kinematics: BodyKinematics,
    # State in:
    step_counter_in: wp.array(dtype=wp.int32),
    # State out (the pose and twist; the per-step reaction sums cleared):
    body_state_out: MeshBodyState,
    reaction_out: MeshBodyReaction,
):
    """Pose (body → world transform), world position of the rotation centre c + d(t) [m], velocity of that point
    [m/s] and angular velocity [rad/s] of every body at t = step · dt; also clears the per-step reaction sums."""
    b = wp.tid()
    t = wp.float64(step_counter_in[0]) * dt
    axis = kinematics.axis_direction[b]
    theta, rate = rotation_angle(t, kinematics.angular_speed[b], kinematics.ramp_time[b])
    rotation = wp.quat_identity()
    if wp.length(axis) > 0.0:
        rotation = wp.quat_from_axis_angle(axis, theta)
    disp, vel = table_motion(t, kinematics.table_start[b], kinematics.table_start[b + 1], kinematics.table_time,
                             kinematics.table_velocity, kinematics.table_displacement)
    v_const = kinematics.velocity[b]
    disp = disp + v_const * float(t)
    vel = vel + v_const
    freq = kinematics.oscillation_frequency[b]
    if freq > 0.0:
        phase = wp.float64(kinematics.oscillation_phase[b])
        arg = TWO_PI * wp.float64(freq) * t + phase
        arg = arg - TWO_PI * wp.floor(arg / TWO_PI)
        amp = kinematics.oscillation_amplitude[b]
        disp = disp + amp * (float(wp.sin(arg)) - float(wp.sin(phase)))
        vel = vel + amp * (2.0 * wp.pi * freq * float(wp.cos(arg)))
    c = kinematics.axis_point[b]
    center = c + disp
    body_state_out.transform[b] = wp.transform(center - wp.quat_rotate(rotation, c), rotation)
    body_state_out.center[b] = center
    body_state_out.linear_velocity[b] = vel
    body_state_out.angular_velocity[b] = axis * rate
    reaction_out.force[b] = wp.vec3(0.0)
    reaction_out.torque[b] = wp.vec3(0.0)


def launch_update_body_poses(solver, key: str, *, dt: float, kinematics: BodyKinematics, step_counter_in: wp.array,
                             body_state_out: MeshBodyState, reaction_out: MeshBodyReaction) -> None:
    """:func:`update_body_poses`, one thread per body of ``kinematics``, as the step's stage ``key``
    (``solver.launch``: recorded once, replayed, captured in the step's CUDA graph); ``dt`` [s]."""
    solver.launch(key, update_body_poses, kinematics.angular_speed.shape[0],
                  inputs=[wp.float64(dt), kinematics, step_counter_in, body_state_out, reaction_out])
