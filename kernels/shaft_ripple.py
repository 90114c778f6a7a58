"""Shaft-speed ripple of a kinematic rotating body (an effect of the gap-diagnosis library).

The drive's angular speed is ω(t) = ω₀ (1 + ε cos 2π f t) instead of ω₀ (a DC motor's commutation or a chain
drive's polygon effect); integrated, the body turns by the extra angle δ(t) = ε ω₀ sin(2π f t) / (2π f) on
top of its prescribed rotation about the same axis. Applied after the body poses are computed each step.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def apply_shaft_ripple(
    # Model:
    dt: wp.float64,
    body_axis_direction: wp.array(dtype=wp.vec3),
    body_angular_speed: wp.array(dtype=float),
    body_ripple_amplitude: wp.array(dtype=float),
    body_ripple_frequency: wp.array(dtype=float),
    # State in:
    step_counter_in: wp.array(dtype=wp.int32),
    body_center_in: wp.array(dtype=wp.vec3),
    # State in/out:
    body_transform_out: wp.array(dtype=wp.transform),
    body_angular_velocity_out: wp.array(dtype=wp.vec3),
):
    """Rotate body b's pose by δ(t) about its axis through its centre and add ε ω₀ cos(2π f t) to its
    angular velocity (shapes [body_count]; amplitude ε [-], frequency f [Hz]; ε = 0 leaves the body as is)."""
    b = wp.tid()
    eps = body_ripple_amplitude[b]
    f = body_ripple_frequency[b]
    if eps == 0.0 or f <= 0.0:
        return
    t = wp.float64(step_counter_in[0]) * dt
    arg = wp.float64(6.283185307179586) * wp.float64(f) * t
    arg = arg - wp.float64(6.283185307179586) * wp.floor(arg / wp.float64(6.283185307179586))
    omega0 = body_angular_speed[b]
    axis = body_axis_direction[b]
    delta = eps * omega0 * float(wp.sin(arg)) / (2.0 * wp.pi * f)
    turn = wp.quat_from_axis_angle(axis, delta)
    old = body_transform_out[b]
    rotation = turn * wp.transform_get_rotation(old)
    c = body_center_in[b]
    # the pose maps a body point X to R (X − c0) + c; with c = R c0 + p, turning about c keeps c fixed
    p = wp.transform_get_translation(old)
    c0 = wp.quat_rotate_inv(wp.transform_get_rotation(old), c - p)
    body_transform_out[b] = wp.transform(c - wp.quat_rotate(rotation, c0), rotation)
    body_angular_velocity_out[b] = body_angular_velocity_out[b] + axis * (eps * omega0 * float(wp.cos(arg)))


def launch_apply_shaft_ripple(solver, key: str, *, dt: float, body_axis_direction: wp.array,
                              body_angular_speed: wp.array, body_ripple_amplitude: wp.array,
                              body_ripple_frequency: wp.array, step_counter_in: wp.array, body_center_in: wp.array,
                              body_transform_out: wp.array, body_angular_velocity_out: wp.array) -> None:
    """:func:`apply_shaft_ripple`, one thread per body of ``body_angular_speed``, as the step's stage ``key``
    (``solver.launch``: recorded, graph capturable); ``dt`` [s]."""
    solver.launch(key, apply_shaft_ripple, body_angular_speed.shape[0],
                  inputs=[wp.float64(dt), body_axis_direction, body_angular_speed, body_ripple_amplitude,
                          body_ripple_frequency, step_counter_in, body_center_in, body_transform_out,
                          body_angular_velocity_out])
