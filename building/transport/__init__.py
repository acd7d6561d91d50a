"""The transport: the bus interface the node state machines use (``base``), its Zenoh implementation
(``zenohbus``, over the session helpers of ``bus``), the in-memory bus for tests (``memory``), the
Python thread state of Zenoh's threads (``threadstate``) and process helpers (``proc``).
"""
