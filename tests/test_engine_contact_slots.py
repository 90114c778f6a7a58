"""Packed contact slots: a particle's occupied particle and wall slots are its first slots, so the force kernels
stop at the first free one. A search keeps the partners that stay, in their order, each with its history, frees
the others and appends the new ones; the packed lists hold exactly the pairs of a full walk over every slot."""

import numpy as np
import pytest
import warp as wp

from warpdem.engine.solver import Solver, warp_struct
from warpdem.kernels.contact_slots import ContactSlots, find_slot, pack_touched_slots
from warpdem.tools.bench import build_settle

SLOTS = 6


@wp.kernel
def _pack(
    # State in:
    touched_in: wp.array(dtype=wp.int32),
    # Contacts in/out:
    slots: ContactSlots,
):
    i = wp.tid()
    pack_touched_slots(slots, i, touched_in[i])


@wp.kernel
def _find(
    # State in:
    key_in: wp.array(dtype=wp.int32),
    # Contacts in/out:
    slots: ContactSlots,
    # State out:
    found_out: wp.array(dtype=wp.vec2i),
):
    i = wp.tid()
    slot, end = find_slot(slots, i, key_in[i])
    found_out[i] = wp.vec2i(slot, end)


def _slots(keys, slot_major):
    """ContactSlots over ``keys`` [particle, slot] (history: the key as the spring, to follow it; free slots
    zero, as every writer leaves them), either layout."""
    n = keys.shape[0]
    table = np.asarray(keys, dtype=np.int32)
    flat = np.ascontiguousarray(table.T if slot_major else table).ravel()
    spring = np.repeat(np.maximum(flat, 0).astype(np.float32)[:, None], 3, axis=1)
    arrays = dict(key=wp.array(flat, dtype=wp.int32, device="cpu"),
                  tangential_spring=wp.array(spring, dtype=wp.vec3, device="cpu"),
                  rolling_spring=wp.array(-spring, dtype=wp.vec3, device="cpu"))
    strides = (1, n) if slot_major else (SLOTS, 1)
    return warp_struct(ContactSlots, count=SLOTS, particle_stride=strides[0], slot_stride=strides[1], **arrays)


def _table(slots, n, slot_major, name="key"):
    values = getattr(slots, name).numpy()
    shape = (SLOTS, n) + values.shape[1:] if slot_major else (n, SLOTS) + values.shape[1:]
    values = values.reshape(shape)
    return np.swapaxes(values, 0, 1) if slot_major else values


@pytest.mark.parametrize("slot_major", [False, True])
def test_pack_keeps_the_touched_slots_in_order_with_their_history(slot_major):
    keys = np.array([[7, 3, 9, 4, -1, -1],   # a list with new contacts appended (9, 4)
                     [5, 8, 2, 6, 1, 11],    # a full list
                     [-1] * SLOTS,           # an empty one
                     [10, 12, -1, -1, -1, -1]])
    touched = np.array([0b1101, 0b101010, 0, 0b00])
    slots = _slots(keys, slot_major)
    wp.launch(_pack, 4, inputs=[wp.array(touched, dtype=wp.int32, device="cpu"), slots], device="cpu")
    expected = [[7, 9, 4], [8, 6, 11], [], []]
    got = _table(slots, 4, slot_major)
    spring = _table(slots, 4, slot_major, "tangential_spring")
    rolling = _table(slots, 4, slot_major, "rolling_spring")
    for i, kept in enumerate(expected):
        assert list(got[i]) == kept + [-1] * (SLOTS - len(kept))
        # each survivor carries its own history; freed slots are zeroed
        np.testing.assert_array_equal(spring[i, : len(kept), 0], np.array(kept, dtype=np.float32))
        np.testing.assert_array_equal(rolling[i, : len(kept), 0], -np.array(kept, dtype=np.float32))
        assert np.all(spring[i, len(kept):] == 0.0) and np.all(rolling[i, len(kept):] == 0.0)


def test_find_slot_returns_the_slot_or_the_end_of_the_list():
    keys = np.array([[7, 3, 9, -1, -1, -1], [7, 3, 9, -1, -1, -1], [5, 8, 2, 6, 1, 11], [-1] * SLOTS])
    slots = _slots(keys, False)
    found = wp.zeros(4, dtype=wp.vec2i, device="cpu")
    wp.launch(_find, 4, inputs=[wp.array([9, 4, 4, 4], dtype=wp.int32, device="cpu"), slots, found], device="cpu")
    assert found.numpy().tolist() == [[2, -1], [-1, 3], [-1, -1], [-1, 0]]


def _assert_packed(table):
    """Every row: occupied slots first, then only free ones; no key twice."""
    occupied = table >= 0
    count = occupied.sum(axis=1)
    assert np.all(occupied == (np.arange(table.shape[1])[None, :] < count[:, None]))
    for row, c in zip(table, count):
        assert len(set(row[:c].tolist())) == c
    return count


@pytest.mark.parametrize("newton3", [True, False])
def test_lists_stay_packed_and_hold_every_near_pair(newton3):
    """A bed that lands and packs (partners come and go): after every stretch, each particle's particle and wall
    slots are packed, a pair is in both partners' lists, and every touching pair has a slot."""
    model, state = build_settle(400, "cpu", jitter=0.05)
    solver = Solver(model, state, dt=1e-5, impact_speed=2.0, newton3=newton3)
    n = model.particle_count
    for _ in range(6):
        solver.step(500)
        partner = model.contact_slot_table(state.contact_partner.numpy())
        _assert_packed(partner)
        _assert_packed(state.wall_key.numpy().reshape(n, model.wall_slot_count))
        pairs = {(i, int(j)) for i in range(n) for j in partner[i] if j >= 0}
        assert all((j, i) in pairs for i, j in pairs)
        q, r = state.particle_q.numpy(), model.particle_radius.numpy()
        d = np.linalg.norm(q[:, None] - q[None, :], axis=-1)
        touching = {(i, j) for i, j in zip(*np.nonzero(d < r[:, None] + r[None, :])) if i != j}
        assert touching <= pairs
    assert len(pairs) > n  # the bed has packed: partners came and went on the way
