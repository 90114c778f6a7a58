"""Geometry: one builder per shape (plates, cylinders, hoppers, the fluted wheel), mesh loading and checks, clumps.

Everything here is host-side NumPy + trimesh, lengths in metres; trimesh is imported only by the functions that
build or load meshes, so importing this package stays light.
"""

from .fluted_wheel import FlutedWheelParams, flute_area, fluted_wheel, measure_fluted_wheel, wheel_profile
from .mesh_io import UNIT_SCALE, check_mesh, load_mesh, warp_mesh_arrays
from .metering import Axis, MeteringDeviceParams, Outlet, Part, mesh_parts, metering_device_geometry
from .primitives import box_container, chute, drum, funnel, hopper, plate, tube

__all__ = [
    "Axis",
    "FlutedWheelParams",
    "MeteringDeviceParams",
    "Outlet",
    "Part",
    "UNIT_SCALE",
    "box_container",
    "check_mesh",
    "chute", "drum",
    "flute_area",
    "fluted_wheel",
    "funnel",
    "hopper",
    "load_mesh",
    "measure_fluted_wheel",
    "mesh_parts",
    "metering_device_geometry",
    "plate",
    "tube",
    "warp_mesh_arrays",
    "wheel_profile",
]
