"""One router per resource of the API (``/api/v1/<resource>``), the health endpoints and the websockets.

Reads are ``async``: they take well under a millisecond (SQLite's read connections never wait for a
commit in WAL mode, the twin's state is in memory) and run on the event loop without a thread hop.
Writes are plain functions, run on FastAPI's worker threads: a commit may wait for the disk.
"""
