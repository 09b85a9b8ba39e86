"""The first hour of a new user: the shipped demo, the CLI's help, exit codes and messages, the first run.

Issue 11. Most checks run the CLI in a fresh interpreter, as a user's shell does; the in-process ones
say why.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomllib
import trimesh

import services
import services.pipeline
from services import cli
from services.surface.formats import CLOUD_FORMATS, MESH_FORMATS

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
CLI = [sys.executable, "-m", "services.cli"]


def _abstand(*args: str, env: dict | None = None, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, cwd=REPO, env=env, **kwargs)


def _env(**changes: str | None) -> dict:
    env = dict(os.environ)
    for key, value in changes.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return env


def _box(path: Path, half: float) -> Path:
    """A closed, outward-wound cube of half-edge ``half`` around the origin, as OBJ."""
    trimesh.creation.box(extents=[2 * half] * 3).export(path)
    return path


def _readme_first_command() -> str:
    readme = (REPO / "README.md").read_text()
    return re.search(r"```bash\n(.*?)\n```", readme, re.S).group(1).strip()


# --- the demo pair --------------------------------------------------------------------------------------


def test_readme_first_command_compares_the_demo_pair_the_repository_ships():
    command = _readme_first_command()
    assert "../shared" not in command
    compare = shlex.split(command.split("&&")[-1])
    assert compare[0].endswith("abstand") and compare[1] == "compare"
    reference, actual = compare[2], compare[3]
    for name in (reference, actual):
        assert name.startswith("examples/") and (REPO / name).is_file()
    assert "--preset" not in compare  # the default preset, asymmetric, with its exports


def test_the_demo_pair_runs_with_the_default_preset_and_its_exports(tmp_path):
    compare = shlex.split(_readme_first_command().split("&&")[-1])
    args = [arg if arg != "out/demo" else str(tmp_path / "demo") for arg in compare[1:]]
    run = _abstand(*args, "--set", "sampling.count=20000")
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["preset"]["name"] == "asymmetric" and "verdict" not in summary
    direction = summary["directions"]["actual_to_reference"]
    assert direction["count"] == 20000
    # the scan-like copy deviates both ways, by a fraction of a millimetre on a 117 mm part
    assert direction["signed"]["min"] < 0 < direction["signed"]["max"] and direction["max"] < 0.5
    written = {artifact["name"] for artifact in summary["artifacts"]}
    assert {"scene.obj", "actual.ply", "scene.glb", "preview.png", "histogram.png"} <= written
    assert all((tmp_path / "demo" / name).stat().st_size > 0 for name in written)
    assert "actual_to_reference: 20,000 samples" in run.stdout


def test_the_demo_files_are_small_named_in_their_readme_and_what_make_demo_makes(tmp_path):
    files = [EXAMPLES / "flange.obj", EXAMPLES / "flange-scan.ply"]
    assert sum(path.stat().st_size for path in files) < 3_000_000
    readme = (EXAMPLES / "README.md").read_text()
    assert "Origin and licence" in readme and "make_demo.py" in readme
    assert all(path.name in readme for path in files)
    made = subprocess.run([sys.executable, str(EXAMPLES / "make_demo.py"), str(tmp_path)], capture_output=True,
                          text=True, check=True)
    assert "watertight True" in made.stdout
    for path in files:
        committed, again = trimesh.load(path, process=False), trimesh.load(tmp_path / path.name, process=False)
        np.testing.assert_array_equal(committed.faces, again.faces)
        np.testing.assert_allclose(committed.vertices, again.vertices, rtol=0, atol=1e-5)


# --- --version and help ---------------------------------------------------------------------------------


def test_version_prints_the_package_version():
    run = _abstand("--version")
    assert run.returncode == 0
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert run.stdout.strip() == f"abstand {services.__version__}" == f"abstand {project['version']}"


def test_compare_help_gives_the_default_preset_every_input_format_and_the_exit_codes():
    run = _abstand("compare", "--help")
    assert run.returncode == 0
    text = " ".join(run.stdout.split())
    assert "(default: asymmetric)" in text
    for extension in MESH_FORMATS + CLOUD_FORMATS:
        assert f".{extension}" in text, extension
    for code in ("0 done", "1 internal error", "2 bad input", "3 verdict FAIL"):
        assert code in text


@pytest.mark.parametrize("command", ["serve", "api"])
def test_serve_and_api_help_show_their_defaults(command):
    text = " ".join(_abstand(command, "--help").stdout.split())
    assert "(default: 127.0.0.1)" in text and "(default: 8000)" in text
    assert "pip install 'abstand[service]'" in text


def test_top_level_help_gives_the_exit_codes():
    assert "3 verdict FAIL" in " ".join(_abstand("--help").stdout.split())


# --- a closed pipe --------------------------------------------------------------------------------------


def test_a_closed_pipe_ends_quietly():
    """The reader is gone before the first byte is written: no BrokenPipeError traceback, exit 141."""
    child = subprocess.Popen([*CLI, "presets", "schema"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    child.stdout.close()
    stderr = child.stderr.read().decode()
    assert stderr == ""
    assert child.wait() == 141  # 128 + SIGPIPE, as a Unix tool ends


def test_a_reader_that_stops_after_one_line_leaves_stderr_empty():
    pipeline = f"{shlex.join(CLI)} presets schema | head -n 1"
    run = subprocess.run(["bash", "-c", pipeline], capture_output=True, text=True, cwd=REPO)
    assert run.stdout.strip() == "{" and run.stderr == ""


# --- exit codes of a verdict ----------------------------------------------------------------------------


def test_a_fail_verdict_exits_3_and_a_pass_exits_0(tmp_path):
    """Nominal: a cube of half-edge 1. Its copy 0.05 larger lies 0.05-0.087 outside: inside the default
    band of ±0.1. A copy 0.2 larger lies at least 0.2 outside: every sample fails."""
    nominal = _box(tmp_path / "nominal.obj", 1.0)
    small = ["--preset", "tolerance", "--set", "sampling.count=2000", "--set", "export.formats=[]"]
    passing = _abstand("compare", str(nominal), str(_box(tmp_path / "close.obj", 1.05)), *small,
                       "--out", str(tmp_path / "pass"))
    failing = _abstand("compare", str(nominal), str(_box(tmp_path / "far.obj", 1.2)), *small,
                       "--out", str(tmp_path / "fail"))
    assert passing.returncode == 0, passing.stderr
    assert "verdict: PASS" in passing.stdout
    assert failing.returncode == 3, failing.stderr
    assert "verdict: FAIL" in failing.stdout
    verdict = json.loads((tmp_path / "fail" / "summary.json").read_text())["verdict"]
    assert verdict["pass"] is False and verdict["share_in_tolerance"] == 0.0
    quiet = _abstand("compare", str(nominal), str(tmp_path / "far.obj"), *small, "--quiet",
                     "--out", str(tmp_path / "quiet"))
    assert quiet.returncode == 3 and quiet.stdout == ""


def test_no_verdict_exits_0_whatever_the_distances(tmp_path):
    nominal = _box(tmp_path / "nominal.obj", 1.0)
    run = _abstand("compare", str(nominal), str(_box(tmp_path / "far.obj", 1.2)), "--set", "sampling.count=500",
                   "--set", "export.formats=[]", "--out", str(tmp_path / "out"))
    assert run.returncode == 0 and "verdict:" not in run.stdout


def test_the_default_tolerance_band_is_announced_in_one_line_unless_the_user_set_one(tmp_path):
    nominal = _box(tmp_path / "nominal.obj", 1.0)
    actual = _box(tmp_path / "close.obj", 1.05)
    small = ["--set", "sampling.count=500", "--set", "export.formats=[]", "--quiet"]
    default = _abstand("compare", str(nominal), str(actual), "--preset", "tolerance", *small,
                       "--out", str(tmp_path / "a"))
    lines = default.stderr.strip().splitlines()
    assert len(lines) == 1 and "[-0.1, 0.1]" in lines[0] and "tolerance.lower" in lines[0]
    chosen = _abstand("compare", str(nominal), str(actual), "--preset", "tolerance", *small,
                      "--set", "tolerance.lower=-0.2", "--set", "tolerance.upper=0.2", "--out", str(tmp_path / "b"))
    assert chosen.returncode == 0 and chosen.stderr == ""
    own = tmp_path / "mine.json"
    own.write_text(json.dumps({"extends": "tolerance", "tolerance": {"lower": -0.2, "upper": 0.2}}))
    from_file = _abstand("compare", str(nominal), str(actual), "--preset", str(own), *small,
                         "--out", str(tmp_path / "c"))
    assert from_file.returncode == 0 and from_file.stderr == ""
    inherited = tmp_path / "inherits.json"
    inherited.write_text(json.dumps({"extends": "tolerance", "sampling": {"seed": 3}}))
    from_base = _abstand("compare", str(nominal), str(actual), "--preset", str(inherited), *small,
                         "--out", str(tmp_path / "d"))
    assert "[-0.1, 0.1]" in from_base.stderr


# --- service commands without the extra -----------------------------------------------------------------

HIDE_SERVICE = ("import sys\n"
                "for name in ('celery', 'uvicorn', 'fastapi', 'redis'):\n"
                "    sys.modules[name] = None  # an import of it fails as if it were not installed\n"
                "from services.cli import main\n"
                "sys.exit(main(sys.argv[1:]))\n")


@pytest.mark.parametrize("command", ["serve", "api", "worker"])
def test_a_service_command_without_the_service_extra_names_it_in_one_line_and_exits_2(command):
    run = subprocess.run([sys.executable, "-c", HIDE_SERVICE, command], capture_output=True, text=True, cwd=REPO)
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert "pip install 'abstand[service]'" in run.stderr and f"abstand {command}" in run.stderr


def test_a_module_of_the_extra_missing_later_is_named_the_same_way():
    script = ("import sys\n"
              "sys.modules['uvicorn'] = None\n"
              "from services import cli\n"
              "cli.SERVICE_MODULES['serve'] = ()  # pass the check up front, fail at the import itself\n"
              "sys.exit(cli.main(['serve']))\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO)
    assert run.returncode == 2 and "'uvicorn'" in run.stderr and "abstand[service]" in run.stderr
    assert "Traceback" not in run.stderr


# --- internal errors ------------------------------------------------------------------------------------

BREAK_PIPELINE = ("import sys\n"
                  "import services.pipeline\n"
                  "def broken(*args, **kwargs):\n"
                  "    raise RuntimeError('the engine\\nfell over')\n"
                  "services.pipeline.run_comparison = broken\n"
                  "from services.cli import main\n"
                  "sys.exit(main(sys.argv[1:]))\n")


def test_an_internal_error_exits_1_with_one_line_and_a_hint(tmp_path):
    nominal = str(_box(tmp_path / "nominal.obj", 1.0))
    args = ["compare", nominal, nominal, "--quiet", "--out", str(tmp_path / "out")]
    run = subprocess.run([sys.executable, "-c", BREAK_PIPELINE, *args], capture_output=True, text=True,
                         cwd=REPO, env=_env(ABSTAND_DEBUG=None))
    assert run.returncode == 1
    assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr
    assert "RuntimeError: the engine fell over" in run.stderr and "--debug" in run.stderr
    debug = subprocess.run([sys.executable, "-c", BREAK_PIPELINE, "--debug", *args], capture_output=True,
                           text=True, cwd=REPO)
    assert debug.returncode == 1 and "Traceback" in debug.stderr
    by_env = subprocess.run([sys.executable, "-c", BREAK_PIPELINE, *args], capture_output=True, text=True,
                            cwd=REPO, env=_env(ABSTAND_DEBUG="1"))
    assert "Traceback" in by_env.stderr


# --- the first run: numba's cache and the compile -------------------------------------------------------

SHOW_CACHE = ("import sys\n"
              "from services import cli\n"
              "cli.main(['presets'])\n"
              "import numba\n"
              "print(numba.config.CACHE_DIR, file=sys.stderr)\n")


def test_numba_caches_in_the_users_cache_unless_the_user_chose_a_place(tmp_path):
    run = subprocess.run([sys.executable, "-c", SHOW_CACHE], capture_output=True, text=True, cwd=REPO,
                         env=_env(NUMBA_CACHE_DIR=None, XDG_CACHE_HOME=str(tmp_path / "cache")))
    assert run.stderr.strip() == str(tmp_path / "cache" / "abstand" / "numba")
    mine = subprocess.run([sys.executable, "-c", SHOW_CACHE], capture_output=True, text=True, cwd=REPO,
                          env=_env(NUMBA_CACHE_DIR=str(tmp_path / "mine")))
    assert mine.stderr.strip() == str(tmp_path / "mine")


def test_an_empty_cache_is_seen_as_kernels_to_compile(tmp_path):
    script = "from services.pipeline import kernels_compiled; print(kernels_compiled())"
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO,
                         env=_env(NUMBA_CACHE_DIR=str(tmp_path / "empty")))
    assert run.stdout.strip() == "False", run.stderr


def test_after_a_run_the_kernels_are_found_in_the_cache(tmp_path):
    """The same cache a user's next run reads (this session's, or the user cache when none is set)."""
    nominal = str(_box(tmp_path / "nominal.obj", 1.0))
    run = _abstand("compare", nominal, nominal, "--set", "sampling.count=500", "--quiet",
                   "--set", 'export.formats=["png"]', "--out", str(tmp_path / "out"))
    assert run.returncode == 0, run.stderr
    script = ("from services import cli, pipeline; cli._numba_cache_in_user_cache(); "
              "print(pipeline.kernels_compiled())")
    check = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO)
    assert check.stdout.strip() == "True", check.stderr
    timings = json.loads((tmp_path / "out" / "summary.json").read_text())["timings"]
    assert timings["compile"] >= 0


def test_the_compile_is_announced_in_one_line_on_a_terminal(tmp_path, monkeypatch, capsys):
    """In process, to stand in for a terminal and an empty cache (compiling for real takes long)."""
    monkeypatch.setattr(services.pipeline, "kernels_compiled", lambda: False)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    nominal = str(_box(tmp_path / "nominal.obj", 1.0))
    code = cli.main(["compare", nominal, nominal, "--set", "sampling.count=500", "--set", "export.formats=[]",
                     "--out", str(tmp_path / "out")])
    assert code == 0
    err = capsys.readouterr().err
    announced = [line for line in err.splitlines() if "compiling the distance kernels once" in line]
    assert len(announced) == 1


def test_no_compile_announcement_when_stderr_is_not_a_terminal(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(services.pipeline, "kernels_compiled", lambda: False)
    nominal = str(_box(tmp_path / "nominal.obj", 1.0))
    assert cli.main(["compare", nominal, nominal, "--set", "sampling.count=500", "--set", "export.formats=[]",
                     "--out", str(tmp_path / "out")]) == 0
    assert "compiling" not in capsys.readouterr().err


def test_the_summary_line_names_a_compile_that_took_long():
    summary = {"inputs": {role: {"path": role, "vertices": 8, "faces": 12} for role in ("reference", "actual")},
               "scale": {"diagonal": 1.0, "of": "reference"}, "directions": {}, "warnings": [],
               "timings": {"compile": 12.34, "distances": 0.5}}
    assert "compiling the kernels first took 12.3 s" in cli.format_summary(summary, Path("out"))
    summary["timings"]["compile"] = 0.02
    assert "compiling" not in cli.format_summary(summary, Path("out"))


# --- shared meshes: skip on a user's machine, fail in CI ------------------------------------------------

A_SHARED_MESH_TEST = "tests/core/test_cli.py::test_out_pointing_at_a_file_exits_2"


def test_without_the_shared_meshes_their_tests_skip_naming_abstand_shared_meshes(tmp_path):
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", A_SHARED_MESH_TEST],
                         capture_output=True, text=True, cwd=REPO,
                         env=_env(ABSTAND_SHARED_MESHES=str(tmp_path / "absent"), CI=None))
    assert run.returncode == 0, run.stdout
    assert "1 skipped" in run.stdout and "ABSTAND_SHARED_MESHES" in run.stdout


def test_in_ci_missing_shared_meshes_fail_instead_of_skipping(tmp_path):
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", A_SHARED_MESH_TEST],
                         capture_output=True, text=True, cwd=REPO,
                         env=_env(ABSTAND_SHARED_MESHES=str(tmp_path / "absent"), CI="true"))
    assert run.returncode != 0 and "skipped" not in run.stdout
    assert "ABSTAND_SHARED_MESHES" in run.stdout


def test_ci_run_refuses_to_start_without_the_shared_meshes(tmp_path):
    """.ci/run checks before it installs anything, so this returns at once."""
    run = subprocess.run(["bash", str(REPO / ".ci" / "run")], capture_output=True, text=True,
                         env=_env(ABSTAND_SHARED_MESHES=str(tmp_path / "absent"), CI="true"))
    assert run.returncode == 1 and "shared test meshes not found" in run.stderr


# --- the documents --------------------------------------------------------------------------------------


def test_readme_says_everything_the_test_setup_installs():
    setup = (REPO / ".ci" / "setup").read_text()
    packages = {name for group in re.findall(r"missing\+=\(([^)]*)\)", setup) for name in group.split()}
    assert {"redis-server", "blender", "nodejs", "npm"} <= packages
    readme = (REPO / "README.md").read_text()
    tests_paragraph = readme[readme.index("Run the tests"):readme.index("bash .ci/setup &&")]
    for name in packages:
        assert f"`{name}`" in tests_paragraph, name


def test_readme_documents_exit_code_3_and_the_service_extra():
    readme = " ".join((REPO / "README.md").read_text().split())
    assert "**3 a verdict FAIL**" in readme
    assert "'.[service]'" in readme and "Authorization: Bearer" in readme and "redis-server --port" in readme


def test_service_doc_installs_the_extra_starts_redis_and_sends_the_key():
    doc = (REPO / "docs" / "service.md").read_text()
    running = doc[doc.index("## Running it"):doc.index("## Configuration")]
    assert "pip install 'abstand[service]'" in running
    assert "redis-server --port" in running
    assert "Authorization: Bearer" in running


def test_a_missing_input_is_refused_before_anything_is_compiled_or_measured(tmp_path, monkeypatch, capsys):
    """On a first run the compile takes long: a mistyped path must not wait for it."""
    import services.pipeline

    def must_not_run(*args, **kwargs):
        raise AssertionError("the pipeline ran")

    monkeypatch.setattr(services.pipeline, "run_comparison", must_not_run)
    nominal = str(_box(tmp_path / "nominal.obj", 1.0))
    assert cli.main(["compare", nominal, str(tmp_path / "typo.ply"), "--out", str(tmp_path / "out")]) == 2
    assert "typo.ply: file not found" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["before", "after"])
def test_debug_is_accepted_before_and_after_the_command(where):
    argv = ["--debug", "presets"] if where == "before" else ["presets", "--debug"]
    assert cli._parser().parse_args(argv).debug is True
    assert getattr(cli._parser().parse_args(["presets"]), "debug", False) is False


WARM_THEN_RUN = """
import json, sys
from pathlib import Path
from numba.core.registry import CPUDispatcher
from services import certify
from services.distance import bvh, exact, intersections, morton, pseudonormals, triangle
from services.picture import raster
from services.surface import normals, repair_kernels, sampling
from services.pipeline import run_comparison, warm_up_kernels
from services.presets import resolve

modules = (bvh, certify, exact, intersections, morton, normals, pseudonormals, raster, repair_kernels, sampling,
           triangle)

def compiled():
    return {(m.__name__, name, str(sig)) for m in modules for name, k in vars(m).items()
            if isinstance(k, CPUDispatcher) for sig in k.signatures}

warm_up_kernels()  # what the worker warms before it forks
warm = compiled()
reference, actual, out = sys.argv[1:4]
for preset in ("asymmetric", "scan-alignment"):
    run_comparison(reference, actual, resolve(preset, {"sampling": {"count": 500}}), Path(out) / preset)
print(json.dumps(sorted(compiled() - warm)))
"""


def test_the_warm_ups_compile_every_kernel_signature_a_run_calls(tmp_path):
    """Else a first run compiles again inside its stages, and a worker's first job inside its time limit.

    Loaded surfaces are read-only and numba compiles read-only arrays as types of their own."""
    reference, actual = _box(tmp_path / "nominal.obj", 1.0), _box(tmp_path / "actual.obj", 1.02)
    run = subprocess.run([sys.executable, "-c", WARM_THEN_RUN, str(reference), str(actual), str(tmp_path / "out")],
                         capture_output=True, text=True, cwd=REPO)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout.strip().splitlines()[-1]) == []


@pytest.mark.parametrize("cached", [False, True])
def test_a_first_run_compiles_before_its_first_stage_a_later_one_while_loading(tmp_path, monkeypatch, cached):
    """Cold: the compile alone is timings["compile"]. Warm: the cached kernels load beside the inputs."""
    from services.presets import resolve

    events = []
    warm_up = services.pipeline.run._warm_up  # replaced where run_comparison looks them up
    monkeypatch.setattr(services.pipeline.run, "kernels_compiled", lambda: cached)
    monkeypatch.setattr(services.pipeline.run, "_warm_up", lambda preset: events.append("compile") or warm_up(preset))
    nominal = _box(tmp_path / "nominal.obj", 1.0)
    summary = services.pipeline.run_comparison(
        nominal, nominal, resolve("asymmetric", {"sampling": {"count": 500}, "export": {"formats": []}}),
        tmp_path / "out", lambda stage, fraction: events.append(stage) if fraction == 0.0 else None)
    stages = [event for i, event in enumerate(events) if i == 0 or events[i - 1] != event]
    expected = ["compile", "loading", "sampling", "distances"] if not cached else \
        ["loading", "sampling", "compile", "distances"]
    assert stages[:4] == expected
    assert summary["timings"]["compile"] >= 0
