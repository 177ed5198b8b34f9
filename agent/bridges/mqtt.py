"""MQTT bridge: the agent's alarm states as retained QoS 1 JSON (paho-mqtt).

Topics (``[mqtt]``, ``{robot}`` and ``{axis}`` placeholders):

- ``pwmp/<robot>/alarms/axis<S>``: one axis' current state (:func:`axis_payload`),
  retained, so a subscriber arriving late gets every axis' present state at once (the
  zenoh MQTT plugin has no retained messages);
- ``pwmp/<robot>/localisation``: the localised axis and the active ones, retained;
- ``pwmp/<robot>/agent``: ``{"alive": bool, ...}`` from the agent's liveliness token,
  retained, so an agent that disappears is marked offline;
- ``pwmp/bridge/<client_id>/status``: ``online`` (retained), and the bridge's last
  will ``offline`` (retained), which the broker publishes when the bridge vanishes.

paho's network thread reconnects with a backoff (1 s to ``reconnect_max``); on every
(re)connect the bridge republishes the whole retained state, so a broker restarted
empty has it back. A refused connection (bad credentials, TLS failure) is logged once
per attempt with paho's reason and counted (``mqtt.connect_refused``).

Sparkplug B is not offered: its Python implementations (Eclipse Tahu's ``sparkplug_b``
helpers) are example code without a maintained release on PyPI; see docs/scada.md.
"""

from __future__ import annotations

import json
import logging
import threading

from pwmp.agent.bridges.source import AgentSource, Change
from pwmp.agent.bridges.view import RobotView

log = logging.getLogger("pwmp.bridges.mqtt")
SCHEMA = 1


def axis_payload(view: RobotView, axis: int) -> dict:
    """The retained JSON of one axis: the agent's state, latest values, liveness."""
    return {"v": SCHEMA, "robot": view.name, **view.axis(axis).to_dict(),
            "agent_alive": view.alive, "faulty_axis": view.faulty_axis}


def localisation_payload(view: RobotView) -> dict:
    return {"v": SCHEMA, "robot": view.name, "faulty_axis": view.faulty_axis,
            "active": list(view.active), "several": view.several,
            "agent_alive": view.alive}


def agent_payload(view: RobotView) -> dict:
    return {"v": SCHEMA, "robot": view.name, "alive": view.alive,
            "model_id": view.model_id, "n_axes": view.n_axes}


class MqttBridge:
    """Publishes ``source``'s robots on an MQTT broker (see the module docstring).

    Parameters
    ----------
    source : AgentSource
    settings : pwmp.agent.bridges.config.MqttSettings
    password : str or None
        The broker password (read from ``settings.password_file`` by the caller).
    """

    def __init__(self, source: AgentSource, settings, password: str | None = None):
        self.source, self.settings, self.password = source, settings, password
        self.counters = source.counters
        self.connected = threading.Event()
        self.refused = threading.Event()
        """Set when a connection attempt was refused or failed (logged, counted)."""
        self._client = None

    @property
    def bridge_topic(self) -> str:
        return self.settings.bridge_topic.format(client_id=self.settings.client_id)

    def start(self) -> MqttBridge:
        import paho.mqtt.client as mqtt

        s = self.settings
        host, port, tls = s.host_port
        c = self._client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2,
                                       client_id=s.client_id,
                                       protocol=mqtt.MQTTv311)
        if s.username is not None:
            c.username_pw_set(s.username, self.password)
        if tls:
            c.tls_set(ca_certs=str(s.ca_certificate) if s.ca_certificate else None,
                      certfile=str(s.certificate) if s.certificate else None,
                      keyfile=str(s.private_key) if s.private_key else None)
        c.will_set(self.bridge_topic, "offline", qos=s.qos, retain=True)
        c.reconnect_delay_set(1, max(1, int(s.reconnect_max)))
        c.enable_logger(logging.getLogger("pwmp.bridges.mqtt.paho"))
        c.on_connect, c.on_disconnect = self._on_connect, self._on_disconnect
        c.on_connect_fail = self._on_connect_fail
        self.source.add_listener(self._on_change)
        c.connect_async(host, port, keepalive=s.keepalive)
        c.loop_start()
        log.info("MQTT bridge to %s as %s", s.broker, s.client_id)
        return self

    def stop(self) -> None:
        if self._client is None:
            return
        if self.connected.is_set():
            info = self._client.publish(self.bridge_topic, "offline", qos=self.settings.qos,
                                        retain=True)
            # the connection may have dropped since paho last ran its network loop:
            # then nothing waits, and the broker publishes the last will instead
            if info.rc == 0:
                info.wait_for_publish(timeout=5.0)
        self.connected.clear()           # a disconnection asked for, not a loss
        self._client.disconnect()
        self._client.loop_stop()
        self._client = None

    # ------------------------------------------------------------------ paho callbacks
    def _on_connect(self, client, userdata, flags, reason_code, properties) -> None:
        if reason_code.is_failure:
            self.counters.incr("mqtt.connect_refused")
            self.refused.set()
            log.error("MQTT broker %s refused the connection: %s", self.settings.broker,
                      reason_code)
            return
        self.counters.incr("mqtt.connects")
        log.info("connected to MQTT broker %s; republishing the retained state",
                 self.settings.broker)
        self._publish(self.bridge_topic, "online")
        for robot in self.source.robots:
            self.publish_robot(self.source.view(robot))
        self.connected.set()

    def _on_disconnect(self, client, userdata, flags, reason_code, properties) -> None:
        if self.connected.is_set():
            self.counters.incr("mqtt.disconnects")
            log.warning("MQTT broker %s lost (%s); reconnecting", self.settings.broker,
                        reason_code)
        self.connected.clear()

    def _on_connect_fail(self, client, userdata) -> None:
        self.counters.incr("mqtt.connect_failed")
        self.refused.set()
        log.error("MQTT broker %s unreachable; retrying", self.settings.broker)

    # ------------------------------------------------------------------ publishing
    def _publish(self, topic: str, payload) -> None:
        body = payload if isinstance(payload, str) else json.dumps(payload)
        info = self._client.publish(topic, body, qos=self.settings.qos, retain=True)
        if info.rc != 0:      # queued by paho; republished in full on reconnect anyway
            self.counters.incr("mqtt.publish_deferred")
        else:
            self.counters.incr("mqtt.published")

    def _axis_topic(self, robot: str, axis: int) -> str:
        return self.settings.topic.format(robot=robot, axis=axis)

    def publish_robot(self, view: RobotView) -> None:
        """Every retained topic of one robot."""
        self._publish(self.settings.status_topic.format(robot=view.name),
                      agent_payload(view))
        self._publish(self.settings.localisation_topic.format(robot=view.name),
                      localisation_payload(view))
        for axis in sorted(view.axes):
            self._publish(self._axis_topic(view.name, axis), axis_payload(view, axis))

    def _on_change(self, change: Change) -> None:       # the source's worker thread
        if self._client is None or change.what == "residuals":
            return                  # telemetry stays on zenoh (and in the axis payloads)
        view = change.view
        if change.what in ("alive", "status"):
            self.publish_robot(view)
        elif change.what == "localisation":
            self._publish(self.settings.localisation_topic.format(robot=view.name),
                          localisation_payload(view))
        else:
            for axis in change.axes:
                self._publish(self._axis_topic(view.name, axis), axis_payload(view, axis))
