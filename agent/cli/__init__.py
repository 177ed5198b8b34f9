"""Agent verbs of the ``pwmp`` command."""
