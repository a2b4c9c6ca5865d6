"""The coloured slab schedule of the threaded CPU step (``Solver(threads=N, layout="slab")``).

The bed is cut across its longest axis into slabs a little wider than the
neighbour search radius (``contacts.slabs``), so that every listed pair and
nearly every bond joins particles of one slab or of two neighbouring ones.
The neighbour list holds each pair once, in the row of its particle of the
lower slab (``Contacts(half=2)``), and a bond belongs to its lower slab: work
on slab s then writes only to particles of slabs s and s + 1.  The even slabs
run first, all at once, one thread taking a run of them; then the odd ones:

    phase 0: slabs 0, 2, 4, ...  write {0, 1}, {2, 3}, {4, 5}, ...   disjoint
    phase 1: slabs 1, 3, 5, ...  write {1, 2}, {3, 4}, {5, 6}, ...   disjoint

so no two threads ever write one particle, and each particle receives, in a
phase, the contributions of exactly one slab, in that slab's fixed order:
the sums (and so every bit of the result) do not depend on how many threads
share the slabs.  A bond whose ends lie more than one slab apart (a bond
stretched past a slab's width) runs after both phases, alone.  The walls'
and probes' sums go to one row per slab, added in slab order after the
phases.

A slab's forces are complete once it and the slab below it have run: after
odd slab s, slabs s and s + 1.  So, when there are no far bonds, the thread
that ran the odd slabs s_a .. s_b in phase 1 then integrates the slabs up to
s_b + 1 (from where the thread before it stopped; thread 0 from slab 0): no
other thread reads those particles in phase 1 (work on slab t reads only
slabs t and t + 1), so the integration needs no stage of its own.

    s = schedule(slab, bond_pairs, threads, rows)
    s.particles, s.bonds                # work orders (indices), phase 0 then phase 1 (then the far bonds)
    s.ranges[phase][t]                  # ((p_lo, p_hi), (b_lo, b_hi)): thread t's slice of both orders
    s.far                               # (b_lo, b_hi): the far bonds' slice of s.bonds
    s.by_slab, s.integrate[t]           # particles in slab order; thread t's slice of it to integrate in phase 1
    writes(s, entries, bond_pairs)      # the particles each thread writes in each phase (tests)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Schedule:
    """Work orders and thread slices of one neighbour-list build (see the module's docstring)."""

    particles: np.ndarray
    """Particle indices, phase 0's slabs then phase 1's, each slab's particles in index order, shape [N]."""
    bonds: np.ndarray
    """Bond indices in the same slab order (a bond in its lower slab), then the far bonds, shape [B]."""
    ranges: list
    """ranges[phase][thread] = ((p_lo, p_hi), (b_lo, b_hi)): that thread's slices of ``particles`` and ``bonds``."""
    far: tuple
    """(b_lo, b_hi): the far bonds (ends more than one slab apart), run alone after both phases."""
    slab_count: int
    """Slabs in use (rows of the walls' and probes' sums) [-]."""
    by_slab: np.ndarray
    """Particle indices in slab order (each slab's in index order), shape [N]."""
    integrate: list
    """integrate[thread] = (lo, hi): the slice of ``by_slab`` that thread integrates after its phase-1 slabs
    (contiguous, in thread order, covering every particle; see the module's docstring)."""


def schedule(slab: np.ndarray, bond_pairs: np.ndarray | None, threads: int, rows: np.ndarray | None = None) -> Schedule:
    """The coloured schedule for particle slabs ``slab`` (int [N], from 0), bonds ``bond_pairs`` (int [B, 2])
    and ``threads`` threads: each thread takes a run of whole slabs of a colour, the runs balanced by their
    particles plus bonds plus, given ``rows`` (int [N]: the pairs in each particle's row of the list), pairs
    -- each a unit of work (the force kernel's cost is mostly its pairs).  Which thread takes which slab
    changes no bit of the result, only the balance."""
    slab = np.asarray(slab, np.int64)
    n = len(slab)
    n_slab = int(slab.max()) + 1 if n else 1
    porder = np.argsort(slab, kind="stable")
    pslab = slab[porder]
    if bond_pairs is not None and len(bond_pairs):
        bp = np.asarray(bond_pairs, np.int64)
        si, sj = slab[bp[:, 0]], slab[bp[:, 1]]
        bslab = np.minimum(si, sj)
        is_far = np.abs(si - sj) > 1
    else:
        bslab = np.zeros(0, np.int64)
        is_far = np.zeros(0, bool)
    border = np.argsort(bslab, kind="stable")
    border = border[~is_far[border]]
    far = np.nonzero(is_far)[0]
    parts, bparts, ranges = [], [], []
    p_at, b_at = 0, 0
    for c in (0, 1):
        p = porder[pslab % 2 == c]
        b = border[bslab[border] % 2 == c]
        ps, bs = slab[p], bslab[b]
        mine = np.arange(c, n_slab, 2)
        w = np.bincount(ps, minlength=n_slab)[mine] + np.bincount(bs, minlength=n_slab)[mine]
        if rows is not None:
            w = w + np.bincount(ps, weights=np.asarray(rows)[p], minlength=n_slab)[mine].astype(np.int64)
        cum = np.cumsum(w)
        total = int(cum[-1]) if len(cum) else 0
        # thread t takes the slabs mine[k_t:k_{t+1}], the cuts where the running weight passes t/threads
        k = [0] + [int(np.searchsorted(cum, total * t / threads, side="left")) + 1 for t in range(1, threads)]
        k = np.minimum(np.maximum.accumulate(np.array(k + [len(mine)])), len(mine))
        lo_slab = np.append(mine, n_slab)[k]  # first slab number of each thread (n_slab: none)
        pr = np.searchsorted(ps, lo_slab, side="left") + p_at
        br = np.searchsorted(bs, lo_slab, side="left") + b_at
        ranges.append([((int(pr[t]), int(pr[t + 1])), (int(br[t]), int(br[t + 1]))) for t in range(threads)])
        parts.append(p)
        bparts.append(b)
        p_at += len(p)
        b_at += len(b)
    bonds = np.concatenate(bparts + [far]).astype(np.int32)
    particles = np.concatenate(parts).astype(np.int32)
    # integration after phase 1: thread t the slabs [e_{t-1}, e_t), e_t = its last odd slab + 2 (capped)
    ends, e = [], 0
    for (plo, phi), _ in ranges[1]:
        if phi > plo:
            e = min(int(slab[particles[phi - 1]]) + 2, n_slab)
        ends.append(e)
    ends[-1:] = [n_slab] if ends else []
    cut = np.searchsorted(pslab, np.array([0] + ends), side="left")
    integrate = [(int(cut[t]), int(cut[t + 1])) for t in range(threads)]
    return Schedule(particles, bonds, ranges, (b_at, b_at + len(far)), n_slab, porder.astype(np.int32), integrate)


def writes(s: Schedule, pairs: np.ndarray, bond_pairs: np.ndarray | None) -> list:
    """The particles each thread writes in each phase: ``writes(...)[phase][thread]`` (a set), given the
    list's entries as (row particle, partner) [P, 2] and the bonds [B, 2].  A race-free schedule has
    disjoint sets within a phase (tests/test_threads.py)."""
    pairs = np.asarray(pairs)
    by_row = {}
    for i, j in pairs:
        by_row.setdefault(int(i), []).append(int(j))
    out = []
    for phase in (0, 1):
        per = []
        for (plo, phi), (blo, bhi) in s.ranges[phase]:
            w = set()
            for i in s.particles[plo:phi]:
                w.add(int(i))
                w.update(by_row.get(int(i), ()))
            if bond_pairs is not None:
                for b in s.bonds[blo:bhi]:
                    w.update(int(e) for e in bond_pairs[b])
            per.append(w)
        out.append(per)
    return out
