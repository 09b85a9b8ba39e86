"""Debian's chromium driven by Playwright, headless, offline: every request off loopback is blocked."""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]
AXE = Path(__file__).with_name("web") / "axe.min.js"  # copied there by web/build.mjs
LOOPBACK = {"127.0.0.1", "localhost", "::1", "[::1]"}


@contextlib.contextmanager
def browser_context(blocked: list[str]) -> Iterator:
    """A fresh browser context (new profile); the URLs of the requests it blocked are appended to ``blocked``."""
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="abstand-chromium-") as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True, args=ARGS,
                                                       viewport={"width": 1280, "height": 900})
        try:
            def guard(route):
                url = route.request.url
                host = urlsplit(url).hostname or ""
                if url.startswith(("blob:", "data:")) or host in LOOPBACK:
                    return route.continue_()
                blocked.append(url)
                return route.abort()

            context.route("**/*", guard)
            yield context
        finally:
            context.close()


def axe_violations(page) -> list[dict]:
    """axe-core's serious and critical violations of the page as it is now."""
    page.add_script_tag(content=AXE.read_text())
    result = page.evaluate("async () => (await axe.run(document, {resultTypes: ['violations']})).violations")
    return [{"id": v["id"], "impact": v["impact"], "help": v["help"],
             "nodes": [n["target"] for n in v["nodes"]][:5]}
            for v in result if v["impact"] in ("serious", "critical")]
