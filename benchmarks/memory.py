"""Device memory per particle: every Warp array the engine holds for a bonded bed, by owner.

    python benchmarks/memory.py [--n 200000] [--device cpu] [--layout cuda|cpu]

Builds benchmarks/bench_bed.py's bonded bed (~6 bonds a particle) and walks the Model, State, Contacts
(neighbour list, its spare, grid), Bonds and Solver for Warp arrays (struct fields included), counting each
array once.  ``--layout cuda`` (default) gives the arrays CUDA's step allocates (full neighbour list, both
directions) even when built on the CPU, so the table predicts a card's use; on a GPU the script also reads
the card's free memory before and after.  Prints bytes per particle by owner and the particles that fit in
80 GB (issue 11 asks for >= 20 M bonded particles on one 80 GB card).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).parent))
import bench_bed  # noqa: E402


def arrays_of(obj, seen, depth=0):
    """Yield (name, array) for each Warp array reachable from obj's attributes (structs and lists too)."""
    if depth > 4 or id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, wp.array):
        yield "", obj
        return
    items = []
    if isinstance(obj, dict):
        items = list(obj.items())
    elif isinstance(obj, (list, tuple)):
        items = list(enumerate(obj))
    elif hasattr(obj, "_cls") and hasattr(obj._cls, "vars"):  # a warp struct instance
        items = [(k, getattr(obj, k)) for k in obj._cls.vars]
    elif hasattr(obj, "__dict__") and not isinstance(obj, type):
        items = list(vars(obj).items())
    for k, v in items:
        if isinstance(v, (int, float, str, bool, type(None))):
            continue
        for name, a in arrays_of(v, seen, depth + 1):
            yield f"{k}.{name}" if name else str(k), a


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200000)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--layout", choices=["cuda", "cpu"], default="cuda")
    a = ap.parse_args(argv)
    wp.init()
    dev = wp.get_device(a.device)
    free0 = dev.free_memory if dev.is_cuda else None
    model, state, solver, contacts, bonds = bench_bed.build(a.n, a.device, True)
    if a.layout == "cuda" and not dev.is_cuda:  # CUDA's list: both directions, slot-major
        solver.half, solver.slot_major = 0, True
        contacts = solver.contacts(state)
    wp.synchronize_device(dev)
    free1 = dev.free_memory if dev.is_cuda else None
    seen_ptr, rows = set(), []
    for owner, obj in (("model", model), ("state", state), ("contacts", contacts), ("bonds", bonds),
                       ("solver", solver)):
        total = 0
        for name, arr in arrays_of(obj, set()):
            key = (arr.ptr, arr.capacity) if arr.ptr else id(arr)
            if key in seen_ptr or not arr.capacity:
                continue
            seen_ptr.add(key)
            total += arr.capacity
        rows.append((owner, total))
    n = model.particle_count
    tot = sum(b for _, b in rows)
    print(f"# dem_warp memory  device={a.device}  layout={a.layout}  particles={n}  bonds/particle="
          f"{2 * bonds.count / n:.2f}  list capacity={contacts.capacity}")
    print(f"{'owner':<10} {'MB':>10} {'bytes/particle':>15}")
    for owner, b in rows:
        print(f"{owner:<10} {b / 1e6:>10.1f} {b / n:>15.0f}")
    print(f"{'total':<10} {tot / 1e6:>10.1f} {tot / n:>15.0f}")
    print(f"particles in 80 GB at this figure: {80e9 / (tot / n) / 1e6:.0f} M")
    if free0 is not None:
        used = free0 - free1
        print(f"card: {used / 1e6:.1f} MB taken by the bed ({used / n:.0f} B/particle, allocator slack included)")


if __name__ == "__main__":
    main()
