"""``abstand api``: the API under uvicorn against ``ABSTAND_BROKER_URL`` and ``ABSTAND_STORAGE_URL``."""

from __future__ import annotations

import logging


def run_api(host: str, port: int) -> None:
    import uvicorn

    from .app import create_app

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    uvicorn.run(create_app(), host=host, port=port, log_level="info", proxy_headers=True)
