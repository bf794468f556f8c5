// Read one topic of an MCAP file as Foxglove does: @mcap/core's indexed reader (zstd chunks through
// fzstd), each message decoded by protobufjs from the FileDescriptorSet the channel's schema embeds.
// A foxglove.PointCloud's points are unpacked by its own field table (offset, numeric type).
// usage: node read_messages.mjs FILE.mcap TOPIC  ->  JSON on stdout
import { readFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import { decompress } from "fzstd";

const [path, topic] = process.argv.slice(2);
const file = await readFile(path);
const readable = {
  size: async () => BigInt(file.byteLength),
  read: async (offset, length) => file.subarray(Number(offset), Number(offset + length)),
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
const channel = [...reader.channelsById.values()].find((c) => c.topic === topic);
if (!channel) throw new Error(`${path}: no channel ${topic}`);
const schema = reader.schemasById.get(channel.schemaId);
const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
const type = root.lookupType(schema.name);

// foxglove.PackedElementField.NumericType
const READ = {
  1: (v, o) => v.getUint8(o), 2: (v, o) => v.getInt8(o), 3: (v, o) => v.getUint16(o, true),
  4: (v, o) => v.getInt16(o, true), 5: (v, o) => v.getUint32(o, true), 6: (v, o) => v.getInt32(o, true),
  7: (v, o) => v.getFloat32(o, true), 8: (v, o) => v.getFloat64(o, true),
};

const messages = [];
for await (const record of reader.readMessages({ topics: [topic] })) {
  const msg = type.toObject(type.decode(record.data), { longs: String, enums: Number, bytes: Array, defaults: true });
  const out = { schema: schema.name, encoding: channel.messageEncoding, log_time: String(record.logTime) };
  if (schema.name === "foxglove.PointCloud") {
    const data = Uint8Array.from(msg.data ?? []);
    const stride = msg.pointStride ?? msg.point_stride;
    const view = new DataView(data.buffer);
    const fields = (msg.fields ?? []).map((f) => ({ name: f.name, offset: f.offset ?? 0, type: f.type }));
    const n = stride ? data.length / stride : 0;
    const points = [];
    for (let i = 0; i < n; i++) {
      const row = {};
      for (const f of fields) {
        const value = READ[f.type](view, i * stride + f.offset);
        row[f.name] = Number.isNaN(value) ? "NaN" : value;
      }
      points.push(row);
    }
    Object.assign(out, { frame_id: msg.frameId ?? msg.frame_id, stride, fields, points, pose: msg.pose });
  } else {
    out.message = msg;
  }
  messages.push(out);
}
process.stdout.write(JSON.stringify(messages));
