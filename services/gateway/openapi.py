"""The gateway's OpenAPI 3.1 document.

Regenerate the committed copy with ``python -m services.gateway.openapi > openapi.json``.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from services.gateway.app import create_app
from services.gateway.settings import GatewaySettings


def openapi_document() -> dict[str, Any]:
    """The document ``GET /openapi.json`` serves (independent of the environment)."""
    return create_app(GatewaySettings()).openapi()


def render() -> str:
    """The committed ``openapi.json`` text: sorted keys, 2-space indent, trailing newline."""
    return json.dumps(openapi_document(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
