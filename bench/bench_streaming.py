"""Streamed scans: throughput (points/s from file to summary) and peak resident memory (issue 13).

Generates, in a scratch folder (default: a new one in /tmp, deleted afterwards unless --keep), a torus
nominal of about --faces triangles (binary PLY) and a scan of --points points of it (NPY float64, or binary
PLY float32 with --format ply) pushed off the surface by a normal-distributed offset, both chunk by
chunk; then runs one streamed comparison in a fresh subprocess (the asymmetric preset with its exports,
every point a sample: ``sampling.include_vertices``, ``streaming.enabled`` true) and reports the
child's timings, throughput and peak RSS (``VmHWM`` of the child: its own high-water mark).

With ``--regions N`` the nominal's faces carry a PLY face property ``region`` (N sectors around the torus's
axis) and the run is made ``--rounds`` times with the summary's regions and without (``regions: false``),
interleaved, one row per run with the run's CPU seconds (all threads) and the load average at its start and end.

    PYTHONPATH=$PWD python bench/bench_streaming.py --points 20000000                 # CI-friendly
    PYTHONPATH=$PWD nice -n 10 python bench/bench_streaming.py --points 100000000     # 2.4 GB scan
    PYTHONPATH=$PWD nice -n 10 python bench/bench_streaming.py --points 20000000 --regions 24 --rounds 2

Results: bench/README.md, section "Streaming".
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MAJOR, MINOR, NOISE = 1.0, 0.3, 0.002
CHUNK = 2_000_000


def torus_mesh(path: Path, faces: int, regions: int = 0) -> int:
    """A torus of about ``faces`` triangles (u around the axis, v around the tube) as binary PLY, with a face
    property ``region`` (``regions`` sectors around the axis) where ``regions`` > 0; returns faces."""
    nv = max(3, int(round(math.sqrt(faces / 2 / 2))))  # nu = 2 nv: roughly square cells
    nu = max(3, int(round(faces / 2 / nv)))
    u, v = np.meshgrid(np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv, indexing="ij")
    vertices = np.stack([(MAJOR + MINOR * np.cos(v)) * np.cos(u), (MAJOR + MINOR * np.cos(v)) * np.sin(u),
                         MINOR * np.sin(v)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    c, d = ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\nproperty double x\n"
              f"property double y\nproperty double z\nelement face {len(tris)}\n"
              "property list uchar int vertex_indices\n" + ("property int region\n" if regions else "")
              + "end_header\n")
    rows = np.empty(len(tris), dtype=[("n", "u1"), ("i", "<i4", (3,))] + ([("r", "<i4")] if regions else []))
    rows["n"], rows["i"] = 3, tris
    if regions:  # the cell's u index, from the triangle's first corner (a = i * nv + j)
        rows["r"] = (tris[:, 0] // nv) * regions // nu
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(vertices.astype("<f8").tobytes())
        f.write(rows.tobytes())
    return len(tris)


def scan_chunks(points: int, seed: int = 1):
    """Points near the torus (uniform in its parameters), offset along the normal by N(0, NOISE)."""
    rng = np.random.default_rng(seed)
    for start in range(0, points, CHUNK):
        n = min(CHUNK, points - start)
        u, v = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, 2 * np.pi, n)
        r = MINOR + rng.normal(0, NOISE, n)
        yield np.stack([(MAJOR + r * np.cos(v)) * np.cos(u), (MAJOR + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1)


def write_scan(path: Path, points: int, fmt: str) -> None:
    with open(path, "wb") as f:
        if fmt == "npy":
            np.lib.format.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (points, 3)})
        else:
            f.write((f"ply\nformat binary_little_endian 1.0\nelement vertex {points}\nproperty float x\n"
                     "property float y\nproperty float z\nend_header\n").encode())
        for block in scan_chunks(points):
            f.write(block.astype("<f8" if fmt == "npy" else "<f4").tobytes())


def child(reference: str, actual: str, out: str, points: int, chunk: int, regions: bool) -> None:
    """The measured run, in a process of its own."""
    from services.presets import resolve
    from services.streaming import compare

    # every point a sample: include_vertices takes all of a cloud's points (sampling.count is held to
    # ABSTAND_MAX_SAMPLES, a limit of the in-memory samples' size)
    preset = resolve("asymmetric", {"sampling": {"include_vertices": True},
                                    "streaming": {"enabled": True, "chunk_size": chunk}, "regions": regions})
    clock, cpu = time.perf_counter(), time.process_time()
    summary = compare(reference, actual, preset, out)
    wall, cpu = time.perf_counter() - clock, time.process_time() - cpu
    status = Path("/proc/self/status").read_text()
    peak = int(next(line for line in status.splitlines() if line.startswith("VmHWM:")).split()[1]) * 1024
    d = summary["directions"]["actual_to_reference"]
    print(json.dumps({"wall": wall, "cpu": cpu, "peak_rss": peak, "timings": summary["timings"], "streaming": summary["streaming"],
                      "count": d["count"], "mean": d["mean"], "p90": d["p90"], "max": d["max"],
                      "regions": None if summary["regions"] is None else len(summary["regions"]),
                      "exports": [a["name"] for a in summary["artifacts"]]}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20_000_000)
    parser.add_argument("--faces", type=int, default=1_000_000)
    parser.add_argument("--format", choices=("npy", "ply"), default="npy")
    parser.add_argument("--chunk", type=int, default=1_000_000)
    parser.add_argument("--dir", type=Path, default=None, help="scratch folder (default: a new one in /tmp)")
    parser.add_argument("--keep", action="store_true", help="keep the generated files (and use a kept scan again)")
    parser.add_argument("--regions", type=int, default=0, help="regions of the nominal (a PLY face property); "
                        "runs with and without the summary's regions, interleaved")
    parser.add_argument("--rounds", type=int, default=1, help="with --regions: rounds of the two runs")
    parser.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        reference, actual, out, points, chunk, regions = args.child
        child(reference, actual, out, int(points), int(chunk), regions == "true")
        return
    folder = args.dir or Path(tempfile.mkdtemp(prefix="abstand-stream-"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        clock = time.perf_counter()
        faces = torus_mesh(folder / "nominal.ply", args.faces, args.regions)
        scan = folder / f"scan.{args.format}"
        if not (args.keep and scan.exists()):  # a kept scan of a run before is used again
            write_scan(scan, args.points, args.format)
        made = time.perf_counter() - clock
        print(f"generated {faces:,} faces and {args.points:,} points ({scan.stat().st_size / 1e9:.2f} GB) in "
              f"{made:.0f} s", file=sys.stderr)
        peers = [True, False] * args.rounds if args.regions else [False]
        for regions in peers:
            load = os.getloadavg()[0]
            run = subprocess.run([sys.executable, __file__, "--child", str(folder / "nominal.ply"), str(scan),
                                  str(folder / "out"), str(args.points), str(args.chunk), str(regions).lower()],
                                 stdout=subprocess.PIPE, text=True)
            if run.returncode:
                raise SystemExit(f"the streamed run failed (exit {run.returncode}); its stderr is above")
            result = json.loads(run.stdout.strip().splitlines()[-1])
            t = result["timings"]
            print(f"| {args.points:,} | {args.format} | {scan.stat().st_size / 1e9:.2f} | {faces:,} | "
                  f"{result['regions'] or '-'} | {args.chunk:,} | {t['total']:.1f} | "
                  f"{args.points / t['total'] / 1e6:.2f} | {t['reading']:.1f} | "
                  f"{t['distances'] - t['reading']:.1f} | {t['statistics']:.1f} | {t.get('exporting', 0):.1f} | "
                  f"{result['peak_rss'] / 2**30:.2f} | {result['cpu']:.1f} | {load:.1f}-{os.getloadavg()[0]:.1f} |",
                  flush=True)
            print(json.dumps(result, indent=1), file=sys.stderr)
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
