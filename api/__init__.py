"""feedd's service: REST and WebSocket API, Prometheus metrics and the caregiver dashboard.

Imports feedd only (never sim). ``serve_api`` runs it inside the daemon's event loop; ``create_app``
builds the FastAPI app for tests.
"""
