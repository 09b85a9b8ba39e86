"""Alignment measured: exact copies from any pose, partial noisy scans beside Open3D, a 1M-point scan.

    PYTHONPATH=. python bench/bench_alignment.py                       # everything (needs the shared meshes)
    PYTHONPATH=. python bench/bench_alignment.py --only exact --poses 40
    PYTHONPATH=. python bench/bench_alignment.py --only scans --cases 5
    PYTHONPATH=. python bench/bench_alignment.py --only large

- exact: each shared mesh moved by ``--poses`` random rigid motions (a rotation up to 180 degrees about a
  uniformly random axis, a translation up to one diagonal), aligned with ``initial = global``; success is
  translation error < 1e-6 of the diagonal and rotation error < 1e-4 degrees.
- scans: partial noisy scans (40% of the surface cut away, noise 1e-3 of the diagonal per axis, 2%
  outliers up to 5% of it, 100k points) moved by a random pose; both methods start from the same pose (the
  truth perturbed by ``--start-deg`` degrees about a random axis and ``--start-shift`` diagonals). Abstand:
  ``best_fit`` with ``trim = 0.1``, once with ``trim_mode = fixed`` and once ``adaptive``. Open3D: ``registration_icp`` point-to-plane with a Tukey kernel
  (k = 2% of the diagonal, the residual scale of such a start: k = 3 noise stops every correspondence
  there) against 200k points sampled on the nominal with its normals (the sampling not timed),
  correspondences up to 5% of the diagonal, 100 iterations at most, relative fitness and RMSE 1e-9. Both on
  the same threads (OMP_NUM_THREADS and NUMBA_NUM_THREADS as set). Errors at the scan's centroid.
- large: a 1M-point scan of ogre.obj (124k faces) aligned with ``scan-to-cad``'s alignment (``initial =
  global``; ``--trim-mode`` overrides its ``trim_mode``), against the time of the comparison's distances for
  the same 1M points. ``--baseline DIR``: another checkout's ``services/alignment`` beside this tree's, the
  two alternated run by run in one process (before and after a change, under the same load).

Each table row ends in the 1-minute load average when it was printed (``os.getloadavg``); the large case also
gives the alignment's CPU time (all its threads: ``time.process_time``), which a busy machine inflates less.

Figures are medians; the machine's load shows in the times (bench/README.md says how they were taken).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.alignment.align import align, moved  # noqa: E402
from services.alignment.kernels import warm_up as warm_up_alignment  # noqa: E402
from services.alignment.rigid import apply, pose, rotation_matrix, rotation_vector  # noqa: E402
from services.distance.engine import surface_distances  # noqa: E402
from services.distance.index import IndexCache  # noqa: E402
from services.presets import resolve  # noqa: E402
from services.surface.load import Surface, load_surface  # noqa: E402
from tests.conftest import shared_meshes_dir  # noqa: E402
from tests.core.scans import partial_scan, random_pose  # noqa: E402

OPEN3D = "Open3D point-to-plane ICP, Tukey"
MESHES = ["fandisk.obj", "stanford-bunny.obj", "ogre.obj", "rocker-arm.obj", "spot.obj"]


def errors(found, truth, at, diagonal):
    error = found @ np.linalg.inv(truth)
    shift = apply(error, at[None])[0] - at
    return float(np.linalg.norm(shift)) / diagonal, math.degrees(float(np.linalg.norm(rotation_vector(error[:3, :3]))))


def load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def settings(**alignment):
    return resolve("asymmetric", {"alignment": alignment}).alignment


def exact(poses: int, meshes: list[str]) -> None:
    print(f"\n## exact copies, initial = global, {poses} random poses per mesh\n")
    print("| mesh | faces | success | median translation error / diagonal | median rotation error (deg) | "
          "worst translation | worst rotation | median time (s) | load |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name in meshes:
        reference = load_surface(shared_meshes_dir() / name)
        rng = np.random.default_rng(sum(map(ord, name)) + 1000)
        cache = IndexCache()
        centre = reference.vertices.mean(axis=0)
        rows = []
        for _ in range(poses):
            truth = random_pose(reference.diagonal, rng)
            clock = time.perf_counter()
            _, block = align(reference, moved(reference, np.linalg.inv(truth)), settings(mode="best_fit", initial="global"),
                             index=cache)
            seconds = time.perf_counter() - clock
            rows.append((*errors(np.array(block["transform"]), truth, centre, reference.diagonal), seconds))
        a = np.array(rows)
        good = int(((a[:, 0] < 1e-6) & (a[:, 1] < 1e-4)).sum())
        print(f"| {name} | {len(reference.faces):,} | {good}/{poses} | {np.median(a[:, 0]):.1e} | {np.median(a[:, 1]):.1e} | "
              f"{a[:, 0].max():.1e} | {a[:, 1].max():.1e} | {np.median(a[:, 2]):.2f} | {load()} |", flush=True)


def open3d_icp(points, reference, start, noise, diagonal):
    import open3d as o3d

    reg = o3d.pipelines.registration
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(reference.vertices)),
                                     o3d.utility.Vector3iVector(np.array(reference.faces, dtype=np.int32)))
    mesh.compute_triangle_normals()
    target = mesh.sample_points_uniformly(200_000, use_triangle_normal=True)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points)))
    clock = time.perf_counter()
    result = reg.registration_icp(source, target, 0.05 * diagonal, start,
                                  reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=0.02 * diagonal)),
                                  reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=100))
    return np.asarray(result.transformation), time.perf_counter() - clock


def scans(cases: int, start_deg: float, start_shift: float, meshes: list[str]) -> None:
    print(f"\n## partial noisy scans, {cases} per mesh, the same start pose for both ({start_deg} degrees, "
          f"{start_shift} diagonals off; medians)\n")
    print("| mesh | method | translation error / noise | rotation error (deg) | mean kept abs(d) / expected | time (s) | "
          "load |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    methods = {"abstand best_fit (trim 0.1, fixed)": "fixed", "abstand best_fit (trim 0.1, adaptive)": "adaptive"}
    for name in meshes:
        reference = load_surface(shared_meshes_dir() / name)
        diagonal = reference.diagonal
        noise = 1e-3 * diagonal
        expected = noise * math.sqrt(2 / math.pi)
        rng = np.random.default_rng(sum(map(ord, name)) + 2000)
        rows: dict[str, list] = {label: [] for label in [*methods, OPEN3D]}
        for _ in range(cases):
            points, inlier = partial_scan(reference.vertices, reference.faces, count=100_000, missing=0.4, noise=noise,
                                          outliers=0.02, reach=0.05 * diagonal, rng=rng)
            truth = random_pose(diagonal, rng)
            scan_points = apply(np.linalg.inv(truth), points)
            axis = rng.normal(size=3)
            nudge = pose(rotation_matrix(axis / np.linalg.norm(axis) * math.radians(start_deg)),
                         rng.normal(size=3) / math.sqrt(3) * start_shift * diagonal)
            start = nudge @ truth
            at = points[inlier].mean(axis=0)
            scan = Surface("scan", scan_points, None, np.zeros_like(scan_points), {})
            found = {}
            for label, mode in methods.items():
                chosen = settings(mode="best_fit", trim=0.1, trim_mode=mode, transform=start.tolist())
                clock = time.perf_counter()
                _, block = align(reference, scan, chosen, index=IndexCache())
                found[label] = (np.array(block["transform"]), time.perf_counter() - clock)
            found[OPEN3D] = open3d_icp(scan_points, reference, start, noise, diagonal)
            for label, (transform, took) in found.items():
                shift, turn = errors(transform, truth, at, diagonal)
                d = surface_distances(apply(transform, scan_points[inlier]), reference.vertices,
                                      reference.faces).distance
                rows[label].append((shift * diagonal / noise, turn, np.abs(d).mean() / expected, took))
        for label, figures in rows.items():
            m = np.median(np.array(figures), axis=0)
            print(f"| {name} | {label} | {m[0]:.3f} | {m[1]:.4f} | {m[2]:.3f} | {m[3]:.2f} | {load()} |", flush=True)


def baseline_align(checkout: Path):
    """``align`` of another checkout's ``services/alignment`` (align, fit, initial: the modules a change to the
    fit touches), loaded beside this one's as the package ``baseline_alignment``; the rest is this tree's."""
    import importlib.util
    import types

    package = types.ModuleType("baseline_alignment")
    package.__path__ = []
    sys.modules["baseline_alignment"] = package
    for name in ("fit", "initial", "align"):  # each after those it imports
        source = (checkout / "services" / "alignment" / f"{name}.py").read_text()
        for other in ("fit", "initial"):
            source = source.replace(f"services.alignment.{other} import", f"baseline_alignment.{other} import")
        spec = importlib.util.spec_from_loader(f"baseline_alignment.{name}", loader=None)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        exec(compile(source, str(checkout / "services" / "alignment" / f"{name}.py"), "exec"), module.__dict__)
    return sys.modules["baseline_alignment.align"].align


def large(repeats: int, trim_mode: str | None, baseline: Path | None = None) -> None:
    reference = load_surface(shared_meshes_dir() / "ogre.obj")
    diagonal = reference.diagonal
    rng = np.random.default_rng(3000)
    points, _ = partial_scan(reference.vertices, reference.faces, count=1_000_000, missing=0.4, noise=1e-3 * diagonal,
                             outliers=0.02, reach=0.05 * diagonal, rng=rng)
    truth = random_pose(diagonal, rng)
    scan_points = apply(np.linalg.inv(truth), points)
    cache = IndexCache()
    cache.tree(reference.vertices, reference.faces, False)  # built once, as the comparison's would be
    scan = Surface("scan", scan_points, None, np.zeros_like(scan_points), {})
    chosen = resolve("scan-to-cad", {"alignment": {"trim_mode": trim_mode}} if trim_mode else None).alignment
    print(f"\n## 1M-point scan against ogre.obj (124k faces), scan-to-cad (initial = global, trim {chosen.trim}, "
          f"trim_mode {chosen.trim_mode})\n")
    codes = {"this tree": align}
    if baseline is not None:
        codes["baseline"] = baseline_align(baseline)
        for code in codes.values():  # a first run each outside the clock (imports, numba's cache)
            code(reference, scan, chosen, index=cache)
    print("| code | run | alignment (s) | alignment CPU (s) | iterations | converged | distances (s) | ratio | "
          "translation error / noise | rotation error (deg) | load |")
    print("| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |")
    ratios: dict[str, list] = {name: [] for name in codes}
    for run in range(repeats):  # alternately, so that a change of the machine's load touches both alike
        for name in (list(codes) if run % 2 == 0 else list(codes)[::-1]):
            clock, cpu = time.perf_counter(), time.process_time()
            _, block = codes[name](reference, scan, chosen, index=cache)
            aligned, cpu = time.perf_counter() - clock, time.process_time() - cpu
            moved_points = apply(np.array(block["transform"]), scan_points)
            clock = time.perf_counter()
            surface_distances(moved_points, reference.vertices, reference.faces, index=cache)
            distances = time.perf_counter() - clock
            ratios[name].append((aligned, distances, aligned / distances, cpu))
            shift, turn = errors(np.array(block["transform"]), truth, points.mean(axis=0), diagonal)
            print(f"| {name} | {run + 1} | {aligned:.2f} | {cpu:.2f} | {block['iterations']} | {block['converged']} | {distances:.2f} | "
                  f"{aligned / distances:.1f} | {shift * diagonal / (1e-3 * diagonal):.4f} | {turn:.5f} | {load()} |",
                  flush=True)
    for name, rows in ratios.items():
        a = np.median(np.array(rows), axis=0)
        print(f"\n{name}: median alignment {a[0]:.2f} s (CPU {a[3]:.2f} s), distances {a[1]:.2f} s, ratio {a[2]:.1f}",
              end="")
        if name != "this tree":  # each run's pair ran one right after the other
            mine, theirs = np.array(ratios["this tree"]), np.array(rows)
            print(f"; this tree's over the baseline's, run by run (median): alignment {np.median(mine[:, 0] / theirs[:, 0]):.2f}, "
                  f"its CPU time {np.median(mine[:, 3] / theirs[:, 3]):.2f}", end="")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", choices=["exact", "scans", "large"])
    parser.add_argument("--poses", type=int, default=40)
    parser.add_argument("--meshes", default=",".join(MESHES), help="comma-separated shared meshes (exact, scans)")
    parser.add_argument("--cases", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3, help="runs of the 1M-point case (large)")
    parser.add_argument("--start-deg", type=float, default=5.0)
    parser.add_argument("--start-shift", type=float, default=0.02)
    parser.add_argument("--trim-mode", choices=["fixed", "adaptive"], help="large: override scan-to-cad's")
    parser.add_argument("--baseline", type=Path, help="large: also another checkout's alignment, alternated with "
                        "this tree's in the same process (e.g. the main checkout: before and after a change)")
    args = parser.parse_args()
    surface_distances(np.zeros((1, 3)), np.eye(3), np.array([[0, 1, 2]]))  # compile / load the kernels first
    warm_up_alignment()
    if args.only in (None, "exact"):
        exact(args.poses, args.meshes.split(","))
    if args.only in (None, "scans"):
        scans(args.cases, args.start_deg, args.start_shift, args.meshes.split(","))
    if args.only in (None, "large"):
        large(args.repeats, args.trim_mode, args.baseline)


if __name__ == "__main__":
    main()
