"""The history slots every contact kernel shares.

Each particle owns ``count`` slots of a slot array; slot s of particle i is at i·particle_stride + s·slot_stride
(particle- or slot-major, see :attr:`warpdem.engine.types.Model.contact_slot_major`). A slot holds a key (the partner
particle, plane or body; −1 = free) and the contact's history. A slot keeps its place while its contact lasts;
a new contact takes a free slot (its history zeroed); a slot not touched in a step is freed and zeroed (history
zeroed explicitly on separation, as DEM-Engine does). More contacts than slots count as an overflow, which the
host turns into an error: a contact is never dropped silently.
"""

import warp as wp

from warpdem.kernels.contact_law import ContactHistory

wp.set_module_options({"enable_backward": False})

SLOT_LIMIT = 32
"""Most slots a particle may own: the slots a search touched are one bit each of an int32 (``touched``)."""


@wp.struct
class ContactSlots:
    """History slots of one contact kind, shape [particle_count · count] each."""

    count: int
    """Slots per particle."""
    particle_stride: int
    slot_stride: int
    key: wp.array(dtype=wp.int32)
    """Partner of each slot (particle, plane or body index), −1 = free."""
    tangential_spring: wp.array(dtype=wp.vec3)
    """Tangential spring ξ [m]."""
    rolling_spring: wp.array(dtype=wp.vec3)
    """EPSD rolling spring torque [N m]."""


@wp.func
def slot_address(slots: ContactSlots, particle: int, slot: int):
    """Index of slot ``slot`` of ``particle`` in the slot arrays."""
    return particle * slots.particle_stride + slot * slots.slot_stride


@wp.func
def find_slot(slots: ContactSlots, particle: int, key: int):
    """(the slot of ``particle`` holding ``key`` or −1, the first free slot or −1)."""
    slot = int(-1)
    free = int(-1)
    for s in range(slots.count):
        k = slots.key[slot_address(slots, particle, s)]
        if k == key:
            slot = s
            break  # the first free slot matters only when the key has none
        elif k < 0 and free < 0:
            free = s
    return slot, free


@wp.func
def clear_history(slots: ContactSlots, address: int):
    slots.tangential_spring[address] = wp.vec3(0.0)
    slots.rolling_spring[address] = wp.vec3(0.0)


@wp.func
def acquire_slot(slots: ContactSlots, particle: int, slot: int, free: int, key: int,
                 overflow: wp.array(dtype=wp.int32)):
    """``slot`` if the contact has one; else claim ``free`` for ``key`` with zero history; −1 (and an overflow
    count) when there is none."""
    if slot >= 0:
        return slot
    if free < 0:
        wp.atomic_add(overflow, 0, 1)
        return -1
    address = slot_address(slots, particle, free)
    slots.key[address] = key
    clear_history(slots, address)
    return free


@wp.func
def release_untouched_slots(slots: ContactSlots, particle: int, touched: int):
    """Free the slots of ``particle`` whose bit is not set in ``touched`` (contacts that ended) and zero them."""
    for s in range(slots.count):
        if (touched >> s) & 1 == 0:
            address = slot_address(slots, particle, s)
            if slots.key[address] >= 0:
                slots.key[address] = -1
                clear_history(slots, address)


@wp.func
def read_history(slots: ContactSlots, address: int):
    h = ContactHistory()
    h.tangential_spring = slots.tangential_spring[address]
    h.rolling_spring = slots.rolling_spring[address]
    return h


@wp.func
def write_history(slots: ContactSlots, address: int, history: ContactHistory):
    slots.tangential_spring[address] = history.tangential_spring
    slots.rolling_spring[address] = history.rolling_spring
