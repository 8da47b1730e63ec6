"""`--backbone openpi`: a policy served over OpenPI's websocket protocol (OpenPI's `serve_policy.py`, or
`rcrm-harness serve`). The protocol and the client are the core's serving (`harness/serving/client.py`); this is the
backbone a user names, registered like any other built-in."""

from __future__ import annotations

from harness.serving.client import RemoteBackbone


class OpenPI(RemoteBackbone):
    name = "openpi"
    version = "1.0"
    summary = "a policy served over OpenPI's websocket protocol (OpenPI serve_policy.py, or rcrm-harness serve)"
    extra = "openpi"
