"""The history slots every contact kernel shares.

Each particle owns ``count`` slots of a slot array; slot s of particle i is at :func:`slot_address` (particle- or
slot-major, see :attr:`warpdem.engine.types.Model.contact_slot_major`; the one place of that formula). A slot
holds a key (the partner particle, plane or body; −1 = free) and the contact's history. A new contact takes a
free slot (its history zeroed); a slot not touched in a search is freed and zeroed (history zeroed explicitly on
separation, as DEM-Engine does). More contacts than slots count as an overflow, which the host turns into an
error: a contact is never dropped silently.

Two ways of keeping a particle's slots:

- *packed* (particle–particle and plane contacts): the occupied slots are slots 0 … c−1, the first free slot
  ends the list, so a kernel walks only the c slots a particle uses (:func:`find_slot` stops at the end,
  :func:`pack_touched_slots` closes the gaps that ended contacts leave, moving each survivor with its history,
  in its order). No count array is needed: the end is the count, which also makes every writer that frees all
  of a particle's slots (activation, deactivation) leave a valid empty list.
- *in place* (the mesh stage, whose slots carry a surface normal outside :class:`ContactSlots`): a slot keeps its
  place while its contact lasts (:func:`release_untouched_slots` leaves holes).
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
    """In a packed list: (the slot of ``particle`` holding ``key`` or −1, the list's end — its first free slot —
    or −1 when every slot is taken). Walks the occupied slots only."""
    for s in range(slots.count):
        k = slots.key[slot_address(slots, particle, s)]
        if k == key:
            return s, int(-1)  # the end matters only when the key has no slot
        if k < 0:
            return int(-1), s
    return int(-1), int(-1)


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


@wp.func
def move_slot(slots: ContactSlots, source: int, target: int):
    """Copy the key and history of the slot at address ``source`` to the slot at address ``target``."""
    slots.key[target] = slots.key[source]
    write_history(slots, target, read_history(slots, source))


@wp.func
def pack_touched_slots(slots: ContactSlots, particle: int, touched: int):
    """Close a packed list after a search: keep the slots of ``particle`` whose bit is set in ``touched``, moved
    to the front in their order with their history; free and zero the rest (contacts that ended)."""
    kept = int(0)
    end = slots.count
    for s in range(slots.count):
        address = slot_address(slots, particle, s)
        if slots.key[address] < 0:
            end = s
            break
        if (touched >> s) & 1 != 0:
            if kept != s:
                move_slot(slots, address, slot_address(slots, particle, kept))
            kept += 1
    for s in range(kept, end):
        address = slot_address(slots, particle, s)
        slots.key[address] = -1
        clear_history(slots, address)
