"""Property-based tests of the REST APIs from their own OpenAPI documents (schemathesis,
in-process over ASGI): no 500, every status, content type, header and body as the
document says, and schema-violating requests refused. The gateway (the public API)
and the three stage services.

Not checked: that every schema-valid request is accepted (schemathesis's
``positive_data_acceptance``): what a window means is more than its JSON schema
can say (frame times inside the window, detections inside the image, a lens that
can be inverted, a map file that parses, state records that decode), and those
requests get their 422s. A stage service may answer 503 (documented: it holds
another map than the one a request names and has no registry to fetch it from).
"""

from __future__ import annotations

from typing import Any

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from services.augmentation.app import create_app as augmentation_app
from services.gateway.app import create_app as gateway_app
from services.gateway.settings import GatewaySettings
from services.grounding.app import create_app as grounding_app
from services.perception.app import create_app as perception_app

EXAMPLES = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.data_too_large])
gateway = schemathesis.openapi.from_asgi("/openapi.json", gateway_app(GatewaySettings(grpc_port=0)))
grounding = schemathesis.openapi.from_asgi("/openapi.json", grounding_app())
perception = schemathesis.openapi.from_asgi("/openapi.json", perception_app())
augmentation = schemathesis.openapi.from_asgi("/openapi.json", augmentation_app())


@gateway.parametrize()
@EXAMPLES
def test_the_gateway_keeps_its_document(case: schemathesis.Case) -> None:
    case.call_and_validate(excluded_checks=[positive_data_acceptance])


def _stage(case: schemathesis.Case) -> None:
    from schemathesis.checks import not_a_server_error

    response: Any = case.call_and_validate(
        excluded_checks=[positive_data_acceptance, not_a_server_error])
    assert response.status_code < 500 or response.status_code == 503, response.text


@grounding.parametrize()
@EXAMPLES
def test_the_grounding_service_keeps_its_document(case: schemathesis.Case) -> None:
    _stage(case)


@perception.parametrize()
@EXAMPLES
def test_the_perception_service_keeps_its_document(case: schemathesis.Case) -> None:
    _stage(case)


@augmentation.parametrize()
@EXAMPLES
def test_the_augmentation_service_keeps_its_document(case: schemathesis.Case) -> None:
    _stage(case)
