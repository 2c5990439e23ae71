"""Cross-field config rules that name the keys they are about.

A pydantic model validator can only fail as a whole (its location is the model), so a rule such as
"workspace_min[2] must be below workspace_max[2]" raises ``KeyProblems`` with paths relative to the
model that checks it; feedd.config prefixes them with the model's own path when it formats errors.
It lives apart from feedd.config because feedd.inputs.settings needs it and feedd.config imports that.
"""

from __future__ import annotations

import ipaddress


class KeyProblems(ValueError):
    """One or more (relative key path, message) pairs found by a model's cross-field rule."""

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        super().__init__("; ".join(f"{path}: {message}" for path, message in problems))
        self.problems = problems


def raise_problems(problems: list[tuple[str, str]]) -> None:
    if problems:
        raise KeyProblems(problems)


def is_loopback_host(host: str) -> bool:
    """True for addresses only this machine can reach; a host name other than localhost may resolve
    anywhere, so it counts as reachable (api.access uses this rule too)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
