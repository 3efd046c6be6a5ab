"""Property-based tests of the REST API from its own OpenAPI document (schemathesis,
in-process over ASGI): no 5xx, every status, content type, header and body as the
document says, and schema-violating requests refused.

Not checked: that every schema-valid request is accepted (schemathesis's
``positive_data_acceptance``): what a window means is more than its JSON schema
can say (frame times inside the window, detections inside the image, a lens that
can be inverted, a map file that parses), and those requests get their 422s.
"""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings

APP = create_app(GatewaySettings(grpc_port=0))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


@schema.parametrize()
@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.data_too_large])
def test_the_api_keeps_its_document(case: schemathesis.Case) -> None:
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
