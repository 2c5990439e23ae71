"""The container's healthcheck: ``python -m api.healthcheck`` exits 0 when the status route answers.

It reads the same configuration as ``feedd run`` (FEEDD_* variables included), so it knows the port
and a token; a bind to every interface is checked on loopback.
"""

from __future__ import annotations

import sys

import httpx

from feedd.config import load_config

TIMEOUT_S = 5.0


def status_url(host: str, port: int) -> str:
    if host in ("0.0.0.0", "", "*"):
        host = "127.0.0.1"
    elif host == "::":
        host = "[::1]"
    elif ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return f"http://{host}:{port}/api/v1/status"


def main() -> int:
    api = load_config().api
    tokens = (*api.viewer_tokens, *api.operator_tokens)
    headers = {"Authorization": f"Bearer {tokens[0]}"} if tokens else {}
    url = status_url(api.host, api.port)
    try:
        response = httpx.get(url, headers=headers, timeout=TIMEOUT_S)
    except httpx.HTTPError as err:
        print(f"unhealthy: {url}: {err}", file=sys.stderr)
        return 1
    if response.status_code != 200:
        print(f"unhealthy: {url} answered {response.status_code}", file=sys.stderr)
        return 1
    state = response.json().get("state")
    print(f"healthy: {state}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
