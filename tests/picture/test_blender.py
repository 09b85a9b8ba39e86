"""A real client: Blender (Debian package ``blender``) in background mode imports the OBJ/MTL scene."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
from test_exports import read_mtl


def blender_report(obj: Path) -> dict:
    blender = shutil.which("blender")
    assert blender, "Blender is needed for this test: apt-get install -y --no-install-recommends blender"
    script = Path(__file__).with_name("blender_report.py")
    command = [blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(script), "--", str(obj)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    lines = [line for line in result.stdout.splitlines() if line.startswith("ABSTAND_REPORT ")]
    assert result.returncode == 0 and lines, result.stdout[-2000:] + result.stderr[-2000:]
    return json.loads(lines[-1].removeprefix("ABSTAND_REPORT "))


def test_blender_imports_every_material_group_and_face_as_written(runs):
    for preset in ("asymmetric", "symmetric"):
        run = runs[preset]
        report = blender_report(run.out / "scene.obj")
        mtl = read_mtl(run.out / "scene.mtl")
        assert set(report["materials"]) == set(mtl)
        for name, material in report["materials"].items():
            assert np.allclose(material["color"], mtl[name]["Kd"], atol=1e-5)
            assert np.isclose(material["alpha"], mtl[name]["d"], atol=1e-4)
        assert report["materials"]["legend_captions"]["textures"] == ["legend_captions.png"]
        # Blender keeps quads as quads: its polygon counts are the counts as written
        groups = run.summary["picture"]["obj"]["groups"]
        per_material = {}
        for counts in groups.values():
            for name, n in counts.items():
                per_material[name] = per_material.get(name, 0) + n
        (only,) = report["default_import"].values()
        assert only == per_material
        assert report["groups"] == groups
