"""The transport: Zenoh sessions and callbacks (``bus``), the in-memory bus for tests (``memory``), the
Python thread state of Zenoh's threads (``threadstate``) and process helpers (``proc``).
"""
