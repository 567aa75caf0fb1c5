// An independent client of `tactus view` for tests/view.rs, written against Foxglove's
// published WebSocket protocol with Foxglove's own libraries: @foxglove/ws-protocol (the
// protocol client), @foxglove/rosmsg + @foxglove/rosmsg2-serialization (ROS 2 schemas and CDR,
// as the Foxglove app reads them) and protobufjs (Foxglove's protobuf schemas).
//
//   node client.mjs URL [--stop-after-tick T] [--max-seconds S] [--disconnect-after N] [--stall]
//                       [--summary]
//
// Prints one JSON object per line on stdout: {"kind":"server"} (server info), {"kind":
// "channels"} (what was advertised), {"kind":"subscribed"}, then {"kind":"message"} for each
// message (topic, receive and log time in ns since the epoch, the decoded value), and
// {"kind":"end"} with the reason. It ends when a joint state of tick T or later arrived
// (the tick from the stamp and the server's lockstep origin), after N messages
// (--disconnect-after: it then closes the connection mid-stream), or after S seconds.
// --stall: subscribes, then never reads its socket again (until S seconds have passed).

import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

// CommonJS packages: their exports through the default import.
const { FoxgloveClient } = wsProtocol;
const parseMessageDefinition = rosmsg.parse;
const { MessageReader } = rosmsg2;

const args = process.argv.slice(2);
const url = args[0];
const option = (name, fallback) => {
  const i = args.indexOf(name);
  return i >= 0 ? Number(args[i + 1]) : fallback;
};
const stopAfterTick = option("--stop-after-tick", Infinity);
const maxSeconds = option("--max-seconds", 60);
const disconnectAfter = option("--disconnect-after", Infinity);
const stall = args.includes("--stall");
// --summary: print no messages, only at the end the count per topic and, for joint states,
// the added latency (receive time − the header stamp, the sampler's publish time) [µs],
// sorted: a light client for measuring (scripts/view_figures.sh).
const summary = args.includes("--summary");
const counts = {};
const latencyUs = [];

const nowNs = () => BigInt(Math.round((performance.timeOrigin + performance.now()) * 1e6));
const say = (obj) =>
  process.stdout.write(
    JSON.stringify(obj, (_, v) =>
      typeof v === "bigint" ? v.toString() : ArrayBuffer.isView(v) ? Array.from(v) : v,
    ) + "\n",
  );

// Foxglove's SDK server names the protocol `foxglove.sdk.v1` (the ws-protocol spec's v1, which
// this client speaks, under the name Foxglove's SDK and app negotiate today).
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const decoders = new Map(); // channel id -> { topic, decode }
const bySubscription = new Map(); // subscription id -> channel id
let origin = null;
let received = 0;
let ended = false;

function end(reason, code = 0) {
  if (ended) return;
  ended = true;
  if (summary) {
    latencyUs.sort((a, b) => a - b);
    say({ kind: "summary", counts, latency_us: latencyUs });
  }
  say({ kind: "end", reason, received });
  client.close();
  // Let stdout drain before leaving.
  process.stdout.write("", () => process.exit(code));
}

function decoderFor(channel) {
  const { encoding, schemaName, schemaEncoding, schema } = channel;
  if (encoding === "json") {
    const text = new TextDecoder();
    return (bytes) => JSON.parse(text.decode(bytes));
  }
  if (encoding === "cdr" && schemaEncoding === "ros2msg") {
    const reader = new MessageReader(parseMessageDefinition(schema, { ros2: true }));
    return (bytes) => reader.readMessage(bytes);
  }
  if (encoding === "protobuf" && schemaEncoding === "protobuf") {
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(schemaName);
    return (bytes) =>
      type.toObject(type.decode(bytes), { longs: Number, enums: Number, defaults: true });
  }
  throw new Error(`${channel.topic}: no decoder for ${encoding} / ${schemaEncoding}`);
}

client.on("serverInfo", (info) => {
  origin = BigInt(info.metadata?.["tactus.lockstep_origin_unix_ns"] ?? "0");
  say({ kind: "server", name: info.name, capabilities: info.capabilities, metadata: info.metadata });
});

client.on("advertise", (channels) => {
  say({
    kind: "channels",
    channels: channels.map(({ id, topic, encoding, schemaName, schemaEncoding }) => ({
      id,
      topic,
      encoding,
      schemaName,
      schemaEncoding,
    })),
  });
  for (const channel of channels) {
    decoders.set(channel.id, { topic: channel.topic, decode: decoderFor(channel) });
    bySubscription.set(client.subscribe(channel.id), channel.id);
  }
  say({ kind: "subscribed" });
  if (stall) {
    // Never read again: the server's outbox for this client fills up.
    ws._socket.pause();
  }
});

client.on("message", ({ subscriptionId, timestamp, data }) => {
  const recv = nowNs();
  const channel = decoders.get(bySubscription.get(subscriptionId));
  if (!channel) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const value = channel.decode(bytes);
  received += 1;
  if (summary) {
    counts[channel.topic] = (counts[channel.topic] ?? 0) + 1;
    if (channel.topic === "/joint_states") {
      const stamp = BigInt(value.header.stamp.sec) * 1000000000n + BigInt(value.header.stamp.nanosec);
      latencyUs.push(Number(recv - stamp) / 1000);
    }
  } else {
    say({ kind: "message", topic: channel.topic, recv_ns: recv, log_ns: timestamp, value });
  }
  if (received >= disconnectAfter) {
    end("disconnect-after");
  } else if (channel.topic === "/joint_states" && origin !== null) {
    const stamp = BigInt(value.header.stamp.sec) * 1000000000n + BigInt(value.header.stamp.nanosec);
    const tick = Number((stamp - origin) / 1000000n);
    if (tick >= stopAfterTick) end("tick");
  }
});

client.on("error", (err) => {
  say({ kind: "error", message: String(err?.message ?? err) });
  end("error", 1);
});
client.on("close", () => end("closed by the server"));
setTimeout(() => end("max-seconds"), maxSeconds * 1000);
