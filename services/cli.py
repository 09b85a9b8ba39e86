"""The ``abstand`` command line.

``abstand compare REFERENCE ACTUAL [--preset NAME|FILE] [--set KEY=VALUE ...] --out DIR``
runs one comparison on local files; ``abstand presets`` lists and shows presets; ``abstand api``,
``abstand worker`` and ``abstand serve`` start the job service.

Exit codes (``EXIT_CODES``): 0 done (a verdict PASS, or no verdict), 1 internal error (one line; the
traceback with ``--debug`` or ``ABSTAND_DEBUG=1``), 2 bad input or bad preset (one line on stderr),
3 a tolerance verdict FAIL, so that a QA line's script can gate on the exit code.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from services import __version__
from services.errors import AbstandInputError, MeshError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_FAIL = 0, 1, 2, 3
EXIT_CLOSED_PIPE = 141  # 128 + SIGPIPE: what a Unix tool whose reader went away ends with
EXIT_CODES = ("exit codes: 0 done (verdict PASS, or no verdict), 1 internal error, 2 bad input or preset, "
              "3 verdict FAIL (tolerance preset)")
INPUT_FORMATS = ("inputs: meshes .obj .ply .stl .off .glb .gltf .3mf, CAD .step .stp .iges .igs (tessellated: "
                 "cad.deflection); the actual may also be a point cloud "
                 "(.ply without faces, .xyz/.txt, .pts, .npy, .e57, .las, .laz: pip install 'abstand[scanners]' "
                 "for E57, LAS/LAZ and 3MF); units: from the file where it says, else --set units.reference=mm")
SERVICE_EXTRA = "pip install 'abstand[service]'"
# what each service command imports first; a module of the extra missing later is caught as well
SERVICE_MODULES = {"api": ("fastapi", "uvicorn", "celery"), "serve": ("fastapi", "uvicorn", "celery"),
                   "worker": ("celery", "redis"), "index": ("sqlalchemy", "alembic")}
EXTRA_MODULES = {"celery", "kombu", "redis", "fastapi", "starlette", "uvicorn", "multipart", "python_multipart",
                 "boto3", "botocore", "prometheus_client", "httpx", "sqlalchemy", "alembic", "psycopg"}


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown where there is one worth showing (not None, False or []); epilogs kept as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or action.default is False or action.default == []:
            return action.help or ""
        return super()._get_help_string(action) or ""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="abstand", description="Exact distances between 3D surfaces.",
                                     epilog=EXIT_CODES, formatter_class=_HelpFormatter)
    parser.add_argument("--version", action="version", version=f"abstand {__version__}")
    debug_help = "print the traceback of an internal error (also: ABSTAND_DEBUG=1)"
    parser.add_argument("--debug", action="store_true", help=debug_help)
    # accepted after the command too; SUPPRESS keeps a subcommand from resetting the flag given before it
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug_help)
    commands = parser.add_subparsers(dest="command", required=True)

    def command(name: str, **kwargs) -> argparse.ArgumentParser:
        return commands.add_parser(name, parents=[common], formatter_class=_HelpFormatter, **kwargs)

    compare = command(
        "compare", help="compare two local files",
        description="Measure the distances from ACTUAL to REFERENCE (and back, with directions=both) and write "
                    "summary.json, the per-sample arrays and the preset's exports to --out.",
        epilog=f"{INPUT_FORMATS}\n{EXIT_CODES}\n"
               "example: abstand compare examples/flange.obj examples/flange-scan.ply --out out/demo")
    compare.add_argument("reference", type=Path, help="the reference (nominal) mesh")
    compare.add_argument("actual", type=Path, help="the actual mesh or point cloud")
    compare.add_argument("--preset", default="asymmetric",
                         help="a built-in preset name (abstand presets) or a JSON file")
    compare.add_argument("--set", dest="assignments", action="append", default=[], metavar="KEY=VALUE",
                         help="override one preset key, e.g. sampling.count=1000000 (repeatable)")
    compare.add_argument("--out", type=Path, required=True, help="output folder (created if missing)")
    compare.add_argument("--quiet", action="store_true", help="no progress bar and no summary on stdout")

    presets = command("presets", help="list built-in presets, or show one resolved")
    presets.add_argument("action", nargs="?", choices=["list", "show", "schema"], default="list",
                         help="list the built-ins, show one resolved, or print the preset JSON Schema")
    presets.add_argument("name", nargs="?", help="preset name or file (for show)")

    service = f"Needs the service extra: {SERVICE_EXTRA}"
    api = command("api", help="start the HTTP API",
                  description=f"The HTTP API (uvicorn); jobs go to Redis. {service}")
    api.add_argument("--host", default="127.0.0.1", help="address to listen on")
    api.add_argument("--port", type=int, default=8000, help="port to listen on")
    worker = command("worker", help="start a Celery worker",
                     description=f"A Celery worker on the Redis of ABSTAND_BROKER_URL. {service}")
    worker.add_argument("--concurrency", type=int, default=None,
                        help="worker processes (default: one per CPU)")
    serve = command("serve", help="API and an in-process worker on a laptop (no Redis)",
                    description=f"The API with a worker thread in one process, no Redis. {service}")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on")
    serve.add_argument("--port", type=int, default=8000, help="port to listen on")
    index = command("index", help="the results index: rebuild it from the store",
                    description="The results index (ABSTAND_DATABASE_URL; default: SQLite in the local store) is "
                                f"derived from the store. 'rebuild' recreates it from the manifests alone. {service}")
    index.add_argument("action", choices=["rebuild"], help="recreate every row from the store's records")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    debug = getattr(args, "debug", False) or os.environ.get("ABSTAND_DEBUG", "") not in ("", "0")
    _numba_cache_in_user_cache()
    try:
        code = _run(args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers, not at interpreter exit
        return code
    except AbstandInputError as exc:
        print(f"abstand: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("abstand: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _stdout_to_devnull()
        return EXIT_CLOSED_PIPE
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, not a traceback
        if debug:
            import traceback

            traceback.print_exc()
        problem = " ".join(str(exc).split()) or "no message"
        hint = "" if debug else " (run again with --debug or ABSTAND_DEBUG=1 for the traceback)"
        print(f"abstand: internal error: {type(exc).__name__}: {problem}{hint}; please report it", file=sys.stderr)
        return EXIT_INTERNAL


def _stdout_to_devnull() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush into a closed pipe is silent."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a file descriptor (captured in tests)
        pass


def user_cache_dir() -> Path:
    """Where a user's caches live for this program: ``~/.cache/abstand`` on Linux (``$XDG_CACHE_HOME``),
    ``~/Library/Caches/abstand`` on macOS, ``%LOCALAPPDATA%\\abstand\\Cache`` on Windows."""
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return base / "abstand" / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "abstand"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "abstand"


def _numba_cache_in_user_cache() -> None:
    """Keep compiled kernels in the user's cache, unless the user chose a place (``NUMBA_CACHE_DIR``).

    Without it numba writes beside the sources: inside site-packages for an installed package (often not
    writable, then nothing is kept and every run compiles again). numba reads the variable once, on import.
    """
    if "NUMBA_CACHE_DIR" not in os.environ and "numba" not in sys.modules:
        os.environ["NUMBA_CACHE_DIR"] = str(user_cache_dir() / "numba")


def _run(args: argparse.Namespace) -> int:
    if args.command == "compare":
        return _compare(args)
    if args.command == "presets":
        return _presets(args)
    _need_service_extra(args.command)
    try:
        if args.command == "api":
            from api.server import run_api

            run_api(args.host, args.port)
        elif args.command == "worker":
            from worker.app import run_worker

            run_worker(args.concurrency)
        elif args.command == "serve":
            from services.serve import run_serve

            run_serve(args.host, args.port)
        elif args.command == "index":
            _rebuild_index()
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] in EXTRA_MODULES:
            raise AbstandInputError(_missing_extra(args.command, exc.name or "")) from None
        raise
    return EXIT_OK


def _rebuild_index() -> None:
    """``abstand index rebuild``: every row again from the store (in one transaction), then the counts."""
    from sqlalchemy.exc import SQLAlchemyError

    from services.jobs.index.sync import rebuild
    from services.jobs.runtime import Runtime
    from services.jobs.settings import get_settings

    runtime = Runtime(get_settings())
    quiet = not sys.stderr.isatty()
    try:
        counts = rebuild(runtime.store, runtime.index, None if quiet else lambda line: print(line, file=sys.stderr))
    except SQLAlchemyError as exc:
        reason = " ".join(str(exc).split("(Background")[0].split())
        raise AbstandInputError(f"ABSTAND_DATABASE_URL: the index database cannot be used: {reason}") from None
    print(f"index rebuilt from {runtime.store.url}: {counts['jobs']} jobs of {counts['tenants']} tenants, "
          f"{counts['batches']} batches, {counts['webhooks']} webhook records")


def _missing_extra(command: str, module: str) -> str:
    return f"abstand {command} needs the service extra (module {module!r} is missing): {SERVICE_EXTRA}"


def _need_service_extra(command: str) -> None:
    """Refuse a service command in one line when the ``service`` extra is not installed."""
    import importlib.util

    for module in SERVICE_MODULES[command]:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise AbstandInputError(_missing_extra(command, module))


def _compare(args: argparse.Namespace) -> int:
    from services.pipeline import kernels_compiled
    from services.presets import parse_set, resolve
    from services.stages import COMPARISON_STAGES
    from services.streaming import compare

    if args.out.exists() and not args.out.is_dir():
        raise AbstandInputError(f"--out {args.out}: exists and is not a folder")
    overrides = parse_set(args.assignments)
    preset = resolve(args.preset, overrides)
    if preset.tolerance is not None and not _band_given(args.preset, overrides):
        t = preset.tolerance
        print(f"abstand: tolerance band [{t.lower:g}, {t.upper:g}] (input units), pass with {t.min_share:.0%} of "
              f"the samples in it: the default of preset {args.preset!r}; set yours with "
              "--set tolerance.lower=... --set tolerance.upper=...", file=sys.stderr)
    for path in (args.reference, args.actual):  # before a first run's compile, not after it
        if not path.exists():
            raise MeshError(path, "file not found")
    compiling = not args.quiet and sys.stderr.isatty() and kernels_compiled() is False
    if compiling:
        print(f"abstand: compiling the distance kernels once (the first run after an install or an upgrade); "
              f"later runs load them from {os.environ.get('NUMBA_CACHE_DIR', 'numba cache')}", file=sys.stderr)
    if args.quiet or not sys.stderr.isatty():
        summary = compare(args.reference, args.actual, preset, args.out)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("{task.description:<11}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                      TimeElapsedColumn(), transient=True) as bar:
            # a first run compiles before its first stage: a pulsing row until that starts
            compile_task = bar.add_task("compiling", total=None) if compiling else None
            tasks = {name: bar.add_task(name, total=1.0, visible=False) for name in COMPARISON_STAGES}

            def progress(stage: str, fraction: float) -> None:
                if compile_task is not None:
                    bar.update(compile_task, visible=False)
                bar.update(tasks[stage], completed=fraction, visible=True)

            summary = compare(args.reference, args.actual, preset, args.out, progress)
    code = EXIT_FAIL if "verdict" in summary and not summary["verdict"]["pass"] else EXIT_OK
    if not args.quiet:
        try:
            print(format_summary(summary, args.out), flush=True)
        except BrokenPipeError:  # the reader went away: the results are written, the verdict still counts
            _stdout_to_devnull()
    return code


def _band_given(preset: str, overrides: dict) -> bool:
    """Whether the user chose the tolerance band: by --set, or in a preset file of their own."""
    from services.presets import builtin_names, load_file

    band = overrides.get("tolerance")
    if isinstance(band, dict) and ("lower" in band or "upper" in band):
        return True
    return preset not in builtin_names() and "tolerance" in load_file(preset)


def format_summary(summary: dict, out_dir: Path) -> str:
    """A short human-readable account of a summary."""
    lines = []
    for role in ("reference", "actual"):
        report = summary["inputs"][role]
        lines.append(f"{role:>9}: {report['path']} ({report['vertices']:,} vertices, {report['faces']:,} faces)")
    diagonal = summary["scale"]["diagonal"]
    lines.append(f"bbox diagonal ({summary['scale']['of']}): {diagonal:.6g}")
    pose = format_pose(summary.get("alignment"))
    if pose:
        lines.append(pose)
    for name, stats in summary["directions"].items():
        excluded = ", ".join(f"{k} {v:,}" for k, v in stats["excluded"].items() if v)
        lines.append(f"{name}: {stats['count']:,} samples" + (f" (excluded: {excluded})" if excluded else ""))
        if stats["count"]:
            lines.append("  " + "  ".join(f"{k} {stats[k]:.6g}" for k in ("min", "p50", "p90", "max", "mean", "rms")))
            if stats["relative"].get("max") is not None:
                lines.append(f"  max {stats['relative']['max']:.4%} / mean {stats['relative']['mean']:.4%} "
                             "of the diagonal")
        if stats.get("bounds", {}).get("max", {}).get("upper") is not None:
            b = stats["bounds"]
            lines.append(f"  max over the whole surface in [{b['max']['lower']:.6g}, {b['max']['upper']:.6g}]"
                         + (" (certified)" if b["certified"] else ""))
        if "signed" in stats and stats["count"]:
            s = stats["signed"]
            lines.append(f"  signed min {s['min']:.6g}  max {s['max']:.6g}  mean {s['mean']:.6g}  "
                         f"inside {s['inside']:.1%}  on the surface {s['on_surface']:.1%}  "
                         f"outside {s['outside']:.1%}")
    if summary.get("hausdorff") is not None:
        lines.append(f"Hausdorff distance: {summary['hausdorff']:.6g}  "
                     f"(mean both ways {summary['symmetric']['mean']:.6g})")
    if "verdict" in summary:
        v = summary["verdict"]
        share = "n/a" if v["share_in_tolerance"] is None else f"{v['share_in_tolerance']:.2%}"
        lines.append(f"verdict: {'PASS' if v['pass'] else 'FAIL'} ({share} within [{v['lower']}, {v['upper']}])")
        if v.get("outcome"):
            lines.append(f"  outcome: {v['outcome']}" + (f" ({v['basis']})" if v["basis"] else "")
                         + (f"; {v['decide']}" if v["decide"] else ""))
        robust = v.get("pose_robust")
        if robust:
            lines.append(f"  at the pose's uncertainty ({robust['sigma']:g} sigma, points moved up to "
                         f"{robust['max_shift']:.3g}): " + ("holds" if robust["holds"] else
                                                           f"does not hold ({robust['outcome_at_shift']} at worst)"))
    for warning in summary["warnings"]:
        lines.append(f"warning: {warning}")
    timings = summary["timings"]
    compiled = f" (compiling the kernels first took {timings['compile']:.1f} s, once)" \
        if timings.get("compile", 0.0) >= 1.0 else ""
    lines.append(f"distances took {timings['distances']:.2f} s{compiled}; results in {out_dir}/")
    return "\n".join(lines)


def format_pose(alignment: dict | None) -> str:
    """The pose in one line (empty for mode none): rotation, translation, fit figures, free directions."""
    if not alignment or alignment["mode"] == "none":
        return ""
    rx, ry, rz = alignment["rotation_deg"]
    tx, ty, tz = alignment["translation"]
    text = (f"pose ({alignment['mode']}, actual -> reference): rotation {alignment['angle_deg']:.6g} deg "
            f"(rx {rx:.6g} ry {ry:.6g} rz {rz:.6g}), translation [{tx:.6g}, {ty:.6g}, {tz:.6g}]")
    if alignment["rms"] is not None:
        text += f", rms {alignment['rms']:.4g}"
    if alignment["inliers"] is not None:
        text += f", inliers {alignment['inliers']:.1%}"
    if alignment["converged"] is not None:
        text += (f", converged in {alignment['iterations']} iterations" if alignment["converged"]
                 else f", NOT converged after {alignment['iterations']} iterations")
    for free in alignment["unconstrained"]:
        axis = ", ".join(f"{a:.3g}" for a in free["axis"])
        text += f", free {free['kind']} [{axis}] (held)"
    return text


def _presets(args: argparse.Namespace) -> int:
    from services.presets import builtin_names, json_schema, resolve

    if args.action == "list":
        for name in builtin_names():
            print(f"{name:<16} {resolve(name, check_limits=False).description}")
    elif args.action == "schema":
        print(json.dumps(json_schema(), indent=2))
    else:
        if not args.name:
            raise AbstandInputError("abstand presets show NAME: give a preset name or file")
        print(json.dumps(resolve(args.name, check_limits=False).model_dump(mode="json"), indent=2))
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
