"""Cost of certified bounds (statistics.certify) against the plain run, on the shared mesh pairs.

    python bench/bench_certify.py                       # every pair, both directions, 200k samples
    python bench/bench_certify.py --pairs fandisk.obj:fandisk-20pct.obj --epsilon 1e-4

For each pair: the plain run (samples only, plus the one-pass bound from the source's vertices) and the
certified run, timed as the pipeline times them (``timings.distances`` and ``timings.certify``), each in
its own process after a warm-up run (numba's cache loaded); the sampled max, the bounds, the gap in units
of the diagonal and the exact distances the refinement measured. ``--cgal``: CGAL's
``Polygon_mesh_processing::bounded_error_Hausdorff_distance`` on the same pairs and bound, by a small C++
program (bench/cgal_bounded_hausdorff.cpp) compiled here against Debian's libcgal-dev (GPL: bench only);
``--sacht-jacobson``: Sacht and Jacobson's cascading upper bounds (their package, ``cascading-upper-bounds``).
Figures: bench/README.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PAIRS = ["fandisk.obj:fandisk-20pct.obj", "stanford-bunny.obj:bunny-10pct.obj", "ogre.obj:ogre.obj@noisy",
         "spot.obj:spot.obj@noisy", "rocker-arm.obj:rocker-arm.obj@noisy"]


def noisy(path: Path, out: Path, fraction: float = 1e-3) -> Path:
    """A copy of the mesh with its vertices moved by Gaussian noise of ``fraction`` of the diagonal (seed 0)."""
    import numpy as np
    import trimesh

    mesh = trimesh.load(path, process=False, force="mesh")
    rng = np.random.default_rng(0)
    scale = fraction * float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    mesh.vertices = mesh.vertices + rng.normal(scale=scale, size=mesh.vertices.shape)
    mesh.export(out)
    return out


def one_run(reference: str, actual: str, certify: bool, epsilon: float, count: int, out: str) -> dict:
    code = (
        "import json, sys\n"
        "from services.pipeline import run_comparison\nfrom services.presets import resolve\n"
        f"p = resolve('symmetric', {{'distance': {{'signed': False}}, 'sampling': {{'count': {count}}}, "
        f"'statistics': {{'certify': {certify}, 'certify_epsilon': {epsilon}}}, "
        "'export': {'formats': [], 'samples': False}})\n"
        f"run_comparison({reference!r}, {actual!r}, p, {out!r} + '/warm')\n"
        "import time\ncpu = time.process_time()\n"
        f"s = run_comparison({reference!r}, {actual!r}, p, {out!r})\n"
        "cpu = time.process_time() - cpu\n"
        "print(json.dumps({'timings': s['timings'], 'scale': s['scale'], 'cpu': cpu, 'directions': {n: {'max': d['max'], "
        "'bounds': d['bounds']} for n, d in s['directions'].items()}}))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


CGAL_SOURCE = REPO / "bench" / "cgal_bounded_hausdorff.cpp"
CGAL_HEADER = Path("/usr/include/CGAL/Polygon_mesh_processing/distance.h")


def cgal_program(work: Path) -> Path | None:
    """The CGAL program compiled into ``work`` (once per source version), or None without Debian's libcgal-dev.

    CGAL's Polygon Mesh Processing is GPL: the program is built here for the bench, never shipped or imported.
    """
    import hashlib

    if not CGAL_HEADER.exists():
        print("CGAL rows left out: no libcgal-dev (apt-get install libcgal-dev)", file=sys.stderr)
        return None
    binary = work / f"cgal-{hashlib.sha256(CGAL_SOURCE.read_bytes()).hexdigest()[:12]}"
    if not binary.exists():
        subprocess.run(["g++", "-O2", "-DNDEBUG", "-std=c++17", str(CGAL_SOURCE), "-o", str(binary), "-lgmp",
                        "-lmpfr"], check=True)
    return binary


def cgal_run(binary: Path, reference: Path, actual: Path, bound: float) -> dict:
    done = subprocess.run([str(binary), str(reference), str(actual), repr(bound)], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def sacht_jacobson(reference: Path, actual: Path, bound: float) -> dict:
    """Sacht and Jacobson's cascading upper bounds (``cascading-upper-bounds`` on PyPI, their code, MPL 2.0) in
    both directions at the absolute ``bound`` on the gap, on the meshes as Abstand loads them."""
    import time

    import numpy as np
    from cascading_upper_bounds import pompeiu_hausdorff

    from services.surface.load import load_surface

    ref, act = load_surface(reference), load_surface(actual)

    def arrays(s):
        return np.ascontiguousarray(s.vertices, dtype=np.float64), np.ascontiguousarray(s.faces, dtype=np.int32)

    out = {}
    for name, (a, b) in {"actual_to_reference": (act, ref), "reference_to_actual": (ref, act)}.items():
        clock, cpu = time.perf_counter(), time.process_time()
        lower, upper, *_ = pompeiu_hausdorff(*arrays(a), *arrays(b), bound, 1e6, False)
        out[name] = {"lower": lower, "upper": upper, "seconds": time.perf_counter() - clock,
                     "cpu": time.process_time() - cpu}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--meshes", default=os.environ.get("ABSTAND_SHARED_MESHES", REPO.parent / "shared/data/meshes"))
    parser.add_argument("--pairs", default=",".join(PAIRS))
    parser.add_argument("--epsilon", type=float, default=1e-4)
    parser.add_argument("--samples", type=int, default=200_000)
    parser.add_argument("--work", default="/tmp/abstand-bench-certify")
    parser.add_argument("--cgal", action="store_true",
                        help="also CGAL's bounded_error_Hausdorff_distance at the same bound (needs libcgal-dev, g++)")
    parser.add_argument("--sacht-jacobson", action="store_true",
                        help="also Sacht and Jacobson's cascading upper bounds (pip: cascading-upper-bounds)")
    args = parser.parse_args()
    meshes, work = Path(args.meshes), Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    binary = cgal_program(work) if args.cgal else None
    beside = []
    print("| pair | direction | sampled max / diag | plain bounds / diag | certified bounds / diag | gap / diag "
          "| refined points | distances s | plain bound s | certify s | load |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for pair in args.pairs.split(","):
        left, right = pair.split(":")
        reference = meshes / left
        actual = noisy(meshes / right.split("@")[0], work / f"noisy-{right.split('@')[0]}") \
            if right.endswith("@noisy") else meshes / right
        plain = one_run(str(reference), str(actual), False, args.epsilon, args.samples, str(work / "plain"))
        cert = one_run(str(reference), str(actual), True, args.epsilon, args.samples, str(work / "cert"))
        diag = cert["scale"]["diagonal"]
        for name, d in cert["directions"].items():
            p, b = plain["directions"][name]["bounds"], d["bounds"]
            print(f"| {left} vs {actual.name} | {name} | {d['max'] / diag:.6f} "
                  f"| [{p['max']['lower'] / diag:.6f}, {p['max']['upper'] / diag:.6f}] "
                  f"| [{b['max']['lower'] / diag:.6f}, {b['max']['upper'] / diag:.6f}] | {b['gap'] / diag:.1e} "
                  f"| {b['measured']:,} | {cert['timings']['distances']:.2f} | {plain['timings']['certify']:.2f} "
                  f"| {cert['timings']['certify']:.2f} | {os.getloadavg()[0]:.1f} |", flush=True)
        if binary is not None or args.sacht_jacobson:  # right after ours, under the same load
            bound = args.epsilon * diag
            beside.append((left, actual.name, diag, cert, cert["cpu"],
                           cgal_run(binary, reference, actual, bound) if binary is not None else None,
                           sacht_jacobson(reference, actual, bound) if args.sacht_jacobson else None,
                           os.getloadavg()[0]))
    if beside:
        print("\nThe same bound on the gap, epsilon "
              f"{args.epsilon:g} of the diagonal, by other methods: Sacht and Jacobson's cascading upper bounds "
              "(S&J: lower and upper bound, one thread) and CGAL's bounded_error_Hausdorff_distance (sequential; its "
              "value is its lower bound, the distance lies within the bound above it). Ours: the certified run "
              "above, both directions in one time; its CPU time is the whole certified run's (all threads; loading, "
              "sampling and distances included: more than the certification's own).\n")
        print("| pair | direction | certified bounds / diag | certify s (both) | certified run CPU s "
              "| S&J bounds / diag | S&J s | S&J CPU s | CGAL value / diag | CGAL s | CGAL CPU s | load |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for left, name, diag, cert, run_cpu, cgal, sj, at in beside:
            for direction, d in cert["directions"].items():
                b = d["bounds"]
                theirs = (f"[{sj[direction]['lower'] / diag:.6f}, {sj[direction]['upper'] / diag:.6f}] "
                          f"| {sj[direction]['seconds']:.2f} | {sj[direction]['cpu']:.2f}") if sj else "| |"
                other = (f"{cgal[direction]['value'] / diag:.6f} | {cgal[direction]['seconds']:.2f} "
                         f"| {cgal[direction]['cpu']:.2f}") if cgal else "| |"
                print(f"| {left} vs {name} | {direction} | [{b['max']['lower'] / diag:.6f}, "
                      f"{b['max']['upper'] / diag:.6f}] | {cert['timings']['certify']:.2f} | {run_cpu:.2f} "
                      f"| {theirs} | {other} "
                      f"| {at:.1f} |")


if __name__ == "__main__":
    main()
