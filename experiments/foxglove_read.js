// Decode every message of an MCAP file with the libraries Foxglove decodes with (@mcap/core,
// @foxglove/rosmsg, @foxglove/rosmsg2-serialization; fzstd for zstd chunks): print each topic's
// count and first message, and the metadata records. Not a test (CI has no npm); README
// "Working with other tools" says how it was run:
//   npm install @mcap/core@2.2.2 @foxglove/rosmsg@5.0.5 @foxglove/rosmsg2-serialization@3.1.0 fzstd@0.1.1
//   node experiments/foxglove_read.js localized.mcap
const fs = require("fs");
const { McapStreamReader } = require("@mcap/core");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");
const fzstd = require("fzstd");
const reader = new McapStreamReader({ decompressHandlers: { zstd: (buf) => fzstd.decompress(buf) } });
reader.append(fs.readFileSync(process.argv[2]));
const schemas = new Map(), channels = new Map(), readers = new Map(), counts = {}, sample = {}, meta = [];
for (let rec; (rec = reader.nextRecord()); ) {
  if (rec.type === "Schema") schemas.set(rec.id, rec);
  else if (rec.type === "Channel") channels.set(rec.id, rec);
  else if (rec.type === "Metadata") meta.push(rec.name);
  else if (rec.type === "Message") {
    const ch = channels.get(rec.channelId), sc = schemas.get(ch.schemaId);
    let msg;
    if (ch.messageEncoding === "cdr") {
      if (!readers.has(ch.id)) readers.set(ch.id, new MessageReader(parse(new TextDecoder().decode(sc.data), { ros2: true })));
      msg = readers.get(ch.id).readMessage(rec.data);
    } else if (ch.messageEncoding === "json") msg = JSON.parse(new TextDecoder().decode(rec.data));
    else msg = `(${ch.messageEncoding}, ${rec.data.length} bytes)`;
    counts[ch.topic] = (counts[ch.topic] || 0) + 1;
    if (!(ch.topic in sample)) sample[ch.topic] = msg;
  }
}
const brief = (v) => JSON.stringify(v, (k, x) => (typeof x === "bigint" ? Number(x) : ArrayBuffer.isView(x) ? `[${x.length} values]` : x)).slice(0, 300);
for (const t of Object.keys(counts).sort()) console.log(t, counts[t], brief(sample[t]));
console.log("metadata:", meta.join(", "));
