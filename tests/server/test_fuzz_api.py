# test_fuzz_api.py: schemathesis against the app's OpenAPI schema, every route, with the FakePool injected as the
# route tests do (app/api/deps.py): no 5xx, and every response conforms to what the schema says (status codes,
# content types, bodies). Bounded by FUZZ_EXAMPLES per route so the whole file stays near 40 s on a loaded machine.
from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import (content_type_conformance, not_a_server_error, response_schema_conformance,
                                 status_code_conformance)

from app.api.deps import get_pool
from app.main import create_app
from tests.conftest import FakePool, test_settings

FUZZ_EXAMPLES = 25  # per route and phase
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


def _app():
    """The app as the route tests build it, over a folder of its own (made at import: the schema is loaded then)."""
    folder = Path(tempfile.mkdtemp(prefix="shearwater-fuzz-"))
    atexit.register(shutil.rmtree, folder, True)
    app = create_app(test_settings(folder, allowed_hosts=["testserver", "localhost", "127.0.0.1"]))
    pool = FakePool(ranks=2)
    app.dependency_overrides[get_pool] = lambda: pool
    return app


schema = schemathesis.openapi.from_asgi("/openapi.json", _app())


@schema.parametrize()
@settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.function_scoped_fixture])
def test_every_route_answers_within_its_schema(case):
    case.call_and_validate(checks=CHECKS)
