"""Reading meshes: Abstand's readers beside Open3D's ``read_triangle_mesh`` and trimesh, per format (issue 13).

Each shared mesh (``/work/shared/data/meshes``) and a 1.6M-face height field (an 895 x 895 grid of a
wavy surface, 1,598,472 faces) is written once by trimesh as OBJ (no normals), binary PLY, binary STL and
ASCII OFF into a temporary folder; then every reader reads every file ``--repeats`` times, interleaved
(reader order rotated each round). Timed: ``services.surface.load.load_surface`` (with every check and
repair it does, no cache), ``open3d.io.read_triangle_mesh``, ``trimesh.load(path, force="mesh")``
(trimesh's default processing: it merges duplicate vertices, as Abstand's STL reader does). Medians, s; a
sample of a small file is the mean of as many loads in a row as take ``--min-sample`` seconds (default
0.02), so that a file read in a millisecond is not judged by three single loads on a shared machine.

    PYTHONPATH=$PWD python bench/bench_loading.py --repeats 3
    PYTHONPATH=$PWD python bench/bench_loading.py --repeats 5 --meshes "height field" --formats ply,stl
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
MESHES = Path(os.environ.get("ABSTAND_SHARED_MESHES", REPO.parent / "shared" / "data" / "meshes"))
FORMATS = ("obj", "ply", "stl", "off")


def height_field(n: int = 895):
    """An n x n grid of z = 0.05 sin(7x) cos(5y) on the unit square: 2 (n - 1)^2 faces."""
    import trimesh

    u = np.linspace(0.0, 1.0, n)
    x, y = np.meshgrid(u, u, indexing="ij")
    vertices = np.column_stack([x.ravel(), y.ravel(), (0.05 * np.sin(7 * x) * np.cos(5 * y)).ravel()])
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    a, b, c, d = i.ravel(), i.ravel() + n, i.ravel() + n + 1, i.ravel() + 1
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return trimesh.Trimesh(vertices, faces, process=False)


def write_inputs(folder: Path, only: str | None = None,
                 formats: tuple[str, ...] = FORMATS) -> list[tuple[str, int, dict[str, Path]]]:
    """Every mesh (or those whose name holds ``only``) written in each of ``formats``."""
    import trimesh

    meshes = [(p.stem, lambda p=p: trimesh.load(p, force="mesh", process=False)) for p in sorted(MESHES.glob("*.obj"))]
    meshes.append(("height field 1.6M", height_field))
    out = []
    for name, make in meshes:
        if only is not None and only not in name:
            continue
        mesh, paths = make(), {}
        for fmt in formats:
            path = folder / f"{name.replace(' ', '_')}.{fmt}"
            if fmt == "obj":
                mesh.export(path, file_type="obj", include_normals=False, include_texture=False)
            else:
                mesh.export(path, file_type=fmt)
            paths[fmt] = path
        out.append((name, len(mesh.faces), paths))
    return out


def readers():
    import open3d as o3d
    import trimesh

    from services.surface.load import load_surface

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return {"abstand": lambda p: load_surface(p),
            "open3d": lambda p: o3d.io.read_triangle_mesh(str(p)),
            "trimesh": lambda p: trimesh.load(p, force="mesh")}


def _sample(read, path: Path, least: float) -> float:
    """Seconds per load of ``path``: the mean of as many loads in a row as take ``least`` seconds."""
    count, clock = 0, time.perf_counter()
    while True:
        read(path)
        count += 1
        elapsed = time.perf_counter() - clock
        if elapsed >= least:
            return elapsed / count


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--meshes", help="only the meshes whose name holds this text (e.g. 'height field')")
    parser.add_argument("--formats", default=",".join(FORMATS), help="comma-separated, of " + ", ".join(FORMATS))
    parser.add_argument("--min-sample", type=float, default=0.02,
                        help="seconds of loads in a row per sample (their mean is the sample)")
    args = parser.parse_args(argv)
    funcs = readers()
    with tempfile.TemporaryDirectory(prefix="abstand-bench-loading-") as tmp:
        inputs = write_inputs(Path(tmp), args.meshes, tuple(args.formats.split(",")))
        print(f"load average at the start {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        for fn in funcs.values():  # untimed: imports and first-call costs
            fn(next(iter(inputs[0][2].values())))
        times: dict[tuple[str, str, str], list[float]] = {}
        names = list(funcs)
        for r in range(args.repeats):
            order = names[r % len(names):] + names[:r % len(names)]
            for name, _, paths in inputs:
                for fmt, path in paths.items():
                    for reader in order:
                        times.setdefault((name, fmt, reader), []).append(
                            _sample(funcs[reader], path, args.min_sample))
        print(f"load average at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())}; medians of {args.repeats}\n")
        print("| mesh | faces | format | MB | abstand s | open3d s | trimesh s | abstand / open3d | abstand / trimesh |")
        print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
        for name, faces, paths in inputs:
            for fmt, path in paths.items():
                m = {reader: statistics.median(times[(name, fmt, reader)]) for reader in names}
                print(f"| {name} | {faces:,} | {fmt} | {path.stat().st_size / 1e6:.1f} | {m['abstand']:.4f} | "
                      f"{m['open3d']:.4f} | {m['trimesh']:.4f} | {m['abstand'] / m['open3d']:.2f} | "
                      f"{m['abstand'] / m['trimesh']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
