"""Live job state: records, progress, idempotency keys and per-job leases, in Redis (or memory for serve).

Redis carries what changes while a job runs; the manifest in object storage is the record once it is
done. A running job holds a lease (a key with a TTL) that its worker renews; a lease that lapses means
the worker died, and any worker's watchdog gives the job to another worker.
"""

from __future__ import annotations

import json
import threading
import time

PREFIX = "abstand:"
_JSON_FIELDS = ("job", "progress", "error", "timings")


class LiveUnavailable(Exception):
    """Redis cannot be reached: the API answers 503, the worker carries on where it can."""


def _encode(fields: dict) -> dict:
    return {k: json.dumps(v) if k in _JSON_FIELDS else ("" if v is None else str(v)) for k, v in fields.items()}


def _decode(raw: dict) -> dict:
    record = {k: json.loads(v) if k in _JSON_FIELDS and v else (v or None) for k, v in raw.items()}
    if record.get("attempts"):
        record["attempts"] = int(record["attempts"])
    return record


class RedisLive:
    """Live state in Redis; every call raises :class:`LiveUnavailable` when Redis is down."""

    def __init__(self, url: str, ttl: int):
        import redis

        self._errors = (redis.RedisError, OSError)
        self.redis = redis.Redis.from_url(url, socket_connect_timeout=2, socket_timeout=5, decode_responses=True)
        self.ttl = ttl

    def _do(self, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except self._errors as exc:
            raise LiveUnavailable(f"Redis is unreachable: {exc}") from None

    def ping(self) -> None:
        self._do(self.redis.ping)

    def create(self, job_id: str, fields: dict) -> None:
        key = PREFIX + "job:" + job_id
        pipe = self.redis.pipeline()
        pipe.hset(key, mapping=_encode(fields))
        pipe.expire(key, self.ttl)
        if fields.get("tenant"):  # the listing's view of jobs that have no manifest yet
            pipe.zadd(PREFIX + "tenant-jobs:" + fields["tenant"], {job_id: 0})
            pipe.expire(PREFIX + "tenant-jobs:" + fields["tenant"], self.ttl)
        self._do(pipe.execute)

    def tenant_jobs(self, tenant: str, start_after: str, limit: int) -> list[str]:
        """The tenant's job ids known to Redis, in order, after ``start_after`` (all score 0: lexical order)."""
        low = f"({start_after}" if start_after else "-"
        return self._do(self.redis.zrangebylex, PREFIX + "tenant-jobs:" + tenant, low, "+", 0, limit)

    def forget_tenant_job(self, tenant: str, job_id: str) -> None:
        self._do(self.redis.zrem, PREFIX + "tenant-jobs:" + tenant, job_id)

    def get(self, job_id: str) -> dict | None:
        raw = self._do(self.redis.hgetall, PREFIX + "job:" + job_id)
        return _decode(raw) if raw else None

    def update(self, job_id: str, **fields) -> None:
        key = PREFIX + "job:" + job_id
        pipe = self.redis.pipeline()
        pipe.hset(key, mapping=_encode(fields))
        pipe.expire(key, self.ttl)
        self._do(pipe.execute)

    def delete(self, job_id: str) -> None:
        self._do(self.redis.delete, PREFIX + "job:" + job_id)

    def claim_idempotency(self, tenant: str, key: str, job_id: str) -> str | None:
        """Bind ``key`` to ``job_id``; return the job already bound to it instead, if any."""
        name = f"{PREFIX}idem:{tenant}:{key}"
        if self._do(self.redis.set, name, job_id, nx=True, ex=self.ttl):
            return None
        return self._do(self.redis.get, name)

    def release_idempotency(self, tenant: str, key: str) -> None:
        self._do(self.redis.delete, f"{PREFIX}idem:{tenant}:{key}")

    def acquire_lease(self, job_id: str, owner: str, ttl: float) -> bool:
        return bool(self._do(self.redis.set, PREFIX + "lease:" + job_id, owner, nx=True, px=int(ttl * 1000)))

    def lease_owner(self, job_id: str) -> str | None:
        return self._do(self.redis.get, PREFIX + "lease:" + job_id)

    def renew_lease(self, job_id: str, owner: str, ttl: float) -> bool:
        key = PREFIX + "lease:" + job_id
        if self._do(self.redis.get, key) != owner:
            return False
        return bool(self._do(self.redis.pexpire, key, int(ttl * 1000)))

    def release_lease(self, job_id: str, owner: str) -> None:
        key = PREFIX + "lease:" + job_id
        if self._do(self.redis.get, key) == owner:
            self._do(self.redis.delete, key)

    def steal_lease(self, job_id: str, old: str, owner: str, ttl: float) -> bool:
        """Take over a lease whose holder is known dead, only if it is still ``old``'s."""
        key = PREFIX + "lease:" + job_id
        if self._do(self.redis.get, key) != old:
            return False
        self._do(self.redis.set, key, owner, px=int(ttl * 1000))
        return True

    def count_start(self, job_id: str) -> int:
        key = PREFIX + "starts:" + job_id
        pipe = self.redis.pipeline()
        pipe.incr(key)
        pipe.expire(key, self.ttl)
        return int(self._do(pipe.execute)[0])

    def mark_running(self, job_id: str, running: bool) -> None:
        fn = self.redis.sadd if running else self.redis.srem
        self._do(fn, PREFIX + "running", job_id)

    def running(self) -> list[str]:
        return sorted(self._do(self.redis.smembers, PREFIX + "running"))

    def claim_recovery(self, job_id: str, ttl: float) -> bool:
        """Only one watchdog recovers a given dead job."""
        return bool(self._do(self.redis.set, PREFIX + "recover:" + job_id, "1", nx=True, px=int(ttl * 1000)))

    def mark_part_done(self, plan: str, part: str) -> None:
        """Record that a part of a shared job is measured and in the store (see worker/split.py)."""
        key = PREFIX + "parts-done:" + plan
        pipe = self.redis.pipeline()
        pipe.sadd(key, part)
        pipe.expire(key, self.ttl)
        self._do(pipe.execute)

    def parts_done(self, plan: str) -> set[str]:
        return set(self._do(self.redis.smembers, PREFIX + "parts-done:" + plan))

    def add_metrics(self, increments: dict[str, float]) -> None:
        """Add to the service-wide metric values (one hash that every API and worker process shares)."""
        pipe = self.redis.pipeline(transaction=False)
        for field, amount in increments.items():
            pipe.hincrbyfloat(PREFIX + "metrics", field, amount)
        self._do(pipe.execute)

    def metrics(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._do(self.redis.hgetall, PREFIX + "metrics").items()}

    def queue_length(self, queue: str) -> int | None:
        """Messages waiting in ``queue``: kombu's Redis list, plus its priority lists if any were used."""
        names = [queue] + [f"{queue}\x06\x16{step}" for step in (3, 6, 9)]
        pipe = self.redis.pipeline(transaction=False)
        for name in names:
            pipe.llen(name)
        return sum(self._do(pipe.execute))


class MemoryLive:
    """The same calls on dicts, for ``abstand serve`` (one process, no Redis)."""

    def __init__(self, ttl: int = 0):
        self.lock = threading.Lock()
        self.jobs: dict[str, dict] = {}
        self.keys: dict[str, tuple[str, float]] = {}  # name -> (value, expiry; 0 = never)
        self.run_set: set[str] = set()
        self.values: dict[str, float] = {}
        self.by_tenant: dict[str, set[str]] = {}
        self.done_parts: dict[str, set[str]] = {}

    def _get(self, name):
        value, expiry = self.keys.get(name, (None, 0))
        if expiry and expiry < time.monotonic():
            self.keys.pop(name, None)
            return None
        return value

    def _set(self, name, value, ttl=0.0):
        self.keys[name] = (value, time.monotonic() + ttl if ttl else 0)

    def ping(self) -> None:
        pass

    def create(self, job_id, fields):
        with self.lock:
            self.jobs[job_id] = _encode(fields)
            if fields.get("tenant"):
                self.by_tenant.setdefault(fields["tenant"], set()).add(job_id)

    def tenant_jobs(self, tenant, start_after, limit):
        with self.lock:
            return sorted(i for i in self.by_tenant.get(tenant, ()) if i > start_after)[:limit]

    def forget_tenant_job(self, tenant, job_id):
        with self.lock:
            self.by_tenant.get(tenant, set()).discard(job_id)

    def get(self, job_id):
        with self.lock:
            raw = self.jobs.get(job_id)
            return _decode(dict(raw)) if raw else None

    def update(self, job_id, **fields):
        with self.lock:
            self.jobs.setdefault(job_id, {}).update(_encode(fields))

    def delete(self, job_id):
        with self.lock:
            self.jobs.pop(job_id, None)

    def claim_idempotency(self, tenant, key, job_id):
        with self.lock:
            existing = self._get(f"idem:{tenant}:{key}")
            if existing is None:
                self._set(f"idem:{tenant}:{key}", job_id)
            return existing

    def release_idempotency(self, tenant, key):
        with self.lock:
            self.keys.pop(f"idem:{tenant}:{key}", None)

    def acquire_lease(self, job_id, owner, ttl):
        with self.lock:
            if self._get("lease:" + job_id) is not None:
                return False
            self._set("lease:" + job_id, owner, ttl)
            return True

    def lease_owner(self, job_id):
        with self.lock:
            return self._get("lease:" + job_id)

    def renew_lease(self, job_id, owner, ttl):
        with self.lock:
            if self._get("lease:" + job_id) != owner:
                return False
            self._set("lease:" + job_id, owner, ttl)
            return True

    def release_lease(self, job_id, owner):
        with self.lock:
            if self._get("lease:" + job_id) == owner:
                self.keys.pop("lease:" + job_id, None)

    def steal_lease(self, job_id, old, owner, ttl):
        with self.lock:
            if self._get("lease:" + job_id) != old:
                return False
            self._set("lease:" + job_id, owner, ttl)
            return True

    def count_start(self, job_id):
        with self.lock:
            count = int(self._get("starts:" + job_id) or 0) + 1
            self._set("starts:" + job_id, count)
            return count

    def mark_running(self, job_id, running):
        with self.lock:
            (self.run_set.add if running else self.run_set.discard)(job_id)

    def running(self):
        with self.lock:
            return sorted(self.run_set)

    def claim_recovery(self, job_id, ttl):
        with self.lock:
            if self._get("recover:" + job_id) is not None:
                return False
            self._set("recover:" + job_id, "1", ttl)
            return True

    def mark_part_done(self, plan, part):
        with self.lock:
            self.done_parts.setdefault(plan, set()).add(part)

    def parts_done(self, plan):
        with self.lock:
            return set(self.done_parts.get(plan, ()))

    def add_metrics(self, increments):
        with self.lock:
            for field, amount in increments.items():
                self.values[field] = self.values.get(field, 0.0) + amount

    def metrics(self):
        with self.lock:
            return dict(self.values)

    def queue_length(self, queue):
        return None  # the in-memory transport's queue is not visible from here


_MEMORY = MemoryLive()


def open_live(url: str, ttl: int):
    """Redis for ``redis://``/``rediss://`` URLs; the process's shared memory store for ``memory://``."""
    if url.startswith("memory://"):
        return _MEMORY
    return RedisLive(url, ttl)
