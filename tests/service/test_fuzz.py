"""Fuzz the API from its own OpenAPI document (schemathesis): whatever arrives, no 5xx but a 503.

Bounded: a few examples per operation, so the run takes seconds. Each case is sent with the tenant's
key (requests reach the routes) and without (auth must refuse cleanly).
"""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

EXAMPLES = 12


def check_case(case) -> None:
    for headers in ({"Authorization": "Bearer key-a"}, {}):
        response = case.call(headers=headers, timeout=30)
        where = f"{case.method} {case.formatted_path}: {response.status_code} {response.text[:300]}"
        assert response.status_code < 500 or response.status_code == 503, where
        if response.status_code >= 400:
            assert response.headers["content-type"][0].startswith("application/problem+json"), where
            assert response.json()["type"].startswith("/problems/"), where
        else:
            case.validate_response(response, checks=[not_a_server_error])


def test_no_generated_request_gets_a_server_error(api_url):
    schema = schemathesis.openapi.from_url(f"{api_url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert {op.label for op in operations} >= {"POST /v1/jobs", "GET /v1/jobs/{job_id}", "POST /v1/presets:validate"}
    for operation in operations:
        @given(case=operation.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        def fuzz(case):
            check_case(case)

        fuzz()
