"""Which database the index lives in, connecting to it, and bringing its schema up to date (Alembic).

``ABSTAND_DATABASE_URL`` names it (``postgresql+psycopg://user:pass@host/db`` in production, the
``postgres`` extra installs the driver); by default it is an SQLite file in the local store's folder
(``<store>/_index.sqlite3``), so a laptop needs no server, and deleting the store deletes its index.
Every process upgrades the schema when it opens the index; a lock (a file lock on SQLite, an advisory
lock on PostgreSQL) makes concurrent starts take turns.
"""

from __future__ import annotations

import fcntl
import json
import logging
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import unquote, urlparse

from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import Engine

log = logging.getLogger("abstand.index")
MIGRATIONS = Path(__file__).with_name("migrations")
INDEX_FILE = "_index.sqlite3"  # in the store's root: '_' folders and files are the service's own
MMAP_BYTES = 1 << 30  # SQLite maps up to this much of the index file (address space, not memory)
CACHE_KIB = 16 * 1024  # SQLite's own page cache per connection
ADVISORY_LOCK = 0x61627374616E64  # 'abstand': one number every process of a deployment agrees on


def default_url(storage_url: str) -> str:
    """The index beside a local store (``file://``), else an SQLite file in the working directory."""
    parsed = urlparse(storage_url)
    if parsed.scheme == "file":
        root = unquote(parsed.netloc + parsed.path) if parsed.netloc.startswith(".") else unquote(parsed.path)
        return f"sqlite:///{Path(root).resolve() / INDEX_FILE}"
    log.warning("ABSTAND_DATABASE_URL is not set: the index is an SQLite file in the working directory, which "
                "only this host sees; set ABSTAND_DATABASE_URL to a PostgreSQL database shared by the API and "
                "the workers")
    return f"sqlite:///{Path('abstand-index.sqlite3').resolve()}"


def dumps(value) -> str:
    """The text a JSON column stores: compact and UTF-8 as it is, as the API answers JSON (Starlette's
    ``JSONResponse``), so a listing can answer the stored text as it is and every row is smaller."""
    return json.dumps(value, ensure_ascii=False, separators=(",", ":"))


def connect(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL (readers never wait for the writer) and a busy timeout
    (the API and every worker process write the same file). JSON columns are written by :func:`dumps`."""
    if url.startswith("sqlite"):
        path = url.split("///", 1)[1] if "///" in url else ""
        if path and path != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"timeout": 30}, json_serializer=dumps)

        @event.listens_for(engine, "connect")
        def _pragmas(connection, record):
            cursor = connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=NORMAL")
            # Reads through the OS's page cache, mapped, and a larger page cache of SQLite's own: a trend
            # or a page looks up thousands of rows at random in the jobs table (bench/README.md)
            cursor.execute(f"PRAGMA mmap_size={MMAP_BYTES}")
            cursor.execute(f"PRAGMA cache_size=-{CACHE_KIB}")
            cursor.close()

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=5, max_overflow=5, json_serializer=dumps)


@contextmanager
def _migration_lock(engine: Engine):
    """One process at a time upgrades; the others wait, then find the schema current."""
    if engine.dialect.name == "sqlite" and engine.url.database not in (None, "", ":memory:"):
        with open(f"{engine.url.database}.lock", "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                with engine.begin() as connection:
                    yield connection
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)
    elif engine.dialect.name == "postgresql":
        with engine.begin() as connection:
            connection.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": ADVISORY_LOCK})
            yield connection
    else:
        with engine.begin() as connection:
            yield connection


def alembic_config():
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    return config


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Bring the schema to ``revision`` (Alembic's migrations in ``migrations/versions``)."""
    from alembic import command

    config = alembic_config()
    with _migration_lock(engine) as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, revision)


def current_revision(engine: Engine) -> str | None:
    from alembic.migration import MigrationContext

    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise RuntimeError(f"no migrations in {MIGRATIONS}")
    return head
