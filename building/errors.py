"""Error types shared by the ``building`` package.

Every error is a ``ValueError`` subclass: it reports bad *input* (a scenario file, a wire message),
never a bug or a failing resource.
"""

__all__ = ["MessageError", "ScenarioError"]


class ScenarioError(ValueError):
    """A scenario file (or built-in) cannot be read, parsed or validated.

    The message names the source, the field path and the problem, e.g.
    ``paper.toml: walls[2].zones[1]: unknown zone 'nort' (zones: central, west, ...)``.
    """


class MessageError(ValueError):
    """A message received from the bus is malformed or has an unsupported schema version."""
