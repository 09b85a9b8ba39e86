"""The service's configuration: one pydantic-settings object read from ``ABSTAND_*`` environment variables.

The API, the worker and ``abstand serve`` read the same object, so one environment configures all three.
"""

from __future__ import annotations

from functools import lru_cache

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import SettingsConfigDict

from services.errors import AbstandInputError
from services.jobs.callbacks import DEFAULT_DENIED_NETWORKS, parse_networks
from services.limits import Limits

DEFAULT_TENANT = "default"


class Settings(Limits):
    """Every knob of the job service; each field is ``ABSTAND_<NAME>`` in the environment.

    The work-size limits (``ABSTAND_MAX_SAMPLES`` and co.) are the fields of :class:`services.limits.Limits`,
    which the CLI reads on its own.
    """

    model_config = SettingsConfigDict(env_prefix="ABSTAND_", extra="ignore")

    broker_url: str = Field("redis://127.0.0.1:6379/0", description="Celery broker; Redis (or memory:// for serve).")
    redis_url: str | None = Field(None, description="Live job state and heartbeats; default: broker_url.")
    queue: str = Field("abstand", description="Celery queue the API submits to and the worker consumes.")
    storage_url: str = Field("file://./abstand-data", description="file:///path or s3://bucket/prefix.")
    s3_endpoint_url: str | None = Field(None, description="S3 endpoint (MinIO, SeaweedFS, ...); None = AWS.")
    s3_public_endpoint_url: str | None = Field(
        None, description="Endpoint that clients reach, used to sign artifact URLs; default: s3_endpoint_url."
    )
    s3_region: str = "us-east-1"
    s3_access_key_id: str | None = Field(None, description="None = boto3's default credential chain.")
    s3_secret_access_key: str | None = None
    database_url: str | None = Field(None, description="The results index (SQLAlchemy URL, e.g. postgresql+psycopg://"
                                     "user:pass@host/abstand); default: SQLite in the local store's folder.")
    retention_samples_days: float | None = Field(None, gt=0, description="Per-sample arrays are deleted this many "
                                                 "days after their job ended; unset: kept (retention=keep pins a job).")
    retention_exports_days: float | None = Field(None, gt=0, description="3D files and pictures: days kept after "
                                                 "the job ended; unset: kept.")
    retention_records_days: float | None = Field(None, gt=0, description="The whole job (summary, reports, "
                                                 "manifest): days kept after it ended; unset: kept.")
    presign_expires: int = Field(3600, ge=1, description="Lifetime of presigned artifact URLs (s).")

    api_keys: str = Field("", description="'key1:tenant-a,key2:tenant-b'; empty = auth off (logged loudly).")
    max_upload_bytes: int = Field(512 * 1024 * 1024, ge=1, description="Largest request body accepted (bytes).")

    soft_time_limit: int = Field(1800, ge=1, description="A job past this many seconds fails with the reason.")
    hard_time_limit: int = Field(1860, ge=1, description="The worker child is killed past this (s).")
    visibility_timeout: int = Field(3600, ge=1, description="Redis redelivers an unacked job after this (s).")
    max_deliveries: int = Field(3, ge=1, description="Starts of one job whose worker died before it fails.")
    heartbeat_interval: float = Field(5.0, gt=0, description="A running job renews its lease this often (s).")
    heartbeat_timeout: float = Field(30.0, gt=0, description="A lease not renewed for this long = worker dead.")
    watchdog_interval: float = Field(10.0, gt=0, description="How often each worker looks for dead jobs (s).")
    progress_interval: float = Field(0.5, gt=0, description="Progress is written at most this often (s).")
    storage_attempts: int = Field(4, ge=1, description="Tries of one storage call before the job fails.")
    storage_backoff: float = Field(1.0, ge=0, description="First retry delay (s); doubles each try.")
    record_ttl: int = Field(7 * 24 * 3600, ge=60, description="Live job records in Redis expire after (s).")
    surface_cache_bytes: int = Field(256 * 1024 * 1024, ge=0, description="Loaded input surfaces each worker "
                                     "process keeps, by file sha256 (LRU; 0 = off): a repeated nominal is parsed once.")
    split_samples: int = Field(2_000_000, ge=0, description="A job measuring more samples than this (all "
                                                            "directions) is shared between workers in parts.")
    split_part_samples: int = Field(262_144, ge=256, multiple_of=256,
                                    description="Samples per part of a shared job (a multiple of 256).")
    split_helpers: int = Field(4, ge=0, le=64, description="Helper tasks a shared job queues for other workers.")

    webhook_secret: str | None = Field(None, description="HMAC-SHA256 key signing webhook deliveries; "
                                                         "jobs with a callback_url are refused without it.")
    webhook_attempts: int = Field(5, ge=1, le=20, description="Deliveries tried per job before giving up.")
    webhook_backoff: float = Field(2.0, ge=0, description="Delay before the first retry (s); doubles each try.")
    webhook_timeout: float = Field(10.0, gt=0, le=60, description="One delivery's connect+read limit (s).")
    callback_denied_networks: str = Field(
        DEFAULT_DENIED_NETWORKS, description="Comma-separated CIDRs a callback_url may not resolve into (refused at "
        "submit and at every delivery); default: loopback, link-local, unspecified, multicast, metadata addresses.")
    callback_allowed_networks: str = Field("", description="Comma-separated CIDRs called even when denied above, "
                                                           "e.g. 127.0.0.1/32 for a receiver on the same host.")
    trend_labels: str = Field("part", description="Comma-separated label keys whose series a newly ended job's "
                                                  "point is checked on (trend.alarm webhooks).")

    @field_validator("callback_denied_networks", "callback_allowed_networks")
    @classmethod
    def _networks(cls, value: str) -> str:
        try:
            parse_networks(value)
        except AbstandInputError as exc:
            raise ValueError(str(exc)) from None
        return value

    @model_validator(mode="after")
    def _limits_ordered(self) -> Settings:
        if not self.soft_time_limit < self.hard_time_limit:
            raise ValueError("ABSTAND_SOFT_TIME_LIMIT must be below ABSTAND_HARD_TIME_LIMIT")
        # Redis redelivers an unacked message after the visibility timeout even while it still runs.
        if not self.visibility_timeout > self.hard_time_limit:
            raise ValueError("ABSTAND_VISIBILITY_TIMEOUT must exceed ABSTAND_HARD_TIME_LIMIT")
        # A retry waits in the worker as an unacked countdown message: past the visibility timeout Redis
        # would hand it out twice.
        if self.webhook_attempts > 1 and not self.webhook_backoff * 2 ** (self.webhook_attempts - 2) < \
                self.visibility_timeout:
            raise ValueError("ABSTAND_WEBHOOK_BACKOFF * 2^(ABSTAND_WEBHOOK_ATTEMPTS - 2), the longest webhook retry "
                             "delay, must be below ABSTAND_VISIBILITY_TIMEOUT")
        if not self.heartbeat_interval < self.heartbeat_timeout:
            raise ValueError("ABSTAND_HEARTBEAT_INTERVAL must be below ABSTAND_HEARTBEAT_TIMEOUT")
        self.tenants_by_key()
        return self

    def tenants_by_key(self) -> dict[str, str]:
        """``{api_key: tenant}`` parsed from ``api_keys``; empty when auth is off."""
        mapping: dict[str, str] = {}
        for item in filter(None, (part.strip() for part in self.api_keys.split(","))):
            key, sep, tenant = item.partition(":")
            if not sep or not key or not tenant or "/" in tenant or tenant in (".", "..") or tenant[0] == "_":
                raise ValueError(f"ABSTAND_API_KEYS: {item!r} is not KEY:TENANT (a tenant without '/', not "
                                 "starting with '_': the store's '_' folders are the service's own)")
            mapping[key] = tenant
        return mapping

    @property
    def live_url(self) -> str:
        return self.redis_url or self.broker_url


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings, read from the environment once.

    Raises :class:`AbstandInputError` naming the variable and the problem (the CLI's exit code 2).
    """
    try:
        return Settings()
    except ValidationError as exc:
        problems = "; ".join(
            (f"ABSTAND_{'_'.join(map(str, e['loc'])).upper()}: " if e["loc"] else "") + e["msg"].removeprefix(
                "Value error, ") for e in exc.errors())
        raise AbstandInputError(f"configuration: {problems}") from None
