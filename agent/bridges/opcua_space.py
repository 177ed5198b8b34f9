"""The OPC UA address space of the bridge (asyncua): robots, axes, alarm conditions.

::

    Objects/PWMP                                  (FolderType, urn:pwmp:scada)
      <robot>/                                    (BaseObjectType, EventNotifier)
        AgentAlive        Boolean                 (Bad_NoCommunication while gone)
        LocalisedAxis     Int32                   (0: none)
        ModelId           String
        Axis<S>/                                  (BaseObjectType, HasCondition ->)
          M, Eta, Ratio   Double                  (latest residual telemetry)
          Alarm           AlarmConditionType      (Part 9: see docs/scada.md)
            ActiveState, AckedState, LatchedState, ShelvingState, Retain, ...
            Acknowledge, Reset, ShelvingState/{TimedShelve, OneShotShelve, Unshelve}

Nodes of one robot are made when the agent's status says how many axes it has.
``Objects/PWMP/<robot>`` HasNotifier-chains to the Server object, the one clients
subscribe to for events.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from asyncua import ua
from asyncua.common.instantiate_util import instantiate

NS_URI = "urn:pwmp:scada"

#: browse paths of the condition's fields written on every change (ns 0 names)
STATE_VARIABLES = ("ActiveState", "AckedState", "LatchedState", "EnabledState")


@dataclass
class ConditionNodes:
    """One axis' AlarmConditionType instance and the nodes the bridge writes."""

    robot: str
    axis: int
    node: object                           # the condition (its NodeId is ConditionId)
    source: object                         # Axis<S>: SourceNode
    shelving: object                       # ShelvingState object
    fields: dict = field(default_factory=dict)   # "ActiveState/Id" -> Node
    methods: dict = field(default_factory=dict)  # method NodeId -> name


@dataclass
class AxisNodes:
    M: object
    Eta: object
    Ratio: object
    condition: ConditionNodes


@dataclass
class RobotNodes:
    obj: object
    alive: object
    localised: object
    model_id: object
    axes: dict = field(default_factory=dict)


def qn(name: str) -> ua.QualifiedName:
    """A Part 9 browse name (namespace 0)."""
    return ua.QualifiedName(name, 0)


async def _children_by_path(node, prefix: str = "", out: dict | None = None) -> dict:
    out = {} if out is None else out
    for child in await node.get_children(refs=ua.ObjectIds.HierarchicalReferences):
        name = (await child.read_browse_name()).Name
        path = f"{prefix}{name}"
        if await child.read_node_class() == ua.NodeClass.Variable:
            out[path] = child
        await _children_by_path(child, path + "/", out)
    return out


async def _two_state(parent, idx: int, name: str, false: str, true: str) -> None:
    """An optional TwoStateVariableType child (``name`` with ``Id``, True/FalseState)."""
    ttype = parent.new_node(parent.session, ua.NodeId(ua.ObjectIds.TwoStateVariableType))
    (first, *_) = await instantiate(parent, ttype, bname=qn(name),
                                    dname=ua.LocalizedText(name), idx=idx,
                                    instantiate_optional=False)
    var = parent.new_node(parent.session, first)
    await var.add_property(ua.NodeId(0, idx), qn("TrueState"), ua.LocalizedText(true))
    await var.add_property(ua.NodeId(0, idx), qn("FalseState"), ua.LocalizedText(false))


async def add_condition(server, idx: int, axis_obj, robot: str, axis: int,
                        max_time_shelved_ms: float, methods: dict) -> ConditionNodes:
    """``Axis<S>/Alarm``: an AlarmConditionType instance with LatchedState,
    ShelvingState and Reset added to the mandatory children; ``methods`` maps a
    Part 9 method name to the server's async callback, linked on the instance's
    method nodes (the type's method nodes are linked once, by the server)."""
    cond = await axis_obj.add_object(idx, "Alarm",
                                     objecttype=ua.ObjectIds.AlarmConditionType,
                                     instantiate_optional=False)
    await _two_state(cond, idx, "LatchedState", "Unlatched", "Latched")
    shelving = await cond.add_object(ua.NodeId(0, idx), qn("ShelvingState"),
                                     objecttype=ua.ObjectIds.ShelvedStateMachineType,
                                     instantiate_optional=False)
    await cond.add_property(ua.NodeId(0, idx), qn("MaxTimeShelved"),
                            ua.Variant(float(max_time_shelved_ms), ua.VariantType.Double),
                            datatype=ua.NodeId(ua.ObjectIds.Duration))
    reset = await cond.add_method(ua.NodeId(0, idx), qn("Reset"), methods["Reset"], [], [])
    await axis_obj.add_reference(cond, ua.ObjectIds.HasCondition, bidirectional=False)
    nodes = ConditionNodes(robot, axis, cond, axis_obj, shelving)
    nodes.fields = await _children_by_path(cond)
    nodes.methods[reset.nodeid] = "Reset"
    for owner in (cond, shelving):
        for child in await owner.get_children(refs=ua.ObjectIds.HasComponent,
                                              nodeclassmask=ua.NodeClass.Method):
            name = (await child.read_browse_name()).Name
            if name in methods:
                server.link_method(child, methods[name])
                nodes.methods[child.nodeid] = name
    names = {"ConditionName": (f"{robot} axis {axis}", ua.VariantType.String),
             "SourceName": (f"{robot}/axis{axis}", ua.VariantType.String),
             "SourceNode": (axis_obj.nodeid, ua.VariantType.NodeId),
             "EventType": (ua.NodeId(ua.ObjectIds.AlarmConditionType),
                           ua.VariantType.NodeId),
             "ConditionClassId": (ua.NodeId(ua.ObjectIds.ProcessConditionClassType),
                                  ua.VariantType.NodeId),
             "ConditionClassName": (ua.LocalizedText("ProcessConditionClass"),
                                    ua.VariantType.LocalizedText),
             "ActiveState/TrueState": (ua.LocalizedText("Active"),
                                       ua.VariantType.LocalizedText),
             "ActiveState/FalseState": (ua.LocalizedText("Inactive"),
                                        ua.VariantType.LocalizedText)}
    for path, (value, vt) in names.items():
        if path in nodes.fields:
            await nodes.fields[path].write_value(ua.Variant(value, vt))
    return nodes


async def add_robot(idx: int, root, robot: str) -> RobotNodes:
    obj = await root.add_object(idx, robot)
    await obj.set_event_notifier([ua.EventNotifier.SubscribeToEvents])
    alive = await obj.add_variable(idx, "AgentAlive", False, ua.VariantType.Boolean)
    localised = await obj.add_variable(idx, "LocalisedAxis", 0, ua.VariantType.Int32)
    model_id = await obj.add_variable(idx, "ModelId", "", ua.VariantType.String)
    return RobotNodes(obj, alive, localised, model_id)


async def add_axis(server, idx: int, robot_nodes: RobotNodes, robot: str, axis: int,
                   max_time_shelved_ms: float, methods: dict) -> AxisNodes:
    obj = await robot_nodes.obj.add_object(idx, f"Axis{axis}")
    await obj.set_event_notifier([ua.EventNotifier.SubscribeToEvents])
    await robot_nodes.obj.add_reference(obj, ua.ObjectIds.HasEventSource,
                                        bidirectional=False)
    values = [await obj.add_variable(idx, name, float("nan"), ua.VariantType.Double)
              for name in ("M", "Eta", "Ratio")]
    cond = await add_condition(server, idx, obj, robot, axis, max_time_shelved_ms,
                               methods)
    if "InputNode" in cond.fields:
        await cond.fields["InputNode"].write_value(ua.Variant(values[2].nodeid,
                                                              ua.VariantType.NodeId))
    return AxisNodes(*values, condition=cond)


async def add_root(server, idx: int):
    root = await server.nodes.objects.add_folder(idx, "PWMP")
    await root.set_event_notifier([ua.EventNotifier.SubscribeToEvents])
    await server.nodes.server.add_reference(root, ua.ObjectIds.HasNotifier,
                                            bidirectional=False)
    return root


def _show(value):
    if isinstance(value, ua.LocalizedText):
        return repr(value.Text)
    if isinstance(value, ua.NodeId):
        return value.to_string()
    if isinstance(value, ua.StatusCode):
        return value.name
    if isinstance(value, list) and value and isinstance(value[0], ua.Argument):
        return "[" + ", ".join(a.Name for a in value) + "]"
    if hasattr(value, "isoformat"):
        return value.isoformat(timespec="milliseconds")
    return repr(value)


async def dump(node, depth: int = 0, max_depth: int = 6) -> list[str]:
    """Indented browse of ``node`` (name, class, value, a bad status): docs/scada.md's
    listing. A child reached by two references (HasComponent and HasEventSource) is
    listed once."""
    lines, seen = [], set()
    for child in await node.get_children(refs=ua.ObjectIds.HierarchicalReferences):
        if child.nodeid in seen:
            continue
        seen.add(child.nodeid)
        name = (await child.read_browse_name()).Name
        cls = await child.read_node_class()
        text = f"{'  ' * depth}{name} ({cls.name})"
        if cls == ua.NodeClass.Variable:
            dv = await child.read_data_value(raise_on_bad_status=False)
            text += f" = {_show(dv.Value.Value if dv.Value is not None else None)}"
            if not dv.StatusCode.is_good():
                text += f" [{dv.StatusCode.name}]"
        lines.append(text)
        if depth < max_depth:
            lines += await dump(child, depth + 1, max_depth)
    return lines
