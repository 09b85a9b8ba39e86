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


FORKED_CLIENTS = """
import os, sys, tempfile
from pathlib import Path
from celery import signals
from services.jobs.settings import Settings
from worker.app import make_celery
root = Path(tempfile.mkdtemp())
app = make_celery(Settings(storage_url=f"file://{root / 'store'}", database_url=f"sqlite:///{root / 'i.sqlite3'}",
                           broker_url="memory://", api_keys=""))
runtime = app.abstand
runtime.store.put_bytes("parent.txt", b"1")
parent_store, parent_engine = runtime.store, runtime.index.engine
runtime.index.set_mark("parent", "before the fork")  # the parent's pool now holds an SQLite connection
pid = os.fork()
if pid == 0:
    signals.worker_process_init.send(sender=None)  # what billiard sends in each new pool child
    ok = runtime.store is not parent_store and runtime.index.engine is not parent_engine
    runtime.index.set_mark("child", "after the fork")
    os._exit(0 if ok and runtime.index.mark("parent") == "before the fork" else 3)
status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
runtime.index.set_mark("parent", "after the child")  # the parent's own connections still work
assert runtime.index.mark("child") == "after the fork" and runtime.index.mark("parent") == "after the child"
assert runtime.store is parent_store and runtime.index.engine is parent_engine
sys.exit(status)
"""


def test_a_pool_child_opens_its_own_store_and_index_and_leaves_its_parents_alone():
    """A child forked after its parent's watchdog opened the store and the index makes its own clients:
    sharing the parent's HTTP keep-alive sockets or SQLite connections across fork hangs or corrupts both."""
    result = subprocess.run([sys.executable, "-c", FORKED_CLIENTS], timeout=300, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr[-2000:]
