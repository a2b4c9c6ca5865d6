"""The coloured slab schedule of the threaded CPU step (``Solver(threads=N, layout="slab")``).

The bed is cut across its longest axis into slabs a little wider than the
neighbour search radius (``contacts.slabs``), so that every listed pair and
nearly every bond joins particles of one slab or of two neighbouring ones.
The neighbour list holds each pair once, in the row of its particle of the
lower slab (``Contacts(half=2)``), and a bond belongs to its lower slab: the
work of slab s (its rows' pairs, its bonds) writes only to particles of slabs
s and s + 1.  Two colours order that work: an even slab's work comes before
the work of the odd slabs beside it,

    work(2k)   writes {2k, 2k + 1}           (no dependency)
    work(2k+1) writes {2k + 1, 2k + 2}       after work(2k) and work(2k + 2)

so each particle of slab s receives, every step, the contributions of work(s - 1)
and work(s) -- the even one first, each in its slab's fixed order: the sums
(and so every bit of the result) do not depend on which thread runs a slab or
when.

The colours are of blocks of ``block`` consecutive slabs (block_size: up to 8, a function of the slab
count alone, so the bits still do not depend on the thread count), and a block's work is its rows in index
order: with "slab" read as "block" below, nothing else changes.  A block's work reads and writes mostly its
own particles, so the even blocks' pass and the odd blocks' pass each touch little of the other's memory
(one slab a block: every even slab's work reads the next odd slab, and the bed's memory is read twice a step).

Each thread takes one contiguous run of slabs, the runs balanced by their work
(particles, pairs, bonds, integration); it runs, in one go,

    zero      the force sums of the slabs its even work adds to first (below)
    even      its even slabs (first those a neighbouring thread's odd slab waits for)
    inner     its odd slabs whose two even neighbours are its own
    boundary  its odd slabs beside another thread's even slab, once that thread's even work is done
    integrate the slabs whose forces its odd work completed (below)

with no barrier: a thread waits only, before its boundary slabs, for the even
work of the threads beside it -- which they ran first.  Slab u is complete,
and read by nobody else this step, once work(u - 1) and work(u) have run: the
thread of the odd one of them (u if u is odd, else u - 1; slab 0 with slab 1)
integrates it at the end of its run.  Likewise the thread of the even one
zeroes slab u's force sums before its even work: nobody adds to them before.
A bond whose ends lie more than one slab apart (a bond stretched past a
slab's width) runs after every thread, alone, and the integration then is a
stage of its own.  The walls' and probes' sums
go to one row per slab, added in slab order after the threads.

    s = schedule(slab, bond_pairs, threads, rows)
    s.particles, s.bonds                # work orders (indices): each thread's segments in turn (then the far bonds)
    s.segments[t][k]                    # ((p_lo, p_hi), (b_lo, b_hi)): thread t's segment k (EVEN, INNER, BOUNDARY)
    s.waits[t]                          # the threads whose even segment t's boundary segment waits for
    s.owner[slab]                       # the thread of each slab
    s.far                               # (b_lo, b_hi): the far bonds' slice of s.bonds
    s.by_slab, s.integrate[t]           # particles in slab order; thread t's slice of it to integrate
    s.zero[t]                           # thread t's slice of by_slab to zero the force sums of, first
    writes(s, entries, bond_pairs)      # the particles each segment writes (tests)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EVEN, INNER, BOUNDARY = 0, 1, 2
"""The segments of a thread's run, in the order it runs them (then its integration)."""

BLOCK_MAX = 8
"""At most this many slabs a block (block_size)."""
MIN_BLOCKS = 16
"""At least this many blocks where the slabs allow (block_size): room for threads to share the bed."""


def block_size(n_slabs: int) -> int:
    """Slabs a block for a bed of ``n_slabs`` slabs: max(1, min(BLOCK_MAX, n_slabs // MIN_BLOCKS)) -- 1 up to
    31 slabs, 6 for the full-scale study bed's 103.  On that bed (one and two threads, paired; BENCHMARKS.md
    'Blocks of slabs') blocks of 4-8 ran 1.12-1.19x blocks of 1."""
    return max(1, min(BLOCK_MAX, int(n_slabs) // MIN_BLOCKS))


INTEGRATE_WEIGHT = 0.4
"""Work of integrating one particle, in the balance's units (one unit: a particle's or a pair's force work):
measured on the bench bed (this project's 2-core CPU, 2026-12-18), 0.033 us a particle integrated against
0.30 us a particle's forces with its 2.9 pairs (3.9 units)."""


@dataclass
class Schedule:
    """Work orders and thread segments of one neighbour-list build (see the module's docstring)."""

    particles: np.ndarray
    """Particle indices: thread 0's segments (even, inner, boundary), then thread 1's, ...; each slab's
    particles in index order, shape [N]."""
    bonds: np.ndarray
    """Bond indices in the same order (a bond in its lower slab), then the far bonds, shape [B]."""
    segments: list
    """segments[thread][k] = ((p_lo, p_hi), (b_lo, b_hi)): that thread's segment k (EVEN, INNER, BOUNDARY) of
    ``particles`` and ``bonds``."""
    waits: list
    """waits[thread]: the threads whose EVEN segment must end before that thread's BOUNDARY segment starts."""
    owner: np.ndarray
    """The thread of each block, shape [blocks] (non-decreasing: contiguous runs)."""
    far: tuple
    """(b_lo, b_hi): the far bonds (ends more than one block apart), run alone after every thread."""
    slab_count: int
    """Slabs in use (rows of the walls' and probes' sums) [-]."""
    by_slab: np.ndarray
    """Particle indices in block order (each block's in index order), shape [N]."""
    integrate: list
    """integrate[thread] = (lo, hi): the slice of ``by_slab`` that thread integrates at the end of its run
    (contiguous, in thread order, covering every particle; see the module's docstring)."""
    zero: list
    """zero[thread] = (lo, hi): the slice of ``by_slab`` whose force sums that thread zeroes at the start of its
    run -- slab u's by the thread of the even one of u - 1, u, whose work adds to u first (contiguous, in
    thread order, covering every particle)."""
    block: int = 1
    """Slabs a block (block_size): the colours, runs, owner, zeroing and integration are of blocks."""


def schedule(slab: np.ndarray, bond_pairs: np.ndarray | None, threads: int, rows: np.ndarray | None = None,
             block: int | None = None) -> Schedule:
    """The schedule for particle slabs ``slab`` (int [N], from 0), bonds ``bond_pairs`` (int [B, 2]) and
    ``threads`` threads: each thread takes a contiguous run of slabs, the runs cut where the running work is
    nearest t / threads of the whole -- a slab's work its particles plus bonds plus, given ``rows`` (int [N]:
    the pairs in each particle's row of the list), pairs, plus INTEGRATE_WEIGHT a particle.  Which thread takes
    which slab changes no bit of the result, only the balance.  ``block``: slabs a block (default
    block_size(slabs)); the blocks are what the schedule colours, each block's work in index order."""
    slab = np.asarray(slab, np.int64)
    n_slabs = int(slab.max()) + 1 if len(slab) else 1
    block = block_size(n_slabs) if block is None else int(block)
    if block < 1:
        raise ValueError(f"slabs.schedule: block = {block}; a block holds 1 slab or more")
    slab = slab // block  # from here on a "slab" is a block
    n = len(slab)
    n_slab = int(slab.max()) + 1 if n else 1
    threads = int(threads)
    porder = np.argsort(slab, kind="stable")
    pslab = slab[porder]
    pstart = np.searchsorted(pslab, np.arange(n_slab + 1), side="left")  # slab s: porder[pstart[s]:pstart[s+1]]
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
    bsl = bslab[border]
    bstart = np.searchsorted(bsl, np.arange(n_slab + 1), side="left")
    far = np.nonzero(is_far)[0]
    # the runs: cut where the running work is nearest t / threads of the whole
    w = (np.diff(pstart) * (1.0 + INTEGRATE_WEIGHT) + np.diff(bstart)).astype(float)
    if rows is not None:
        w += np.bincount(slab, weights=np.asarray(rows, float), minlength=n_slab)
    cum = np.concatenate([[0.0], np.cumsum(w)])
    cuts = [0]
    for t in range(1, threads):
        k = int(np.argmin(np.abs(cum - cum[-1] * t / threads)))
        cuts.append(max(k, cuts[-1]))
    cuts.append(n_slab)
    owner = np.zeros(n_slab, np.int64)
    for t in range(threads):
        owner[cuts[t]:cuts[t + 1]] = t
    parts, bparts, segments, waits = [], [], [], []
    p_at, b_at = 0, 0
    for t in range(threads):
        mine = range(cuts[t], cuts[t + 1])
        beside = lambda s: {int(owner[u]) for u in (s - 1, s + 1) if 0 <= u < n_slab} - {t}
        evens = [s for s in mine if s % 2 == 0]
        evens = [s for s in evens if beside(s)] + [s for s in evens if not beside(s)]  # the awaited ones first
        odds = [s for s in mine if s % 2 == 1]
        segs = (evens, [s for s in odds if not beside(s)], [s for s in odds if beside(s)])
        waits.append(sorted(set().union(*[beside(s) for s in segs[BOUNDARY]])))
        row = []
        for slabs_k in segs:
            p = [porder[pstart[s]:pstart[s + 1]] for s in slabs_k]
            b = [border[bstart[s]:bstart[s + 1]] for s in slabs_k]
            np_, nb = sum(map(len, p)), sum(map(len, b))
            row.append(((p_at, p_at + np_), (b_at, b_at + nb)))
            parts += p
            bparts += b
            p_at += np_
            b_at += nb
        segments.append(row)
    def by_thread(of):  # thread t: the slabs u with of[u] == t (non-decreasing: contiguous), as a slice of by_slab
        ends = np.searchsorted(of, np.arange(threads + 1), side="left")
        return [(int(pstart[ends[t]]), int(pstart[ends[t + 1]])) for t in range(threads)]
    u = np.arange(n_slab)
    odd = u - 1 + u % 2  # slab u is integrated by the thread of the odd one of u - 1, u (slab 0 with slab 1) ...
    odd[0] = min(1, n_slab - 1)
    integrate = by_thread(owner[odd])
    zero = by_thread(owner[u - u % 2])  # ... and zeroed by the thread of the even one
    empty = [np.zeros(0, np.int64)]
    bonds = np.concatenate(bparts + [far] + empty).astype(np.int32)
    particles = np.concatenate(parts + empty).astype(np.int32)
    return Schedule(particles, bonds, segments, waits, owner, (b_at, b_at + len(far)), n_slabs,
                    porder.astype(np.int32), integrate, zero, block)


def writes(s: Schedule, pairs: np.ndarray, bond_pairs: np.ndarray | None) -> list:
    """The particles each segment writes: ``writes(...)[thread][k]`` (a set) for segment k (EVEN, INNER,
    BOUNDARY), given the list's entries as (row particle, partner) [P, 2] and the bonds [B, 2]."""
    pairs = np.asarray(pairs)
    by_row = {}
    for i, j in pairs:
        by_row.setdefault(int(i), []).append(int(j))
    out = []
    for row in s.segments:
        per = []
        for (plo, phi), (blo, bhi) in row:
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
