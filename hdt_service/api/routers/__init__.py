"""One router per resource of the API (``/api/v1/<resource>``), the health endpoints and the websockets."""
