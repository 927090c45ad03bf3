"""The batched pair loops against plain row-by-row loops: bit-identical forces and energy.

Two orders of summation are in use: the owner's force summed in registers
and added when its row ends (the force loop below MARKS_MIN bubbles, the
Hessian product), and each listed pair added to its owner, then to its
partner, in list order (the force loop from MARKS_MIN on, the flux loop).
Each has its reference loop here.
"""

import math

import numpy as np
import pytest
from numba import njit

from ase_foam import kernels, random_foam
from ase_foam.calculator import foam_state
from ase_foam.neighbors import VerletList, min_image


@njit
def row_by_row(pos, radii, H, Hinv, ortho, offsets, partners, eps, forces, per_entry=False):
    """The loop the batched kernel replaces: one row at a time, a branch on contact.

    The owner's force is summed over its row and added when the row ends or,
    with ``per_entry``, each pair is added to its owner, then to its partner,
    in list order: the two orders of summation of the kernels.
    """
    forces[:, :] = 0.0
    energy = 0.0
    for i in range(pos.shape[0]):
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = radii[i] + radii[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s:
                r = math.sqrt(r2)
                inv_sr = 1.0 / (s * r)
                ov = (s - r) * (r * inv_sr)
                energy += 0.5 * eps * ov * ov
                g = eps * ov * inv_sr
                if per_entry:
                    forces[i, 0] += g * dx
                    forces[i, 1] += g * dy
                    forces[i, 2] += g * dz
                else:
                    fxi += g * dx
                    fyi += g * dy
                    fzi += g * dz
                forces[j, 0] -= g * dx
                forces[j, 1] -= g * dy
                forces[j, 2] -= g * dz
        forces[i, 0] += fxi  # +0.0 with per_entry
        forces[i, 1] += fyi
        forces[i, 2] += fzi
    return energy


def _states():
    yield "3D", random_foam(700, phi=0.8, seed=1)
    yield "2D", random_foam(500, phi=0.9, dim=2, seed=2)
    big = random_foam(600, phi=0.7, seed=3)  # one bubble owning a row far longer than a chunk
    big.arrays["radii"][0] = 0.24 * big.cell.lengths()[0]  # a_0 + a_j < L / 2: one image per pair
    yield "long row", big
    tilted = random_foam(400, phi=0.8, seed=4)
    cell = tilted.cell.array.copy()
    cell[1, 0] = 0.3 * cell[0, 0]
    tilted.set_cell(cell, scale_atoms=True)
    yield "triclinic", tilted


def _listed(atoms, skin):
    """The kernels' arrays for ``atoms`` (2D: z = 0) and a Verlet list built on them."""
    st = foam_state(atoms)
    nl = VerletList(skin=skin)
    nl.build(st.positions, st.radii, st.box)
    return st.positions, st.radii, st.box, nl


@pytest.mark.parametrize("name,atoms", list(_states()), ids=[n for n, _ in _states()])
def test_batched_energy_forces_is_bit_identical_to_the_row_loop(name, atoms):
    pos, radii, box, nl = _listed(atoms, skin=0.3)
    assert np.diff(nl.offsets).max() > (kernels.CHUNK if name == "long row" else 0)
    f_ref = np.zeros_like(pos)
    f = np.zeros_like(pos)
    status = np.full(2, -1, dtype=np.int64)
    e_ref = row_by_row(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f_ref)
    e = kernels.energy_forces(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f, status)
    assert status[0] == -1
    assert e == e_ref and e > 0
    assert np.array_equal(f, f_ref)


@pytest.mark.parametrize("marks", [False, True])
@pytest.mark.parametrize("name,atoms", list(_states()), ids=[n for n, _ in _states()])
def test_both_owner_schemes_of_the_force_loop_are_bit_identical_to_their_row_loop(name, atoms, marks):
    """Owners stepped as rows end and summed in registers, or from the chunk's marks and added per entry."""
    pos, radii, box, nl = _listed(atoms, skin=0.3)
    f_ref = np.zeros_like(pos)
    e_ref = row_by_row(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f_ref, marks)
    f = np.full_like(pos, np.nan)  # every row is set
    none = np.empty(0, dtype=np.int64), np.empty((0, 3))
    e, coincident, _ = kernels._energy_forces_rows(
        pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f, 0, len(pos), *none, marks, False
    )
    assert coincident == 0 and e == e_ref and np.array_equal(f, f_ref)


def test_force_loop_from_marks_min_on_adds_per_entry():
    """The serial force loop switches scheme at MARKS_MIN bubbles (below the blocks): the per-entry row loop's bits."""
    n = kernels.MARKS_MIN
    assert kernels.n_blocks(n) == 1
    pos, radii, box, nl = _listed(random_foam(n, phi=0.75, seed=13), skin=0.3)
    f_ref, f = np.zeros_like(pos), np.zeros_like(pos)
    e_ref = row_by_row(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f_ref, True)
    status = np.full(2, -1, dtype=np.int64)
    e = kernels.energy_forces(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f, status)
    assert status[0] == -1 and e == e_ref and np.array_equal(f, f_ref)


def test_the_force_loop_that_makes_the_positions_pass_is_the_pass_then_the_loop_bit_for_bit():
    """moved_energy_forces with ``speculate`` (row blocks: the loop reads the user's positions and makes the
    pass as it goes) leaves the copy, the pass's report, energy and forces as the pass followed by the loop."""
    from ase_foam.neighbors import _MOVED_FIELDS

    n = 2 * kernels.BLOCK_ROWS + 1000
    assert kernels.n_blocks(n) > 1
    atoms = random_foam(n, phi=0.8, seed=8)
    pos, radii, box, nl = _listed(atoms, skin=0.3)
    numbers = atoms.numbers.copy()
    rng = np.random.default_rng(3)
    small = pos + 1e-4 * rng.standard_normal(pos.shape)
    big = small.copy()
    big[17] += 0.6 * nl.r_buffer  # with another bubble's term, past the buffer
    big[n - 5] -= 0.6 * nl.r_buffer
    not_finite = small.copy()
    not_finite[n - 1, 2] = np.nan
    grown, renumbered = radii.copy(), numbers.copy()
    grown[n // 2] *= 1.01
    renumbered[3] = 7
    cases = {
        "moved": (small, radii, numbers),
        "unchanged": (pos, radii, numbers),
        "past the buffer": (big, radii, numbers),
        "not finite": (not_finite, radii, numbers),
        "radii changed": (small, grown, numbers),
        "numbers changed": (small, radii, renumbered),
    }
    none, order = np.empty((0, 3)), np.empty(0, dtype=np.int64)
    for name, (new, r_new, z_new) in cases.items():
        out = {}
        for speculate in (False, True):
            snap, forces = pos.copy(), np.full_like(pos, np.nan)
            status, res = np.full(2, -1, dtype=np.int64), np.full(_MOVED_FIELDS, np.nan)
            energy, ran = kernels.moved_energy_forces(
                new, snap, none, order, radii, nl.ref_positions, nl.ref_radii, 3, r_new, radii, z_new, numbers,
                0.0, nl.r_buffer, 1.0, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, forces, status,
                res, speculate,
            )  # fmt: skip
            out[speculate] = energy, ran, snap, forces, res
        (e0, ran0, snap0, f0, res0), (e1, ran1, snap1, f1, res1) = out[False], out[True]
        assert ran0 == ran1 == (name == "moved"), name
        assert np.array_equal(snap0, snap1, equal_nan=True) and np.array_equal(snap1, new, equal_nan=True), name
        assert np.array_equal(res0, res1, equal_nan=True), name
        if ran0:
            assert e0 == e1 and np.array_equal(f0, f1), name
    assert res0[6] == 1  # the last case's report: numbers changed


@njit
def row_by_row_flux(pos, radii, inv_radii, H, Hinv, ortho, dim, offsets, partners, eps, forces, flux, force_scale):
    """The flux loop's order: each pair added to its owner, then to its partner, in list order."""
    forces[:, :] = 0.0
    flux[:] = 0.0
    energy = 0.0
    for i in range(pos.shape[0]):
        ai = radii[i]
        if ai <= 0.0:
            continue
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            aj = radii[j]
            s = ai + aj
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s and aj > 0.0:
                r = math.sqrt(r2)
                inv_sr = 1.0 / (s * r)
                inv_r = s * inv_sr
                ov = (s - r) * (r * inv_sr)
                energy += 0.5 * eps * ov * ov
                q = (inv_radii[i] - inv_radii[j]) * kernels.overlap_area(r2, inv_r * inv_r, ai, aj, dim)
                flux[i] += q
                flux[j] -= q
                g = eps * ov * inv_sr * force_scale
                forces[i, 0] += g * dx
                forces[i, 1] += g * dy
                forces[i, 2] += g * dz
                forces[j, 0] -= g * dx
                forces[j, 1] -= g * dy
                forces[j, 2] -= g * dz
    return energy


@pytest.mark.parametrize("name,atoms", list(_states()), ids=[n for n, _ in _states()])
def test_batched_forces_flux_is_bit_identical_to_the_row_loop(name, atoms):
    pos, radii, box, nl = _listed(atoms, skin=0.1)
    radii = radii.copy()
    radii[[3, 11]] = 0.0  # bubbles that vanished within a multi-stage step take no part
    inv = np.zeros_like(radii)
    kernels.inverse_radii(radii, inv)
    out = [np.zeros_like(pos), np.zeros(len(radii))]
    ref = [np.zeros_like(pos), np.zeros(len(radii))]
    status = np.full(2, -1, dtype=np.int64)
    args = (pos, radii, inv, box.H, box.Hinv, box.ortho, box.dim, nl.offsets, nl.partners, 1.0)
    e_ref = row_by_row_flux(*args, ref[0], ref[1], 0.5)
    e = kernels.forces_flux(*args, out[0], out[1], status, 0.5)
    assert status[0] == -1
    assert e == e_ref and e > 0
    assert np.array_equal(out[0], ref[0]) and np.array_equal(out[1], ref[1])
    assert abs(out[1].sum()) < 1e-12 * np.abs(out[1]).sum()  # antisymmetric: the pair fluxes sum to zero


@njit
def row_by_row_matvec(pos, radii, H, Hinv, ortho, dim, offsets, partners, eps, v, out):
    out[:, :] = 0.0
    for i in range(pos.shape[0]):
        ox = 0.0
        oy = 0.0
        oz = 0.0
        for p in range(offsets[i], offsets[i + 1]):
            j = partners[p]
            dx, dy, dz = min_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2], H, Hinv, ortho)
            s = radii[i] + radii[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 < s * s and r2 > 0.0:
                r = math.sqrt(r2)
                q = 1.0 / (s * r)
                inv_s2 = (r * q) * (r * q)
                inv_r = s * q
                t = -eps * (s - r) * inv_s2 * inv_r
                c = eps * inv_s2 - t
                wx = v[i, 0] - v[j, 0]
                wy = v[i, 1] - v[j, 1]
                wz = v[i, 2] - v[j, 2]
                g = c * (dx * wx + dy * wy + dz * wz) * inv_r * inv_r
                ox += g * dx + t * wx
                oy += g * dy + t * wy
                oz += g * dz + t * wz
                out[j, 0] -= g * dx + t * wx
                out[j, 1] -= g * dy + t * wy
                out[j, 2] -= g * dz + t * wz
        out[i, 0] += ox
        out[i, 1] += oy
        out[i, 2] += oz
    if dim == 2:
        out[:, 2] = 0.0


@pytest.mark.parametrize("name,atoms", list(_states()), ids=[n for n, _ in _states()])
def test_batched_hessian_product_is_bit_identical_to_the_row_loop(name, atoms):
    pos, radii, box, nl = _listed(atoms, skin=0.3)
    v = np.random.default_rng(5).standard_normal(pos.shape)
    out, ref = np.zeros_like(pos), np.zeros_like(pos)
    args = (pos, radii, box.H, box.Hinv, box.ortho, box.dim, nl.offsets, nl.partners, 1.0, v)
    row_by_row_matvec(*args, ref)
    kernels.hessian_matvec(*args, out)
    assert np.abs(ref).max() > 0 and np.array_equal(out, ref)


def test_prefetching_kernels_at_large_n_match_the_row_loop():
    """From PREFETCH_MIN bubbles on the gathers ask the cache for rows ahead (a hint, up to the list's last
    entry): energy, forces and the pair flux are the row-by-row loop's (to the blocks' round-off)."""
    atoms = random_foam(kernels.PREFETCH_MIN + 100, phi=0.75, seed=12)
    pos, radii, box, nl = _listed(atoms, 0.3)
    n = len(radii)
    assert kernels.n_blocks(n) > 1
    f_ref = np.zeros((n, 3))
    e_ref = row_by_row(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f_ref)
    status = np.full(2, -1, dtype=np.int64)
    f = np.zeros((n, 3))
    e = kernels.energy_forces(pos, radii, box.H, box.Hinv, box.ortho, nl.offsets, nl.partners, 1.0, f, status)
    scale = np.abs(f_ref).max()
    assert abs(e / e_ref - 1.0) < 1e-12 and np.abs(f - f_ref).max() < 1e-12 * scale
    ff, q = np.zeros((n, 3)), np.zeros(n)
    e2 = kernels.forces_flux(pos, radii, 1.0 / radii, box.H, box.Hinv, box.ortho, 3, nl.offsets, nl.partners, 1.0,
                             ff, q, status)  # fmt: skip
    assert e2 == e and np.array_equal(ff, f)
    assert status[0] < 0 and abs(q.sum()) < 1e-9 * np.abs(q).sum()  # antisymmetric: sums to zero
