"""``report.pdf``: the print rendering of the report (no script) laid out by WeasyPrint."""

from __future__ import annotations

import logging
from pathlib import Path


def write_pdf(path: Path, html: str) -> None:
    """Lay ``html`` out on A4 pages and write the PDF; every resource is a data: URI, so nothing is fetched."""
    from weasyprint import HTML  # imported when needed: it pulls in Pango and fontTools

    # WeasyPrint logs each CSS property it does not know at WARNING: the screen-only rules are meant for browsers
    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    HTML(string=html, base_url=None).write_pdf(path)
