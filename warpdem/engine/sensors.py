"""Sensors: grid bin groups, flow gates (plane, cylinder sector, box) and particle probes (host classes around
kernels/sensors.py).

Each sensor owns its Warp arrays and has ``sample(t, ...)`` taking the particle state arrays (Warp arrays on
the sensor's device, or NumPy arrays, which are copied there): particle_position [n] vec3 (m), particle_mass or
particle_inv_mass [n] float (kg or 1/kg), particle_world [n] int32, particle_active [n] int32. Results are
NumPy arrays, one row per sample. CVFU of the bin masses: :func:`warpdem.scenes.measure.cvfu`.
"""

from __future__ import annotations

import numpy as np

from warpdem.engine.checkpoint_state import HostArray, ListOf, Maybe, Rows, WarpArray, warp_arrays
from warpdem.errors import ParameterError, check_range


class _Sensor:
    """Device handling shared by the sensors."""

    def __init__(self, world_count: int, device):
        import warp as wp

        self.world_count = int(check_range("sensor.world_count", world_count, 1))
        self.device = wp.get_device(device)
        self.times: list[float] = []

    def _array(self, name, value, dtype, count=None):
        import warp as wp

        if isinstance(value, wp.array):
            arr = value if str(value.device) == str(self.device) else value.to(self.device)
        else:
            a = np.asarray(value)
            if dtype is wp.vec3:
                a = a.reshape(-1, 3)
            arr = wp.array(a.astype(np.int32 if dtype is wp.int32 else np.float32), dtype=dtype, device=self.device)
        if count is not None and arr.shape[0] != count:
            raise ParameterError(name, f"length {arr.shape[0]}", f"length {count} (one entry per particle)")
        return arr

    def _start_history(self, width: int) -> None:
        """Per-sample totals of ``width`` values (``self._mass`` float64, ``self._count`` int32), kept on the
        device and read when asked for (:meth:`_history_rows`)."""
        import warp as wp

        self._width = int(width)
        self._history_mass = wp.zeros(64 * self._width, dtype=wp.float64, device=self.device)
        self._history_count = wp.zeros(64 * self._width, dtype=wp.int32, device=self.device)
        self._rows_used = 0

    def _append_row(self) -> None:
        """Copy this sample's totals into the device history (device to device; doubled when full)."""
        import warp as wp

        width = self._width
        if self._rows_used == self._history_mass.shape[0] // width:
            grown_mass = wp.zeros(2 * self._history_mass.shape[0], dtype=wp.float64, device=self.device)
            grown_count = wp.zeros(2 * self._history_count.shape[0], dtype=wp.int32, device=self.device)
            wp.copy(grown_mass, self._history_mass)
            wp.copy(grown_count, self._history_count)
            self._history_mass, self._history_count = grown_mass, grown_count
        wp.copy(self._history_mass, self._mass, dest_offset=self._rows_used * width, count=width)
        wp.copy(self._history_count, self._count, dest_offset=self._rows_used * width, count=width)
        self._rows_used += 1

    def _history_rows(self, history) -> np.ndarray:
        """The samples' rows of a device history [samples, width] (one read)."""
        return history.numpy()[: self._rows_used * self._width].reshape(-1, self._width).copy()

    def _state(self, position, mass, inv_mass, world, active):
        import warp as wp

        if (mass is None) == (inv_mass is None):
            raise ParameterError("particle_mass", "both or neither", "exactly one of particle_mass or particle_inv_mass")
        pos = self._array("particle_position", position, wp.vec3)
        n = pos.shape[0]
        m = self._array("particle_mass" if inv_mass is None else "particle_inv_mass", mass if inv_mass is None else inv_mass, float, n)
        w = self._array("particle_world", world, wp.int32, n)
        a = self._array("particle_active", active, wp.int32, n)
        return pos, m, int(inv_mass is not None), w, a

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves (:mod:`warpdem.engine.checkpoint_state`): the sample times [s] and, for a
        sensor with a device history, that history (it grows) and the last sample's totals."""
        import warp as wp

        spec = {"times": ListOf(float)}
        if hasattr(self, "_history_mass"):
            spec.update(warp_arrays(self, "_mass", "_count"), _rows_used=int,
                        _history_mass=WarpArray(wp.float64, (None,)), _history_count=WarpArray(wp.int32, (None,)))
        return spec


def _frame(sensor: str, name: str, direction, u_axis=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit ``direction`` n and unit axes u, v = n × u normal to it: u is ``u_axis`` (any, if None) projected
    normal to n. Errors name ``sensor.name`` or ``sensor.u_axis``."""
    n = np.asarray(direction, float).reshape(3)
    if not np.linalg.norm(n) > 0:
        raise ParameterError(f"{sensor}.{name}", n.tolist(), "a non-zero direction")
    n = n / np.linalg.norm(n)
    u = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    if u_axis is not None:
        u = np.asarray(u_axis, float).reshape(3)
    u = u - (u @ n) * n
    if not np.linalg.norm(u) > 1e-12:
        raise ParameterError(f"{sensor}.u_axis", np.asarray(u_axis).tolist(), f"a direction not parallel to the {name}")
    u = u / np.linalg.norm(u)
    return n, u, np.cross(n, u)


class BinGrid(_Sensor):
    """Grid bin group: mass [kg] and count of particles (by centre) per cell of an axis-aligned box grid,
    per world, at each sample.

    lo, hi: box corners [m]; shape: cells per axis (nx, ny, nz). History: ``mass`` [samples, world_count,
    nx, ny, nz] kg and ``count`` (same shape), ``times`` [samples] s.
    """

    def __init__(self, lo, hi, shape, world_count: int = 1, device=None):
        import warp as wp

        super().__init__(world_count, device)
        self.lo = np.asarray(lo, float).reshape(3)
        self.hi = np.asarray(hi, float).reshape(3)
        self.shape = tuple(int(s) for s in np.asarray(shape).reshape(3))
        if not np.all(self.hi > self.lo):
            raise ParameterError("bin_grid.hi - bin_grid.lo", (self.hi - self.lo).tolist(), "positive extent on every axis")
        if min(self.shape) < 1:
            raise ParameterError("bin_grid.shape", self.shape, "at least 1 cell per axis")
        self.cell_size = (self.hi - self.lo) / np.array(self.shape)
        size = self.world_count * int(np.prod(self.shape))
        self._mass = wp.zeros(size, dtype=wp.float64, device=self.device)
        self._count = wp.zeros(size, dtype=wp.int32, device=self.device)
        self._start_history(size)

    def sample(self, t, particle_position, particle_mass=None, particle_world=None, particle_active=None,
               particle_inv_mass=None, read: bool = True) -> np.ndarray | None:
        """Bin the current state at time ``t`` [s]; returns the cell masses [world_count, nx, ny, nz] kg (with
        ``read=False`` None: nothing is read from the device, the sample stays in the device history)."""
        from warpdem.kernels.sensors import launch_bin_grid_accumulate

        pos, m, inverse, w, a = self._state(particle_position, particle_mass, particle_inv_mass, particle_world, particle_active)
        self._mass.zero_()
        self._count.zero_()
        launch_bin_grid_accumulate(self.device, grid_lo=self.lo, cell_size=self.cell_size, grid_shape=self.shape,
                                   world_count=self.world_count, mass_is_inverse=inverse, particle_position_in=pos,
                                   particle_mass_in=m, particle_world_in=w, particle_active_in=a,
                                   bin_mass_out=self._mass, bin_count_out=self._count)
        self._append_row()
        self.times.append(float(t))
        if read:
            return self._mass.numpy().reshape(self.world_count, *self.shape).copy()  # numpy() aliases CPU memory
        return None

    @property
    def mass(self) -> np.ndarray:
        return self._history_rows(self._history_mass).reshape(-1, self.world_count, *self.shape)

    @property
    def count(self) -> np.ndarray:
        return self._history_rows(self._history_count).reshape(-1, self.world_count, *self.shape)


class _Gate(_Sensor):
    """A sensor counting what passes between consecutive samples. Keeps its own copy of the previous
    positions and active flags unless the caller passes ``particle_position_prev``/``particle_active_prev``.

    History per sample interval: ``mass_in``/``mass_out`` [intervals, world_count] kg (positive/negative
    crossings, or entering/leaving), ``count_in``/``count_out``, ``times`` (end of each interval) and
    ``interval_start``.
    """

    _kernel_name = ""

    def __init__(self, world_count, device):
        import warp as wp

        super().__init__(world_count, device)
        self._mass = wp.zeros(2 * self.world_count, dtype=wp.float64, device=self.device)
        self._count = wp.zeros(2 * self.world_count, dtype=wp.int32, device=self.device)
        self._prev_position = None
        self._prev_active = None
        self._prev_time = None
        self.interval_start: list[float] = []
        self._start_history(2 * self.world_count)  # per interval [world_count, 2], on the device

    def _geometry(self):
        raise NotImplementedError  # each gate supplies its kernel's geometry struct

    def sample(self, t, particle_position, particle_mass=None, particle_world=None, particle_active=None,
               particle_inv_mass=None, particle_position_prev=None, particle_active_prev=None, read: bool = True):
        """Count what passed since the previous sample (or since ``particle_position_prev``).

        The first call without explicit previous arrays only records the state and returns None; later calls
        return (mass_in [world_count], mass_out [world_count]) kg for the interval ending at ``t`` [s]; with
        ``read=False`` they return None and nothing is read from the device (the totals stay in the device
        history that ``mass_in`` … read at once).
        """
        import warp as wp

        from warpdem.kernels import sensors as k

        pos, m, inverse, w, a = self._state(particle_position, particle_mass, particle_inv_mass, particle_world, particle_active)
        n = pos.shape[0]
        if particle_position_prev is not None:
            prev_p = self._array("particle_position_prev", particle_position_prev, wp.vec3, n)
            prev_a = self._array("particle_active_prev", a if particle_active_prev is None else particle_active_prev, wp.int32, n)
        elif self._prev_position is not None:
            prev_p, prev_a = self._prev_position, self._prev_active
            if prev_p.shape[0] != n:
                raise ParameterError("particle_position", f"length {n}", f"length {prev_p.shape[0]} as at the previous sample")
        else:
            prev_p = None
        result = None
        if prev_p is not None:
            self._mass.zero_()
            self._count.zero_()
            launch = getattr(k, f"launch_{self._kernel_name}")
            launch(self.device, gate=self._geometry(), world_count=self.world_count, mass_is_inverse=inverse,
                   particle_position_prev_in=prev_p, particle_active_prev_in=prev_a, particle_position_in=pos,
                   particle_mass_in=m, particle_world_in=w, particle_active_in=a, gate_mass_out=self._mass,
                   gate_count_out=self._count)
            self._append_row()
            self.times.append(float(t))
            self.interval_start.append(float(t) if self._prev_time is None else self._prev_time)
            if read:
                mass = self._mass.numpy().reshape(self.world_count, 2)
                result = mass[:, 0].copy(), mass[:, 1].copy()
        if self._prev_position is None or self._prev_position.shape[0] != n:
            self._prev_position = wp.clone(pos)
            self._prev_active = wp.clone(a)
        else:  # in place: no allocation per sample
            wp.copy(self._prev_position, pos)
            wp.copy(self._prev_active, a)
        self._prev_time = float(t)
        return result

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves: the sensor's, and the previous sample (positions [m], active flags, time [s];
        none before the first sample) with the intervals' starts [s]."""
        import warp as wp

        return {**super().checkpoint_state(), "_prev_position": Maybe(WarpArray(wp.vec3, (None,))),
                "_prev_active": Maybe(WarpArray(wp.int32, (None,))), "_prev_time": Maybe(float),
                "interval_start": ListOf(float)}

    def _side(self, history, side: int) -> np.ndarray:
        return self._history_rows(history).reshape(-1, self.world_count, 2)[:, :, side]

    @property
    def mass_in(self) -> np.ndarray:
        return self._side(self._history_mass, 0)

    @property
    def mass_out(self) -> np.ndarray:
        return self._side(self._history_mass, 1)

    @property
    def count_in(self) -> np.ndarray:
        return self._side(self._history_count, 0)

    @property
    def count_out(self) -> np.ndarray:
        return self._side(self._history_count, 1)

    def flow_rate(self) -> np.ndarray:
        """Net mass rate (in - out) per interval [kg/s], shape [intervals, world_count]; NaN for intervals of
        zero length."""
        dt = np.array(self.times) - np.array(self.interval_start)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(dt[:, None] > 0, (self.mass_in - self.mass_out) / dt[:, None], np.nan)


class PlaneGate(_Gate):
    """Flow gate on a plane: mass through a rectangle (or the whole plane) per sample interval, per world.

    point [m]: centre; normal: the positive direction (normalised here); half_extents (half_u, half_v) [m]
    along in-plane axes u, v (``u_axis`` projected onto the plane, default any), None for an unbounded plane.
    ``mass_in`` counts positive crossings, ``mass_out`` negative ones.
    """

    _kernel_name = "plane_gate_accumulate"

    def __init__(self, point, normal, half_extents=None, u_axis=None, world_count: int = 1, device=None):
        super().__init__(world_count, device)
        self.point = np.asarray(point, float).reshape(3)
        self.normal, self.u, self.v = _frame("plane_gate", "normal", normal, u_axis)
        if half_extents is None:
            self.half_extents = (np.inf, np.inf)
        else:
            hu, hv = np.asarray(half_extents, float).reshape(2)
            self.half_extents = (check_range("plane_gate.half_extents[0]", hu, 0.0, None, lo_open=True),
                                 check_range("plane_gate.half_extents[1]", hv, 0.0, None, lo_open=True))

    def _geometry(self):
        import warp as wp

        from warpdem.engine.solver import warp_struct
        from warpdem.kernels.sensors import PlaneGateGeometry

        big = 3.0e38  # float32 stand-in for an unbounded rectangle
        return warp_struct(PlaneGateGeometry, point=wp.vec3(*self.point), normal=wp.vec3(*self.normal),
                           u=wp.vec3(*self.u), v=wp.vec3(*self.v), half_u=min(self.half_extents[0], big),
                           half_v=min(self.half_extents[1], big))


class CylinderGate(_Gate):
    """Flow gate on a cylinder sector: mass through the surface at ``radius`` [m] about an axis, per sample
    interval, per world (what leaves or enters a rotating wheel's tip circle over part of its turn, say).

    point [m]: a point on the axis; axis: its direction (normalised here); radius [m] > 0; axial_range (lo, hi)
    [m]: the span along the axis from ``point``; angles (start, end) [deg]: the sector, measured from ``u_axis``
    (projected normal to the axis; default any) towards axis × u, going the positive way from start to end (end
    may exceed start by up to 360 deg; (0, 360) is the whole circle). ``mass_in`` counts outward crossings,
    ``mass_out`` inward ones.
    """

    _kernel_name = "cylinder_gate_accumulate"

    def __init__(self, point, axis, radius, axial_range, angles=(0.0, 360.0), u_axis=None, world_count: int = 1,
                 device=None):
        super().__init__(world_count, device)
        self.point = np.asarray(point, float).reshape(3)
        self.axis, self.u, self.v = _frame("cylinder_gate", "axis", axis, u_axis)
        self.radius = check_range("cylinder_gate.radius", radius, 0.0, None, lo_open=True)
        lo, hi = (float(x) for x in np.asarray(axial_range, float).reshape(2))
        if not hi > lo:
            raise ParameterError("cylinder_gate.axial_range", [lo, hi], "(lo, hi) with hi > lo [m]")
        self.axial_range = (lo, hi)
        start, end = (float(x) for x in np.asarray(angles, float).reshape(2))
        if not 0.0 < end - start <= 360.0:
            raise ParameterError("cylinder_gate.angles", [start, end], "(start, end) deg with 0 < end - start <= 360")
        self.angles = (start, end)

    def _geometry(self):
        import warp as wp

        from warpdem.engine.solver import warp_struct
        from warpdem.kernels.sensors import CylinderGateGeometry

        start, end = self.angles
        return warp_struct(CylinderGateGeometry, point=wp.vec3(*self.point), axis=wp.vec3(*self.axis),
                           u=wp.vec3(*self.u), v=wp.vec3(*self.v), radius=float(self.radius),
                           axial_lo=self.axial_range[0], axial_hi=self.axial_range[1],
                           angle_start=float(np.radians(start)), angle_span=float(np.radians(end - start)))


class BoxGate(_Gate):
    """Flow gate on a box [lo, hi): mass entering (``mass_in``) and leaving (``mass_out``) per sample
    interval, per world."""

    _kernel_name = "box_gate_accumulate"

    def __init__(self, lo, hi, world_count: int = 1, device=None):
        super().__init__(world_count, device)
        self.lo = np.asarray(lo, float).reshape(3)
        self.hi = np.asarray(hi, float).reshape(3)
        if not np.all(self.hi > self.lo):
            raise ParameterError("box_gate.hi - box_gate.lo", (self.hi - self.lo).tolist(), "positive extent on every axis")

    def _geometry(self):
        import warp as wp

        from warpdem.engine.solver import warp_struct
        from warpdem.kernels.sensors import BoxGateGeometry

        return warp_struct(BoxGateGeometry, lo=wp.vec3(*self.lo), hi=wp.vec3(*self.hi))


class ParticleProbe(_Sensor):
    """Trajectory of chosen particles: ``position`` [samples, k, 3] m, ``velocity`` [samples, k, 3] m/s,
    ``active`` [samples, k] at ``times``. particle_ids: slot indices [k] of the probed particles."""

    def __init__(self, particle_ids, device=None):
        import warp as wp

        super().__init__(1, device)
        ids = np.asarray(particle_ids, dtype=np.int64).reshape(-1)
        if ids.size == 0 or np.any(ids < 0):
            raise ParameterError("probe.particle_ids", ids.tolist(), "a non-empty list of particle indices >= 0")
        self.particle_ids = ids
        k = ids.size
        self._ids = wp.array(ids.astype(np.int32), dtype=wp.int32, device=self.device)
        self._pos = wp.zeros(k, dtype=wp.vec3, device=self.device)
        self._vel = wp.zeros(k, dtype=wp.vec3, device=self.device)
        self._act = wp.zeros(k, dtype=wp.int32, device=self.device)
        self._rows: list[tuple] = []

    def sample(self, t, particle_position, particle_velocity, particle_active):
        """Record the probed particles at time ``t`` [s]; returns (position [k, 3], velocity [k, 3])."""
        import warp as wp

        from warpdem.kernels.sensors import launch_probe_gather

        pos = self._array("particle_position", particle_position, wp.vec3)
        n = pos.shape[0]
        if self.particle_ids.max() >= n:
            raise ParameterError("probe.particle_ids", int(self.particle_ids.max()), f"indices < particle count {n}")
        vel = self._array("particle_velocity", particle_velocity, wp.vec3, n)
        act = self._array("particle_active", particle_active, wp.int32, n)
        launch_probe_gather(self.device, probe_particle=self._ids, particle_position_in=pos, particle_velocity_in=vel,
                            particle_active_in=act, probe_position_out=self._pos, probe_velocity_out=self._vel,
                            probe_active_out=self._act)
        row = (self._pos.numpy().copy(), self._vel.numpy().copy(), self._act.numpy().copy())
        self.times.append(float(t))
        self._rows.append(row)
        return row[0], row[1]

    def checkpoint_state(self) -> dict:
        """What a checkpoint saves: the sample times [s] and the samples (position [k, 3] m, velocity [k, 3] m/s,
        active [k])."""
        k = self.particle_ids.size
        vec = HostArray(np.float32, (k, 3))
        return {**super().checkpoint_state(), "_rows": Rows(vec, vec, HostArray(np.int32, (k,)))}

    @property
    def position(self) -> np.ndarray:
        return np.array([r[0] for r in self._rows]).reshape(-1, self.particle_ids.size, 3)

    @property
    def velocity(self) -> np.ndarray:
        return np.array([r[1] for r in self._rows]).reshape(-1, self.particle_ids.size, 3)

    @property
    def active(self) -> np.ndarray:
        return np.array([r[2] for r in self._rows]).reshape(-1, self.particle_ids.size)
