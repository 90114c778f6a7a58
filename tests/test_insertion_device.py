"""Factory placement on the device (warpdem.engine.insertion.DeviceFeeder): one set of launches for every world
places what the host factory (FactoryFeeder) places — the same size distribution, the same delivered mass and
rate, never an overlap, every sphere inside its region — and a world of a batch places exactly as it does alone.
Tiny sizes on the CPU (the same kernels run on CUDA)."""

import math

from pathlib import Path

import numpy as np
import pytest
import warp as wp

from warpdem.engine.builder import ModelBuilder
from warpdem.errors import CapacityError, ParameterError
from warpdem.engine.insertion import DeviceFeeder, FactoryFeeder, slot_capacity
from warpdem.engine.materials import Material
from warpdem.engine.particles import BoxRegion, CylinderRegion, Factory, MeshRegion, paper_size_distribution

SIZES = paper_size_distribution()
DENSITY = 1580.0
INTERVAL = 1e-3


def _build(regions, feeder_cls, seeds, rate=0.5, mass=0.02, slots_extra=0):
    b = ModelBuilder(len(regions))
    b.add_material(Material("f", poisson_ratio=0.3, density=DENSITY, youngs_modulus=1e7))
    b.set_pair("f", "f", restitution=0.4, sliding_friction=0.4, rolling_friction=0.1)
    factories, slots = [], []
    capacity = slot_capacity(SIZES, mass, DENSITY) + slots_extra
    for w, (region, seed) in enumerate(zip(regions, seeds)):
        factories.append(Factory(region, SIZES, DENSITY, rate=rate, total_mass=mass, seed=seed, world=w))
        slots.append(b.reserve(capacity, SIZES.diameter_max / 2, "f", world=w))
    b.set_domain((-1, -1, -1), (1, 1, 1))
    model, state = b.finalize("cpu")
    return model, state, feeder_cls(model, factories, slots, INTERVAL), factories


def _feed(model, state, feeder, calls):
    for k in range(calls):
        feeder.feed(model, state, k * INTERVAL)


def _world(model, state, w):
    active = state.particle_active.numpy().astype(bool) & (model.particle_world.numpy() == w)
    return state.particle_q.numpy()[active].astype(float), model.particle_radius.numpy()[active].astype(float)


def _min_gap(q, r):
    d = np.linalg.norm(q[:, None] - q[None], axis=-1) + 1e9 * np.eye(len(q))
    return float((d - r[:, None] - r[None]).min())


def _class_mass_fractions(r):
    d = 2 * r
    m = r**3
    return np.array([m[d >= 5e-3].sum(), m[(d >= 4e-3) & (d < 5e-3)].sum(), m[d < 4e-3].sum()]) / m.sum()


ROOMY = BoxRegion((0.0, 0.0, 0.0), (0.08, 0.08, 0.06))


def test_device_factory_delivers_the_host_factorys_mass_at_its_rate_without_overlap():
    """0.5 kg/s for 20 g into a roomy box: by every call the delivered mass is the rate's target less than one
    particle (as the host factory), the total at the end is the last particle not exceeding 20 g, all inside
    the box, no two spheres overlapping."""
    model, state, dev, facs = _build([ROOMY], DeviceFeeder, [3])
    hmodel, hstate, host, hfacs = _build([ROOMY], FactoryFeeder, [3])
    m_max = DENSITY * math.pi / 6 * SIZES.diameter_max**3
    for k in range(45):
        t = k * INTERVAL
        dev.feed(model, state, t)
        host.feed(hmodel, hstate, t)
        target = min(0.5 * (t + INTERVAL), 0.02)
        for got in (dev.generated_mass[0], host.generated_mass[0]):
            assert target - m_max <= got <= target * (1 + 1e-9)
    assert dev.done and host.done
    assert facs[0].delivered_mass == pytest.approx(hfacs[0].delivered_mass, abs=m_max)
    assert 0.02 - m_max < facs[0].delivered_mass <= 0.02
    q, r = _world(model, state, 0)
    assert len(q) == facs[0].delivered_count
    assert _min_gap(q, r) >= -1e-7  # float32 positions
    assert np.all(q - r[:, None] >= ROOMY.lo - 1e-7) and np.all(q + r[:, None] <= ROOMY.hi + 1e-7)
    # the activation times are the call times, and the mass is what the slots carry
    born = dev.activation_time
    assert np.isfinite(born).sum() == len(q) and np.nanmax(born) <= 44 * INTERVAL
    assert DENSITY * 4 / 3 * math.pi * np.sum(r**3) == pytest.approx(facs[0].delivered_mass, rel=1e-5)


def test_device_factory_draws_the_size_distribution():
    """Class mass fractions of 1 kg delivered (about 16,000 spheres, drawn in advance, placed over the calls):
    15 / 80 / 5 % as the distribution says, within the sampling spread, and as the host factory draws them."""
    big = BoxRegion((0.0, 0.0, 0.0), (0.3, 0.3, 0.3))
    model, state, dev, facs = _build([big], DeviceFeeder, [11], rate=50.0, mass=1.0)
    _feed(model, state, dev, 25)
    assert dev.done
    _, r = _world(model, state, 0)
    frac = _class_mass_fractions(r)
    np.testing.assert_allclose(frac, SIZES.mass_fractions, atol=0.015)
    hmodel, hstate, host, _ = _build([big], FactoryFeeder, [11], rate=50.0, mass=0.2)
    _feed(hmodel, hstate, host, 6)
    np.testing.assert_allclose(_class_mass_fractions(_world(hmodel, hstate, 0)[1]), frac, atol=0.04)
    # the mass-weighted mean diameter of the delivered spheres is the distribution's (4.29 mm)
    assert np.sum(2 * r * r**3) / np.sum(r**3) == pytest.approx(SIZES.mass_weighted_mean_diameter(), rel=0.01)


def test_full_region_defers_and_never_overlaps_like_the_host_factory():
    """A 30 × 30 × 20 mm box holds about 140 spheres: both factories stop there, defer the rest, and place no
    sphere overlapping another."""
    small = BoxRegion((0.0, 0.0, 0.0), (0.03, 0.03, 0.02))
    model, state, dev, facs = _build([small], DeviceFeeder, [5])
    hmodel, hstate, host, hfacs = _build([small], FactoryFeeder, [5])
    _feed(model, state, dev, 60)
    with pytest.warns(Warning):
        _feed(hmodel, hstate, host, 60)
    dev.sync()
    q, r = _world(model, state, 0)
    assert _min_gap(q, r) >= -1e-7
    assert facs[0].deferred_count > 0 and hfacs[0].deferred_count > 0
    # random sequential placement in the same box reaches the same fill, within a tenth
    assert facs[0].delivered_count == pytest.approx(hfacs[0].delivered_count, rel=0.1)
    assert not dev.done


def test_a_world_of_a_batch_places_exactly_as_it_does_alone():
    """Batch == separate worlds: world 1 of a two-world batch (another seed and a cylinder region in world 0)
    gets the positions and sizes it gets as the only world."""
    cyl = CylinderRegion((0.0, 0.0, 0.0), (0.0, 0.3, 1.0), 0.03, 0.04)
    model, state, dev, _ = _build([cyl, ROOMY], DeviceFeeder, [1, 2])
    amodel, astate, alone, _ = _build([ROOMY], DeviceFeeder, [2])
    _feed(model, state, dev, 30)
    _feed(amodel, astate, alone, 30)
    q1, r1 = _world(model, state, 1)
    qa, ra = _world(amodel, astate, 0)
    np.testing.assert_array_equal(q1, qa)
    np.testing.assert_array_equal(r1, ra)
    # the cylinder world: inside its cylinder (axis normalised), no overlap
    q0, r0 = _world(model, state, 0)
    rel = q0 - cyl.base
    h = rel @ cyl.axis
    rho = np.linalg.norm(rel - h[:, None] * cyl.axis, axis=1)
    assert np.all(rho + r0 <= cyl.radius + 1e-6) and np.all((h >= r0 - 1e-6) & (h <= cyl.height - r0 + 1e-6))
    assert _min_gap(q0, r0) >= -1e-7


def test_device_feeder_refuses_what_it_cannot_place():
    trimesh = pytest.importorskip("trimesh")
    b = ModelBuilder(1)
    b.add_material(Material("f", poisson_ratio=0.3, density=DENSITY, youngs_modulus=1e7))
    b.set_pair("f", "f", restitution=0.4, sliding_friction=0.4, rolling_friction=0.1)
    slots = b.reserve(10, SIZES.diameter_max / 2, "f")
    b.set_domain((-1, -1, -1), (1, 1, 1))
    model, _ = b.finalize("cpu")
    mesh = MeshRegion(trimesh.creation.box((0.05, 0.05, 0.05)))
    with pytest.raises(ParameterError, match="region"):
        DeviceFeeder(model, [Factory(mesh, SIZES, DENSITY, total_mass=1e-3)], [slots], INTERVAL)
    with pytest.raises(ParameterError, match="total_mass"):
        DeviceFeeder(model, [Factory(ROOMY, SIZES, DENSITY, rate=1.0)], [slots], INTERVAL)
    with pytest.raises(CapacityError, match="reserve more"):
        DeviceFeeder(model, [Factory(ROOMY, SIZES, DENSITY, rate=1.0, total_mass=0.01)], [slots], INTERVAL)


@pytest.mark.skipif(90 not in wp.get_cuda_supported_archs(), reason="this Warp has no NVRTC for sm_90")
def test_placement_and_sensor_kernels_generate_cuda_code(tmp_path):
    """The same kernels run on CUDA: the placement and activation module and the device-sensor module compile to
    sm_90 PTX (NVRTC, no GPU needed)."""
    from warpdem.kernels import insertion, sensors

    for module in (insertion, sensors):
        paths = wp.compile_aot_module(module, arch=90, use_ptx=True, module_dir=tmp_path)
        assert paths and all(Path(p).stat().st_size > 0 for p in paths)
