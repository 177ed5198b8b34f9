// An independent OPC UA client (node-opcua) for tests/integration/test_opcua_node.py.
// Usage: node opcua_client.js URL USER PASSWORD SOURCE_NAME COMMENT CERT KEY URI
// Connects (no channel security; the password is encrypted with the server's
// certificate per its user token policy), subscribes to the Server's events, calls
// ConditionRefresh, acknowledges SOURCE_NAME's condition (first with a stale EventId,
// then with the right one), adds a comment, disables and enables it, and prints one
// JSON line per step. CERT/KEY/URI: the
// application certificate the server trusts (its ApplicationUri in the SAN).
"use strict";
const {
  OPCUAClient, AttributeIds, MessageSecurityMode, SecurityPolicy, constructEventFilter,
  DataType, TimestampsToReturn, UserTokenType, resolveNodeId,
} = require("node-opcua-client");

const [url, userName, password, sourceName, comment, certificateFile, privateKeyFile,
  applicationUri] = process.argv.slice(2);
const FIELDS = ["EventId", "EventType", "SourceName", "Message", "Severity", "Retain",
  "ActiveState.Id", "AckedState.Id", "LatchedState.Id", "Comment", "ClientUserId",
  "ConditionId", "EnabledState.Id"];
const out = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");
const REFRESH_END = resolveNodeId("RefreshEndEventType").toString();

function asObject(values) {
  const ev = {};
  FIELDS.forEach((name, i) => { ev[name] = values[i].value; });
  return ev;
}

async function main() {
  const client = OPCUAClient.create({
    endpointMustExist: false, securityMode: MessageSecurityMode.None,
    securityPolicy: SecurityPolicy.None, connectionStrategy: { maxRetry: 0 },
    certificateFile, privateKeyFile, applicationUri, applicationName: "pwmp-test-node",
  });
  await client.connect(url);
  const session = await client.createSession({ type: UserTokenType.UserName, userName, password });
  const sub = await session.createSubscription2({
    requestedPublishingInterval: 50, publishingEnabled: true,
    requestedMaxKeepAliveCount: 10, requestedLifetimeCount: 100,
  });
  const events = [];
  let wake = null;
  const item = await sub.monitor(
    { nodeId: resolveNodeId("Server"), attributeId: AttributeIds.EventNotifier },
    { queueSize: 1000, discardOldest: false, filter: constructEventFilter(FIELDS) },
    TimestampsToReturn.Neither);
  item.on("changed", (values) => { events.push(asObject(values)); if (wake) wake(); });
  const next = async (pred, ms = 10000) => {
    const end = Date.now() + ms;
    for (;;) {
      const i = events.findIndex(pred);
      if (i >= 0) return events.splice(0, i + 1)[i];
      if (Date.now() > end) throw new Error("timeout waiting for an event");
      await new Promise((r) => { wake = r; setTimeout(r, 100); });
    }
  };
  const refresh = await session.call({
    objectId: resolveNodeId("ConditionType"), methodId: resolveNodeId("ConditionType_ConditionRefresh"),
    inputArguments: [{ dataType: DataType.UInt32, value: sub.subscriptionId }],
  });
  out({ step: "refresh", status: refresh.statusCode.name });
  const cond = await next((e) => e.SourceName === sourceName);
  await next((e) => e.EventType && e.EventType.toString() === REFRESH_END);
  out({ step: "condition", active: cond["ActiveState.Id"], acked: cond["AckedState.Id"],
        retain: cond.Retain, severity: cond.Severity, message: cond.Message.text,
        conditionId: cond.ConditionId.toString() });
  const ack = (eventId) => session.call({
    objectId: cond.ConditionId, methodId: resolveNodeId("AcknowledgeableConditionType_Acknowledge"),
    inputArguments: [{ dataType: DataType.ByteString, value: eventId },
                     { dataType: DataType.LocalizedText, value: { text: comment } }],
  });
  out({ step: "stale", status: (await ack(Buffer.from("not-an-event"))).statusCode.name });
  out({ step: "ack", status: (await ack(cond.EventId)).statusCode.name });
  const acked = await next((e) => e.SourceName === sourceName && e["AckedState.Id"] === true);
  out({ step: "acked", comment: acked.Comment.text, user: acked.ClientUserId,
        retain: acked.Retain });
  const call = (method, inputArguments = []) => session.call({
    objectId: cond.ConditionId, methodId: resolveNodeId(method), inputArguments });
  const noted = await call("ConditionType_AddComment", [
    { dataType: DataType.ByteString, value: acked.EventId },
    { dataType: DataType.LocalizedText, value: { text: comment + " (note)" } }]);
  const note = await next((e) => e.SourceName === sourceName && e.Comment
                          && e.Comment.text === comment + " (note)");
  out({ step: "comment", status: noted.statusCode.name, user: note.ClientUserId });
  const disabled = await call("ConditionType_Disable");
  const off = await next((e) => e.SourceName === sourceName && e["EnabledState.Id"] === false);
  out({ step: "disable", status: disabled.statusCode.name, retain: off.Retain,
        again: (await call("ConditionType_Disable")).statusCode.name });
  const enabled = await call("ConditionType_Enable");
  const on = await next((e) => e.SourceName === sourceName && e["EnabledState.Id"] === true);
  out({ step: "enable", status: enabled.statusCode.name, retain: on.Retain,
        acked: on["AckedState.Id"] });
  await sub.terminate();
  await session.close();
  await client.disconnect();
}

main().catch((err) => { out({ step: "error", error: String(err) }); process.exit(1); });
