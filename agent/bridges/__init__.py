"""SCADA bridges: the agent's zenoh outputs for clients that do not speak zenoh.

- :mod:`.view`: what a bridge knows of each robot (pure: folds the agent's messages);
- :mod:`.source`: the zenoh side both bridges share (subscriptions, liveliness, status,
  the operator commands);
- :mod:`.conditions`: OPC UA Part 9 condition states and the shelving state machine (pure);
- :mod:`.opcua` / :mod:`.opcua_space` / :mod:`.opcua_methods`: the OPC UA Alarms &
  Conditions server (asyncua), its address space, its Part 9 methods;
- :mod:`.mqtt`: retained JSON state on an MQTT broker (paho-mqtt);
- :mod:`.metrics`: Prometheus metrics of the agent's status and of a bridge;
- :mod:`.config`: the ``[opcua]``, ``[mqtt]``, ``[bridge]``, ``[metrics]`` sections of a
  TOML file (a bridge's or the agent's own);
- :mod:`.embedded`: the bridges inside ``pwmp agent`` and ``pwmp demo --scada``;
- :mod:`.broker`: the demo's throw-away mosquitto.

The agent's runtime imports none of this unless its file has ``[opcua]``/``[mqtt]``
(its parser reads them with :mod:`.config`, stdlib only); asyncua, paho-mqtt and
prometheus_client are imported only by the modules that need them (the ``[scada]``
extra).
"""
