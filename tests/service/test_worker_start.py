"""A worker's start-up: what its forked pool children inherit must work in them."""

from __future__ import annotations

import subprocess
import sys

FORKED_ENGINE = """
import os, sys
import pymeshlab  # bundles an old TBB: without care numba then picks GNU OpenMP, which kills forked children
import numba
import numpy as np
from worker.app import warm_up
warm_up()  # what the worker's parent runs before forking its pool
print(numba.threading_layer())
sys.stdout.flush()
pid = os.fork()
if pid == 0:
    from services.distance.engine import surface_distances
    triangle = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    result = surface_distances(np.array([[0.25, 0.25, 2.0]] * 1000), triangle, np.array([[0, 1, 2]]))
    os._exit(0 if np.allclose(result.distance, 2.0) else 3)
sys.exit(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))
"""


def test_pool_children_run_the_parallel_engine_whatever_library_was_loaded_first():
    result = subprocess.run([sys.executable, "-c", FORKED_ENGINE], timeout=300, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr[-2000:]
    assert result.stdout.split()[-1] in {"tbb", "workqueue"}  # the fork-safe layers


FORKED_PDF = """
import os, sys, tempfile
from pathlib import Path
from worker.app import warm_up
warm_up()
assert "weasyprint" in sys.modules, "the warm-up did not import the report's PDF writer"
pid = os.fork()
if pid == 0:
    from services.picture.report.pdf import write_pdf
    path = Path(tempfile.mkdtemp(), "child.pdf")
    write_pdf(path, "<html><body><h1>PASS</h1><p>a forked pool child lays a PDF out</p></body></html>")
    os._exit(0 if path.read_bytes().startswith(b"%PDF-") else 3)
sys.exit(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]))
"""


def test_the_warm_up_imports_weasyprint_and_a_forked_child_writes_a_pdf():
    """WeasyPrint (Pango through cffi) is imported in the parent; a child forked after it still lays out a PDF."""
    result = subprocess.run([sys.executable, "-c", FORKED_PDF], timeout=300, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr[-2000:]
