// Foxglove's own WebSocket client (@foxglove/ws-protocol's FoxgloveClient, on the `ws`
// package under node) driving msr-hil's live server, decoding the CDR messages with
// @foxglove/rosmsg2-serialization as the Foxglove app does. Used by tests/it/live/foxglove_client.rs;
// it reports what it saw as one JSON line on stdout and leaves the judging to the test.
//
//   node client.mjs stream URL [--min N] [--max-seconds S] [--close client|server]
//                              [--close-code CODE]
//       Subscribes to every advertised channel and decodes every message. With
//       `--close client` it closes once every CDR channel has N messages (with
//       FoxgloveClient.close(), which sends a close frame without a code, or with
//       `--close-code`, the socket's close(CODE)); with `--close server` it waits for the
//       server to close (the run's end).
//   node client.mjs params URL SET_NAME SET_VALUE BAD_NAME BAD_VALUE [--max-seconds S]
//       getParameters (all), then one valid and one refused setParameters, and
//       subscribeParameterUpdates; reports every parameterValues and status message.
//
// Exit 0 with the report, 3 on a connection failure or time-out (the report says which).

// The three @foxglove packages are CommonJS: their exports come through the default import.
import wsProtocol from "@foxglove/ws-protocol";
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader } = rosmsg2;

const [mode, url, ...rest] = process.argv.slice(2);
const flag = (name, dflt) => {
  const i = rest.indexOf(name);
  return i >= 0 ? rest[i + 1] : dflt;
};
const maxSeconds = Number(flag("--max-seconds", "30"));
const t0 = performance.now();
const ms = () => Math.round((performance.now() - t0) * 10) / 10;
const report = { mode, url, events: [] };
const note = (what) => report.events.push({ at_ms: ms(), what });

function finish(code) {
  report.total_ms = ms();
  process.stdout.write(JSON.stringify(report, (_, v) => (typeof v === "bigint" ? Number(v) : v)) + "\n");
  process.exit(code);
}

function connect(onOpen) {
  // Retries until the server listens (it binds before the bench starts its children).
  const attempt = () => {
    const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
    let opened = false;
    ws.on("error", (e) => {
      if (!opened) {
        if (ms() > maxSeconds * 1000) {
          report.error = `cannot connect: ${e.message}`;
          finish(3);
        }
        setTimeout(attempt, 50);
      }
    });
    ws.on("open", () => {
      opened = true;
      report.protocol = ws.protocol;
      onOpen(new FoxgloveClient({ ws }), ws);
    });
  };
  attempt();
}

setTimeout(() => {
  report.error = `timed out after ${maxSeconds} s`;
  finish(3);
}, maxSeconds * 1000).unref();

function onClose(client, then) {
  client.on("close", (ev) => {
    report.close = { code: ev.code, reason: String(ev.reason ?? ""), at_ms: ms() };
    then();
  });
}

if (mode === "stream") {
  const min = Number(flag("--min", "100"));
  const closeBy = flag("--close", "client");
  const closeCode = flag("--close-code", undefined);
  connect((client, ws) => {
    report.connected_ms = ms();
    const subs = new Map(); // subscription id -> {topic, read}
    report.topics = {};
    let closeAskedAt;
    client.on("serverInfo", (info) => {
      report.serverInfo = info;
    });
    client.on("advertise", (channels) => {
      for (const ch of channels) {
        const t = { encoding: ch.encoding, schemaName: ch.schemaName, received: 0, decodeErrors: 0,
          trailingBytes: 0, stampMismatch: 0, first: undefined, last: undefined };
        report.topics[ch.topic] = t;
        let read;
        try {
          if (ch.encoding === "cdr") {
            const reader = new MessageReader(parse(ch.schema, { ros2: true }));
            read = (data) => {
              const m = reader.readMessage(data);
              if (reader.lastReadHadTrailingBytes()) t.trailingBytes++;
              return m;
            };
          } else if (ch.encoding === "json") {
            const dec = new TextDecoder();
            read = (data) => JSON.parse(dec.decode(data));
          } else {
            t.unsupported = true;
            continue;
          }
        } catch (e) {
          t.schemaError = String(e);
          continue;
        }
        subs.set(client.subscribe(ch.id), { topic: ch.topic, t, read });
      }
    });
    client.on("message", ({ subscriptionId, timestamp, data }) => {
      const s = subs.get(subscriptionId);
      if (!s) return;
      s.t.received++;
      try {
        const m = s.read(data);
        if (m.stamp_ns !== undefined && BigInt(m.stamp_ns) !== BigInt(timestamp)) s.t.stampMismatch++;
        const brief = m.seq !== undefined ? { seq: m.seq, stamp_ns: m.stamp_ns, status: m.status } : m;
        if (s.t.first === undefined) s.t.first = brief;
        s.t.last = brief;
      } catch (e) {
        s.t.decodeErrors++;
        s.t.lastError = String(e);
      }
      if (closeBy === "client" && closeAskedAt === undefined) {
        const cdr = Object.values(report.topics).filter((x) => x.encoding === "cdr");
        if (cdr.length > 0 && cdr.every((x) => x.received >= min)) {
          closeAskedAt = ms();
          report.close_asked_ms = closeAskedAt;
          if (closeCode === undefined) client.close();
          else ws.close(Number(closeCode), "the client is done");
        }
      }
    });
    client.on("status", (s) => note({ status: s }));
    client.on("error", (e) => note({ error: String(e) }));
    onClose(client, () => {
      if (closeAskedAt !== undefined) report.close.after_ask_ms = Math.round((ms() - closeAskedAt) * 10) / 10;
      finish(0);
    });
  });
} else if (mode === "params") {
  const [setName, setValue, badName, badValue] = rest;
  connect((client) => {
    report.connected_ms = ms();
    report.parameterValues = [];
    report.statuses = [];
    let step = 0;
    const next = () => {
      step++;
      if (step === 1) {
        client.subscribeParameterUpdates([setName, badName]);
        client.getParameters([], "get-all");
      } else if (step === 2) {
        client.setParameters([{ name: setName, value: Number(setValue), type: "float64" }], "set-good");
      } else if (step === 3) {
        client.setParameters([{ name: badName, value: Number(badValue), type: "float64" }], "set-bad");
      } else if (step === 4) {
        client.getParameters([setName, badName], "get-after");
      } else {
        client.close();
      }
    };
    client.on("serverInfo", (info) => {
      report.serverInfo = info;
      next();
    });
    client.on("parameterValues", (m) => {
      report.parameterValues.push({ at_ms: ms(), id: m.id, parameters: m.parameters });
      // Steps advance on the answer to each request (the updates of the subscription come
      // without an id).
      if (m.id === "get-all" || m.id === "set-good" || m.id === "set-bad" || m.id === "get-after") next();
    });
    client.on("status", (s) => report.statuses.push({ at_ms: ms(), ...s }));
    client.on("error", (e) => note({ error: String(e) }));
    onClose(client, () => finish(0));
  });
} else {
  report.error = `unknown mode ${mode}: use stream or params`;
  finish(2);
}
