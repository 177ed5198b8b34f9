"""pwmp.agent: watch online (streaming detector and Eclipse Zenoh edge agent).

Modules imported on the agent's runtime path use numpy and msgpack only.
"""
