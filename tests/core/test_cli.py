"""The command line: exit codes, one clear line on bad input, --set, presets listing."""

import json
import subprocess
import sys

from services.cli import main


def test_compare_writes_summary_and_prints_a_short_account(meshes_dir, tmp_path, capsys):
    code = main(["compare", str(meshes_dir / "fandisk.obj"), str(meshes_dir / "fandisk-20pct.obj"),
                 "--set", "sampling.count=5000", "--set", "export.formats=[]", "--out", str(tmp_path)])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["preset"]["sampling"]["count"] == 5000
    out = capsys.readouterr().out
    assert "actual_to_reference: 5,000 samples" in out and "max" in out


def test_an_unknown_preset_key_exits_2_with_one_line_naming_it(meshes_dir, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "compare", str(meshes_dir / "fandisk.obj"),
         str(meshes_dir / "fandisk-20pct.obj"), "--set", "sampling.cuont=5", "--out", str(tmp_path)],
        capture_output=True, text=True)
    assert run.returncode == 2
    assert run.stderr.strip().count("\n") == 0 and "sampling.cuont: unknown key" in run.stderr


def test_a_file_that_is_not_a_mesh_exits_2_naming_the_file(meshes_dir, tmp_path):
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00\xff" * 1000)
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "compare", str(meshes_dir / "fandisk.obj"), str(junk),
         "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert run.returncode == 2 and "junk.stl" in run.stderr and "Traceback" not in run.stderr


def test_presets_lists_builtins_and_shows_one_resolved(capsys):
    assert main(["presets"]) == 0
    listing = capsys.readouterr().out
    assert "asymmetric" in listing and "tolerance" in listing
    assert main(["presets", "show", "scan-alignment"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["directions"] == "both" and shown["distance"]["cone_angle"] == 30


def test_out_pointing_at_a_file_exits_2(meshes_dir, tmp_path, capsys):
    target = tmp_path / "a-file"
    target.write_text("")
    assert main(["compare", str(meshes_dir / "fandisk.obj"), str(meshes_dir / "fandisk-20pct.obj"),
                 "--out", str(target)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


def test_every_sample_excluded_still_gives_a_summary_and_pictures(meshes_dir, tmp_path, capsys):
    code = main(["compare", str(meshes_dir / "fandisk.obj"), str(meshes_dir / "fandisk-20pct.obj"),
                 "--preset", "symmetric", "--set", "sampling.count=2000", "--set", "distance.lower_bound=1000",
                 "--set", 'export.formats=["histogram"]', "--out", str(tmp_path)])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["hausdorff"] is None
    assert all(d["count"] == 0 and d["excluded"]["lower_bound"] == 2000 for d in summary["directions"].values())
    assert (tmp_path / "histogram.png").stat().st_size > 0
