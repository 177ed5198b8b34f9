"""``pwmp agent --config agent.toml``: the streaming edge agent on Eclipse Zenoh."""

from agent.runtime import add_arguments, run

__all__ = ["add_arguments", "run"]
