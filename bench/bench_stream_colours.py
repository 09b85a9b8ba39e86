"""The streamed run's nominal colours per chunk: the kernel before (samples in file order) and now (grouped by
their face's bucket), interleaved, on the same chunk (issue 13).

Uses the nominal and scan bench/bench_streaming.py keeps (``--keep --dir DIR``). One chunk of ``--chunk``
points measured once; then per round each peer colours the nominal from fresh arrays, in two sample orders:
the file's (the bench scan's points are uniform at random: the worst case for the nominal's caches) and
sorted by partner face (a scanner's sweep follows the surface). CPU milliseconds per chunk
(``time.process_time``; the kernels are single-threaded), medians over the rounds, and a check that both
peers give every vertex the same value bit for bit (so ``reference.ply`` has the same bytes).

    PYTHONPATH=$PWD python bench/bench_streaming.py --points 5000000 --dir /tmp/abstand-stream-5m --keep
    PYTHONPATH=$PWD python bench/bench_stream_colours.py --dir /tmp/abstand-stream-5m --rounds 5

Results: bench/README.md, section "Streaming".
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def before(vertices, faces, index, closest, distance, kept, best_d2, best):  # pragma: no cover
    """The kernel as it was (commit 93116ad): every sample in file order, the first of equally near ones kept."""
    for i in range(len(index)):
        t = index[i]
        if t < 0 or not kept[i]:
            continue
        for c in range(3):
            v = faces[t, c]
            d2 = 0.0
            for k in range(3):
                d2 += (closest[i, k] - vertices[v, k]) ** 2
            if d2 < best_d2[v]:
                best_d2[v] = d2
                best[v] = distance[i]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, required=True, help="the folder bench_streaming.py --keep wrote")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--chunk", type=int, default=1_000_000)
    args = parser.parse_args()

    from services.distance.engine import DistanceResult, surface_distances
    from services.results import KEPT
    from services.streaming.picture import NominalColours
    from services.surface.load import load_surface

    reference = load_surface(args.dir / "nominal.ply")
    points = np.load(args.dir / "scan.npy", mmap_mode="r")[: args.chunk].astype(np.float64)
    found = surface_distances(points, reference.vertices, reference.faces)
    status = np.full(len(points), KEPT, np.uint8)
    swept = np.argsort(found.index, kind="stable")
    orders = {"file order": found, "sorted by face": DistanceResult(found.distance[swept], found.closest[swept],
                                                                     found.index[swept])}
    print(f"| sample order | peer | CPU ms per {args.chunk:,}-point chunk (median of {args.rounds}) | ratio | load |")
    print("| --- | --- | ---: | ---: | --- |")
    for name, result in orders.items():
        times: dict[str, list[float]] = {"before": [], "now": []}
        loads = [os.getloadavg()[0]]
        for _ in range(args.rounds + 1):  # the first round compiles (or loads the cache): not counted
            best_d2, best = np.full(len(reference.vertices), np.inf), np.full(len(reference.vertices), np.nan)
            clock = time.process_time()
            before(reference.vertices, reference.faces, result.index, result.closest, result.distance,
                   status == KEPT, best_d2, best)
            times["before"].append(time.process_time() - clock)
            colours = NominalColours(reference)
            clock = time.process_time()
            colours.add(result, status, 0)
            times["now"].append(time.process_time() - clock)
            assert np.array_equal(colours.best, best, equal_nan=True), "the peers' colours differ"
        loads.append(os.getloadavg()[0])
        medians = {peer: statistics.median(t[1:]) * 1e3 for peer, t in times.items()}
        for peer, value in medians.items():
            print(f"| {name} | {peer} | {value:.1f} | {value / medians['before']:.2f} | "
                  f"{loads[0]:.1f}-{loads[1]:.1f} |")


if __name__ == "__main__":
    main()
