"""The service's core: job specs and ids, running a job, manifests, storage, uploads, settings, callbacks,
batches, the live state, metrics and a send-only task producer.

No queue consumer or HTTP code here: ``worker/`` (Celery) and ``api/`` (FastAPI) are thin adapters on
top of this package, and neither imports the other. Importing this package does not load the distance
engine (the API process never needs it): :func:`run_job` imports the pipeline when it runs.
"""

from services.errors import WebhookSignatureError
from services.jobs.inputs import check_input_file, input_name, sanitised_name
from services.jobs.manifests import (
    MANIFEST_VERSION,
    accepted_not_ended,
    build_manifest,
    exports_failed,
    exports_stored,
    exports_writing,
    forget_accepted,
    read_accepted,
    read_manifest,
    read_webhook,
    status_from_manifest,
    write_accepted,
    write_json,
    write_manifest,
)
from services.jobs.run import Inputs, Retrying, fetch_inputs, run_job
from services.jobs.signature import sign_webhook, verify_webhook
from services.jobs.spec import (
    STATES,
    TERMINAL,
    UPLOAD_PREFIX,
    JobSpec,
    accepted_key,
    artifact_key,
    id_floor,
    input_key,
    job_prefix,
    job_preset,
    job_record_key,
    jobs_prefix,
    manifest_key,
    new_job_id,
    now,
    tenant_prefix,
    upload_key,
    webhook_key,
)
from services.stages import job_stages, overall_fraction

__all__ = [
    "MANIFEST_VERSION", "STATES", "TERMINAL", "UPLOAD_PREFIX", "Inputs", "JobSpec", "Retrying", "accepted_key",
    "accepted_not_ended", "artifact_key", "forget_accepted", "job_record_key", "read_accepted", "write_accepted",
    "build_manifest", "exports_failed", "exports_stored", "exports_writing",
    "fetch_inputs", "id_floor", "input_key", "job_prefix", "job_preset", "job_stages",
    "jobs_prefix", "manifest_key", "new_job_id", "now", "overall_fraction", "read_manifest", "read_webhook",
    "run_job", "status_from_manifest", "tenant_prefix", "upload_key", "webhook_key", "write_json",
    "write_manifest", "WebhookSignatureError", "sign_webhook", "verify_webhook", "check_input_file", "input_name",
    "sanitised_name",
]
