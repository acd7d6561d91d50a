"""``python -m orchestrator`` is the ``zonempc`` command."""

from orchestrator.cli import main

main()
