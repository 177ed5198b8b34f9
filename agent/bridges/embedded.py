"""The SCADA bridges inside another process: ``pwmp agent`` with ``[opcua]``/``[mqtt]``
in its file, and ``pwmp demo --scada``.

:class:`OpcUaThread` serves an :class:`~.opcua.OpcUaBridge` from a thread with its
own asyncio event loop; :class:`EmbeddedBridges` runs the OPC UA and the MQTT bridge
on one :class:`~.source.AgentSource` over a zenoh session it is given (the agent's
own: a session delivers its own publications, liveliness tokens and queryable
replies to itself, so the bridges see the agent as any other client does).
"""

from __future__ import annotations

import asyncio
import logging
import threading

from pwmp.models.core.errors import PwmpError

log = logging.getLogger("pwmp.bridges")


def quiet_asyncua(level: int = logging.WARNING) -> None:
    """asyncua logs every node of the standard address space at INFO (seconds of it)
    and warns of every optional attribute it does not copy when instantiating a type:
    its loggers at ``level`` (at least the root's), the copier's at ERROR."""
    logging.getLogger("asyncua").setLevel(max(level, logging.getLogger().level))
    logging.getLogger("asyncua.common.copy_node_util").setLevel(logging.ERROR)


class BridgeStartError(PwmpError):
    """A bridge that could not start (its port taken, its certificates unusable...)."""


class OpcUaThread:
    """:func:`.opcua.serve` of ``bridge`` on ``session`` in a thread with its own
    event loop: the server first, then the bridge's source, so no change is missed.

    :meth:`start` returns once the server listens (asyncua builds the standard address
    space first: seconds, more on a loaded machine), or raises what stopped it (a
    :class:`PwmpError` as it is, anything else as :class:`BridgeStartError`).
    """

    def __init__(self, bridge, session):
        self.bridge, self.session = bridge, session
        self.loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, name="pwmp-opcua", daemon=True)

    def _run(self) -> None:
        from pwmp.agent.bridges.opcua import serve

        async def main():
            self.loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            await serve(self.bridge, self.session, self._stop, self._ready.set)
        try:
            asyncio.run(main())
        except BaseException as exc:        # raised again by start()
            self._error = exc
            self._ready.set()

    def start(self, timeout: float = 120.0) -> OpcUaThread:
        self._thread.start()
        if not self._ready.wait(timeout):
            raise BridgeStartError(f"the OPC UA server did not start within {timeout:g} s")
        if self._error is not None:
            if isinstance(self._error, PwmpError):
                raise self._error
            raise BridgeStartError(f"OPC UA server on {self.bridge.settings.endpoint}: "
                                   f"{self._error}")
        return self

    def settled(self, timeout: float = 10.0) -> None:
        """Every change handed to the bridge so far is in its address space."""
        asyncio.run_coroutine_threadsafe(self.bridge.settled(), self.loop).result(timeout)

    def stop(self, timeout: float = 30.0) -> None:
        if self.loop is not None and self._stop is not None and self._thread.is_alive():
            self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=timeout)


class EmbeddedBridges:
    """The OPC UA and/or MQTT bridge of ``cfg``'s robots, sharing one source.

    Parameters
    ----------
    cfg : pwmp.agent.bridges.config.BridgeConfig
        Robots, prefix, command timeout, ``metrics`` (the bridges' own endpoint).
    opcua, mqtt : OpcUaSettings, MqttSettings or None
        The bridges to run (None: not that one).
    quiet : int
        Level of asyncua's loggers (:func:`quiet_asyncua`).
    """

    def __init__(self, cfg, opcua=None, mqtt=None, quiet: int = logging.WARNING):
        self.cfg, self.opcua, self.mqtt, self.quiet = cfg, opcua, mqtt, quiet
        self.source = None
        self._opcua: OpcUaThread | None = None
        self._mqtt = None
        self._metrics = None

    def start(self, session) -> EmbeddedBridges:
        """Start the bridges on ``session``; on failure, stop what started and raise."""
        from pwmp.agent.bridges.source import AgentSource

        self.source = AgentSource(self.cfg.robots, self.cfg.prefix, timeout=self.cfg.timeout)
        try:
            if self.mqtt is not None:
                from pwmp.agent.bridges.config import mqtt_password
                from pwmp.agent.bridges.mqtt import MqttBridge

                self._mqtt = MqttBridge(self.source, self.mqtt,
                                        mqtt_password(self.mqtt)).start()
            if self.opcua is not None:
                from pwmp.agent.bridges.opcua import OpcUaBridge
                from pwmp.agent.bridges.opcua_security import user_manager

                quiet_asyncua(self.quiet)
                bridge = OpcUaBridge(self.source, self.opcua, user_manager(self.opcua))
                self._opcua = OpcUaThread(bridge, session).start()   # starts the source
            else:
                self.source.start(session)
            if self.cfg.metrics.port is not None:
                from pwmp.agent.bridges.metrics import BridgeCollector, serve

                m = self.cfg.metrics
                self._metrics, _ = serve(BridgeCollector(self.source), m.port, m.address)
        except BaseException:
            self.stop()
            raise
        log.info("bridges of %s: %s", ", ".join(self.cfg.robots), ", ".join(self.describe()))
        return self

    def describe(self) -> list[str]:
        """One line per running bridge: where a client finds it."""
        out = []
        if self._opcua is not None:
            out.append(f"OPC UA {self.opcua.endpoint}")
        if self._mqtt is not None:
            out.append(f"MQTT {self.mqtt.broker}")
        if self._metrics is not None:
            out.append(f"metrics http://{self.cfg.metrics.address}:"
                       f"{self._metrics.server_port}/metrics")
        return out

    def stop(self) -> None:
        if self._metrics is not None:
            self._metrics.shutdown()
            self._metrics = None
        if self._opcua is not None:
            self._opcua.stop()           # the source too (serve stops it)
            self._opcua = None
        elif self.source is not None:
            self.source.stop()
        if self._mqtt is not None:
            self._mqtt.stop()
            self._mqtt = None


def start_agent_bridges(cfg, session) -> EmbeddedBridges | None:
    """The bridges an agent's configuration asks for (``cfg.bridges``), started on the
    agent's ``session``; None when it asks for none."""
    if cfg.bridges is None:
        return None
    from pwmp.agent.bridges.config import agent_bridge_config

    b = cfg.bridges
    return EmbeddedBridges(agent_bridge_config(cfg), b.opcua, b.mqtt).start(session)
