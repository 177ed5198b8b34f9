"""Prometheus metrics of the agent's status and of a bridge (prometheus_client).

:class:`StatusCollector` turns ``agent/status`` bodies (``docs/wire.md``) into metric
families at scrape time; it takes a callable ``statuses() -> {robot: body or None}``,
so the same collector serves the agent (its own status dicts, in-process) and the
bridges (a status query per robot over zenoh). :class:`BridgeCollector` adds the
bridge's own counters. :func:`serve` starts the HTTP endpoint on its own registry.

Metric names (``docs/scada.md`` lists them with their labels):

==================================  =======  ==========================================
``pwmp_agent_up``                   gauge    1 while the robot's agent answers
``pwmp_uptime_seconds``             gauge    agent uptime
``pwmp_model_info``                 gauge    1, label ``model_id``
``pwmp_samples_in_total``           counter  messages in, by ``stream``
``pwmp_samples_processed_total``    counter  samples through the pipeline
``pwmp_samples_rejected_total``     counter  rejected messages, by ``reason``
``pwmp_samples_dropped_total``      counter  join drops, by ``stream`` and ``reason``
``pwmp_queue_depth``                gauge    input queue depth (``pwmp_queue_capacity``)
``pwmp_lag_seconds``                gauge    input queue wait, ``stat`` last / max
``pwmp_alarm_active``               gauge    1 while the axis is in alarm, by ``axis``
``pwmp_alarm_unacknowledged``       gauge    1 while the axis' alarm is unacknowledged
``pwmp_alarm_latched``              gauge    1 while the axis' alarm is latched
``pwmp_commands_total``             counter  operator commands, by ``command``
``pwmp_bridge_alarms_total``        counter  alarm activations the bridge saw, by axis
``pwmp_bridge_total``               counter  bridge counters, by ``counter``
``pwmp_bridge_queue_depth``         gauge    bridge input queue depth
==================================  =======  ==========================================
"""

from __future__ import annotations

from prometheus_client.core import CollectorRegistry, CounterMetricFamily, GaugeMetricFamily

ACTIVE = ("active", "clearing")


def _flat(prefix: str, value, out: dict) -> None:
    for key, v in (value or {}).items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[(prefix, key)] = v


def status_families(statuses: dict) -> list:
    """Metric families of ``{robot: status body or None}`` (None: agent down)."""
    f = {
        "up": GaugeMetricFamily("pwmp_agent_up", "1 while the agent answers", labels=["robot"]),
        "uptime": GaugeMetricFamily("pwmp_uptime_seconds", "agent uptime", labels=["robot"]),
        "model": GaugeMetricFamily("pwmp_model_info", "the robot's model",
                                   labels=["robot", "model_id"]),
        "in": CounterMetricFamily("pwmp_samples_in", "input messages",
                                  labels=["robot", "stream"]),
        "processed": CounterMetricFamily("pwmp_samples_processed", "processed samples",
                                         labels=["robot"]),
        "rejected": CounterMetricFamily("pwmp_samples_rejected", "rejected messages",
                                        labels=["robot", "reason"]),
        "dropped": CounterMetricFamily("pwmp_samples_dropped", "join drops",
                                       labels=["robot", "stream", "reason"]),
        "depth": GaugeMetricFamily("pwmp_queue_depth", "input queue depth", labels=["robot"]),
        "capacity": GaugeMetricFamily("pwmp_queue_capacity", "input queue capacity",
                                      labels=["robot"]),
        "lag": GaugeMetricFamily("pwmp_lag_seconds", "input queue wait",
                                 labels=["robot", "stat"]),
        "active": GaugeMetricFamily("pwmp_alarm_active", "axis in alarm",
                                    labels=["robot", "axis"]),
        "unacked": GaugeMetricFamily("pwmp_alarm_unacknowledged", "alarm unacknowledged",
                                     labels=["robot", "axis"]),
        "latched": GaugeMetricFamily("pwmp_alarm_latched", "alarm latched",
                                     labels=["robot", "axis"]),
        "commands": CounterMetricFamily("pwmp_commands", "operator commands",
                                        labels=["robot", "command"]),
    }
    for robot, s in sorted(statuses.items()):
        f["up"].add_metric([robot], 0.0 if s is None else 1.0)
        if s is None:
            continue
        f["uptime"].add_metric([robot], float(s.get("uptime_s") or 0.0))
        f["model"].add_metric([robot, str(s.get("model_id", ""))], 1.0)
        samples = s.get("samples", {})
        for stream, n in (samples.get("in") or {}).items():
            f["in"].add_metric([robot, stream], n)
        f["processed"].add_metric([robot], samples.get("processed", 0))
        for reason, n in (samples.get("rejected") or {}).items():
            f["rejected"].add_metric([robot, reason], n)
        for stream, reasons in (samples.get("dropped") or {}).items():
            for reason, n in reasons.items():
                f["dropped"].add_metric([robot, stream, reason], n)
        q = s.get("queue") or {}
        f["depth"].add_metric([robot], q.get("depth", 0))
        f["capacity"].add_metric([robot], q.get("capacity", 0))
        for stat, v in (s.get("lag_s") or {}).items():
            if isinstance(v, (int, float)):
                f["lag"].add_metric([robot, stat], v)
        for ax in s.get("axes") or []:
            labels = [robot, str(ax.get("axis"))]
            f["active"].add_metric(labels, float(ax.get("condition") in ACTIVE))
            f["unacked"].add_metric(labels, float(ax.get("acked") is False))
            f["latched"].add_metric(labels, float(bool(ax.get("latched"))))
        for command, n in (s.get("commands") or {}).items():
            f["commands"].add_metric([robot, command], n)
    return list(f.values())


class StatusCollector:
    """Collector of ``statuses()`` (see :func:`status_families`)."""

    def __init__(self, statuses):
        self.statuses = statuses

    def collect(self):
        yield from status_families(self.statuses())


class BridgeCollector:
    """The agent statuses (queried over zenoh) plus the bridge's own counters."""

    def __init__(self, source):
        self.source = source

    def collect(self):
        yield from status_families({r: self.source.query_status(r)
                                    for r in self.source.robots})
        alarms = CounterMetricFamily("pwmp_bridge_alarms", "alarm activations seen",
                                     labels=["robot", "axis"])
        other = CounterMetricFamily("pwmp_bridge", "bridge counters", labels=["counter"])
        for name, n in sorted(self.source.counters.snapshot().items()):
            if name.startswith("alarms."):
                _, robot, axis = name.split(".", 2)
                alarms.add_metric([robot, axis], n)
            else:
                other.add_metric([name], n)
        depth = GaugeMetricFamily("pwmp_bridge_queue_depth", "bridge input queue depth")
        depth.add_metric([], self.source.queue_depth())
        yield from (alarms, other, depth)


def serve(collector, port: int, address: str = "127.0.0.1"):
    """Start the ``/metrics`` endpoint of ``collector``; returns (server, thread)."""
    from prometheus_client import start_http_server

    registry = CollectorRegistry()
    registry.register(collector)
    return start_http_server(port, addr=address, registry=registry)
