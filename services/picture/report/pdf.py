"""``report.pdf``: the print rendering of the report (no script) laid out by WeasyPrint."""

from __future__ import annotations

import logging
import sys
import threading
from pathlib import Path

MISSING = "report.pdf not written: WeasyPrint is not installed (pip install 'abstand[report]')"


def pdf_writer_missing() -> str | None:
    """Why no PDF can be written here (WeasyPrint or its Pango missing), or None when it can."""
    try:
        import weasyprint  # noqa: F401  (imported when needed: it pulls in Pango and fontTools)
    except (ImportError, OSError) as exc:  # OSError: the package is there but Pango's library is not
        return f"{MISSING}: {type(exc).__name__}: {str(exc)[:160]}"
    return None


def import_in_background() -> threading.Thread | None:
    """Start importing WeasyPrint in a daemon thread, so that its seconds of imports (Pango through cffi,
    fontTools) overlap the comparison instead of following it; None when it is imported already (a worker
    imports it before it forks its pool children). A later ``import weasyprint`` waits for this one."""
    if "weasyprint" in sys.modules:
        return None
    thread = threading.Thread(target=pdf_writer_missing, name="import-weasyprint", daemon=True)
    thread.start()
    return thread


def write_pdf(path: Path, html: str) -> None:
    """Lay ``html`` out on A4 pages and write the PDF; every resource is a data: URI, so nothing is fetched."""
    from weasyprint import HTML

    # WeasyPrint logs each CSS property it does not know at WARNING: the screen-only rules are meant for browsers
    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    HTML(string=html, base_url=None).write_pdf(path)
