"""A streamed run's distances against one in-memory engine call on the same points, in one process (issue 13).

Uses the nominal and scan bench/bench_streaming.py keeps (``--keep --dir DIR``: ``DIR/nominal.ply``,
``DIR/scan.npy``). One process, one ``Caches`` (the nominal loaded and indexed once, before the first
round); per round, interleaved: a streamed run (``services.streaming.run_streamed``, the asymmetric preset,
every point a sample, no exports) timed over its distances stage (the chunks' reads, the engine on each
chunk, status, extremes, subsample and nominal colours), then one ``surface_distances`` call over all the
scan's points against the same loaded nominal and index. Wall and CPU seconds (``time.process_time``: all
threads), so that a loaded machine's share of the cores shows as CPU/wall.

    PYTHONPATH=$PWD python bench/bench_streaming.py --points 5000000 --dir /tmp/abstand-stream-5m --keep
    PYTHONPATH=$PWD python bench/bench_stream_chunks.py --dir /tmp/abstand-stream-5m --rounds 3

Results: bench/README.md, section "Streaming".
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, required=True, help="the folder bench_streaming.py --keep wrote")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=1_000_000)
    args = parser.parse_args()

    from services.distance.engine import surface_distances
    from services.pipeline import Caches
    from services.presets import resolve
    from services.streaming import run_streamed
    from services.surface.load import load_surface
    from services.surface.streamed import open_stream

    nominal, scan = args.dir / "nominal.ply", args.dir / "scan.npy"
    caches = Caches()
    preset = resolve("asymmetric", {"sampling": {"include_vertices": True},
                                    "streaming": {"enabled": True, "chunk_size": args.chunk},
                                    "export": {"formats": [], "samples": False}})
    reference = load_surface(nominal, cache=caches.surfaces)
    caches.indexes.tree(reference.vertices, reference.faces, True)  # the index both peers use, built once
    points = np.concatenate([chunk.points for chunk in open_stream(scan).chunks(args.chunk)])
    n = len(points)
    surface_distances(points[:1000], reference.vertices, reference.faces, signed=True, index=caches.indexes)
    rows: dict[str, list[tuple[float, float]]] = {"streamed": [], "whole": []}
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.rounds):
            marks: dict[float, tuple[float, float]] = {}

            def progress(stage: str, fraction: float, marks: dict = marks) -> None:
                if stage == "distances" and fraction in (0.0, 1.0) and fraction not in marks:
                    marks[fraction] = (time.perf_counter(), time.process_time())

            load = os.getloadavg()[0]
            run_streamed(nominal, scan, preset, out, progress, caches=caches)
            (w0, c0), (w1, c1) = marks[0.0], marks[1.0]
            rows["streamed"].append((w1 - w0, c1 - c0))
            wall, cpu = time.perf_counter(), time.process_time()
            surface_distances(points, reference.vertices, reference.faces, signed=True, index=caches.indexes)
            rows["whole"].append((time.perf_counter() - wall, time.process_time() - cpu))
            print(f"round: streamed {rows['streamed'][-1][0]:.2f} s wall {rows['streamed'][-1][1]:.2f} s CPU, "
                  f"whole {rows['whole'][-1][0]:.2f} s wall {rows['whole'][-1][1]:.2f} s CPU, load {load:.1f}-"
                  f"{os.getloadavg()[0]:.1f}", flush=True)
    print(f"\n{n:,} points, {len(reference.faces):,} faces, chunk {args.chunk:,}, median of {args.rounds} rounds\n")
    print("| peer | wall s | CPU s | CPU us per point | CPU / wall | wall vs whole | CPU vs whole |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    whole_wall = statistics.median(w for w, _ in rows["whole"])
    whole_cpu = statistics.median(c for _, c in rows["whole"])
    for name, values in rows.items():
        wall, cpu = statistics.median(w for w, _ in values), statistics.median(c for _, c in values)
        print(f"| {name} | {wall:.2f} | {cpu:.2f} | {cpu / n * 1e6:.2f} | {cpu / wall:.2f} | {wall / whole_wall:.2f} | "
              f"{cpu / whole_cpu:.2f} |")


if __name__ == "__main__":
    main()
