#!/usr/bin/env node
// Opens an ATMAS recording, or its live view, with the libraries the Foxglove app (and its
// open-source fork Lichtblick) opens them with, and checks that every Foxglove-side message
// decodes with the schema shipped beside it and means something.
//
//   node check.mjs file FILE.mcap
//   node check.mjs live ws://HOST:PORT SECONDS [--until TOPIC[,TOPIC...]]
//
// Prints one JSON summary on standard output; exits 1 with the reason on standard error when a
// check fails, 2 on a usage error. `--until` ends the live listening early, once every named
// topic has delivered a valid message, so a caller can give SECONDS as generous patience.
//
// Channels are parsed the way Lichtblick's parseChannel does (packages/mcap-support), since that
// is what decides whether the app can show a channel at all.

import { open } from "node:fs/promises";
import process from "node:process";

import { crc32Final, crc32Init, crc32Update } from "@foxglove/crc";
import wsProtocol from "@foxglove/ws-protocol";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import jpeg from "jpeg-js";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

/** Message encoding of the recording's raw channels: for replay, not for Foxglove. */
const RAW_ENCODING = "atmas-postcard";
/** A header stamp this far from the log time means two clocks are mixed up: the 3D panel looks
 * transforms up by header time, so it would place things against the wrong moment. */
const MAX_STAMP_SKEW_S = 60;
const UNIT_TOLERANCE = 1e-3;
const PROBABILITY_TOLERANCE = 1e-6;

/** Which schema a topic must carry, so that a panel configured for it finds what it expects. */
const TOPIC_SCHEMAS = [
  [/^\/[^/]+\/camera\/(left|right)$/, "foxglove.CompressedImage"],
  [/^\/[^/]+\/camera\/(left|right)\/calibration$/, "foxglove.CameraCalibration"],
  [/^\/tf$/, "foxglove.FrameTransform"],
  [/^\/[^/]+\/(scene|markers)$/, "foxglove.SceneUpdate"],
  [/^\/[^/]+\/intent$/, "atmas.IntentUpdate"],
  [/^\/trials$/, "atmas.TrialResult"],
];

class CheckError extends Error {}

function fail(message) {
  throw new CheckError(message);
}

function usage() {
  process.stderr.write(
    "usage: check.mjs file FILE.mcap\n" +
      "       check.mjs live ws://HOST:PORT SECONDS [--until TOPIC[,TOPIC...]]\n",
  );
  process.exit(2);
}

// ---------------------------------------------------------------------------------------------
// Message checks. Each gets the decoded object and a `ctx` that names the message in errors and
// collects what the summary reports.

const isFiniteNumber = (x) => typeof x === "number" && Number.isFinite(x);
const nonEmpty = (s) => typeof s === "string" && s.length > 0;

function checkTime(t, where) {
  if (t == undefined) fail(`${where}: no timestamp`);
  const { sec, nsec } = t;
  if (!Number.isSafeInteger(sec) || sec < 0) fail(`${where}: timestamp sec ${sec}`);
  if (!Number.isInteger(nsec) || nsec < 0 || nsec >= 1e9) fail(`${where}: timestamp nsec ${nsec}`);
  return sec + nsec / 1e9;
}

function checkStamp(t, ctx, where) {
  const stamp = checkTime(t, where);
  const skew = Math.abs(stamp - ctx.logTimeS);
  if (skew > MAX_STAMP_SKEW_S) {
    fail(`${where}: header stamp ${stamp} s is ${skew.toFixed(3)} s from the log time ${ctx.logTimeS} s`);
  }
  ctx.stats.skew[ctx.schema] = Math.max(ctx.stats.skew[ctx.schema] ?? 0, skew);
}

function checkVector(v, where) {
  if (v == undefined) fail(`${where}: missing`);
  for (const k of ["x", "y", "z"]) {
    if (!isFiniteNumber(v[k])) fail(`${where}.${k} is ${v[k]}`);
  }
}

function checkRotation(q, where) {
  if (q == undefined) fail(`${where}: missing`);
  for (const k of ["x", "y", "z", "w"]) {
    if (!isFiniteNumber(q[k])) fail(`${where}.${k} is ${q[k]}`);
  }
  const norm = Math.hypot(q.x, q.y, q.z, q.w);
  if (Math.abs(norm - 1) > UNIT_TOLERANCE) fail(`${where}: quaternion of norm ${norm}`);
}

function checkPose(p, where) {
  if (p == undefined) fail(`${where}: no pose`);
  checkVector(p.position, `${where}.position`);
  checkRotation(p.orientation, `${where}.orientation`);
}

function checkSize(v, where) {
  checkVector(v, where);
  for (const k of ["x", "y", "z"]) {
    if (v[k] < 0) fail(`${where}.${k} is negative (${v[k]})`);
  }
}

function checkColor(c, where) {
  if (c == undefined) fail(`${where}: no color`);
  for (const k of ["r", "g", "b", "a"]) {
    if (!isFiniteNumber(c[k]) || c[k] < 0 || c[k] > 1) fail(`${where}.${k} is ${c[k]}`);
  }
}

function checkImage(m, ctx) {
  const where = ctx.where;
  checkStamp(m.timestamp, ctx, `${where}.timestamp`);
  if (m.format !== "jpeg") fail(`${where}: format '${m.format}', expected 'jpeg'`);
  if (!nonEmpty(m.frame_id)) fail(`${where}: no frame_id`);
  const data = m.data;
  if (!(data instanceof Uint8Array) || data.length < 4) fail(`${where}: no image data`);
  if (data[0] !== 0xff || data[1] !== 0xd8 || data[2] !== 0xff) {
    fail(`${where}: data does not start with a JPEG SOI marker (${Buffer.from(data.subarray(0, 4)).toString("hex")})`);
  }
  if (data[data.length - 2] !== 0xff || data[data.length - 1] !== 0xd9) {
    fail(`${where}: data does not end with a JPEG EOI marker: truncated?`);
  }
  let image;
  try {
    image = jpeg.decode(data, { useTArray: true, formatAsRGBA: false });
  } catch (e) {
    fail(`${where}: the JPEG does not decode: ${e.message}`);
  }
  if (!(image.width > 0 && image.height > 0)) fail(`${where}: a ${image.width}×${image.height} image`);
  const seen = (ctx.stats.images[ctx.topic] ??= { frames: 0, width: image.width, height: image.height, frame_id: m.frame_id });
  if (seen.width !== image.width || seen.height !== image.height) {
    fail(`${where}: ${image.width}×${image.height}, earlier frames were ${seen.width}×${seen.height}`);
  }
  if (seen.frame_id !== m.frame_id) fail(`${where}: frame_id ${m.frame_id}, earlier ${seen.frame_id}`);
  seen.frames += 1;
  ctx.stats.imageFrames.add(m.frame_id);
}

/** The distortion models the 3D panel's camera model knows, with their parameter counts. */
const DISTORTION_PARAMETERS = { plumb_bob: [5], rational_polynomial: [8], kannala_brandt: [4], fisheye62: [6, 7] };

/**
 * A camera's calibration, as the 3D panel reads it to project an image: Foxglove takes K[0] == 0
 * for "uncalibrated" and ignores the message, projects through P's 3×3 part and places the
 * camera by `frame_id`. Which image it belongs to is checked at the end (`uncalibrated`).
 */
function checkCalibration(m, ctx) {
  const where = ctx.where;
  checkStamp(m.timestamp, ctx, `${where}.timestamp`);
  if (!nonEmpty(m.frame_id)) fail(`${where}: no frame_id`);
  if (!(m.width > 0 && m.height > 0)) fail(`${where}: a ${m.width}×${m.height} camera`);
  const counts = DISTORTION_PARAMETERS[m.distortion_model];
  if (counts == undefined) fail(`${where}: distortion model '${m.distortion_model}' is not one Foxglove knows`);
  if (!counts.includes(m.D.length)) fail(`${where}: ${m.D.length} ${m.distortion_model} parameters`);
  // The schema spells the matrices in capitals, as ROS does.
  for (const [name, length] of [["K", 9], ["R", 9], ["P", 12]]) {
    const v = m[name];
    if (v.length !== length) fail(`${where}.${name}: ${v.length} numbers, expected ${length}`);
    if (!v.every(isFiniteNumber)) fail(`${where}.${name}: ${v}`);
  }
  if (!m.D.every(isFiniteNumber)) fail(`${where}.D: ${m.D}`);
  const [fx, , cx, , , fy, cy] = m.P;
  if (!(m.K[0] > 0)) fail(`${where}: K[0] is ${m.K[0]}: Foxglove would take the camera for uncalibrated`);
  if (!(fx > 0 && fy > 0)) fail(`${where}: P's focal lengths ${fx}, ${fy}`);
  if (m.P[8] !== 0 || m.P[9] !== 0 || m.P[10] !== 1 || m.P[11] !== 0) fail(`${where}: P's last row ${m.P.slice(8)}`);
  const seen = (ctx.stats.calibrations[ctx.topic] ??= {
    messages: 0, frame_id: m.frame_id, width: m.width, height: m.height, fx, fy, cx, cy, tx: m.P[3],
  });
  if (seen.frame_id !== m.frame_id) fail(`${where}: frame_id ${m.frame_id}, earlier ${seen.frame_id}`);
  seen.messages += 1;
}

/** Calibration topics that no image of their size and frame sits beside (`X/calibration` for `X`). */
function uncalibrated(stats) {
  const wrong = [];
  for (const [topic, c] of Object.entries(stats.calibrations)) {
    const image = stats.images[topic.replace(/\/calibration$/, "")];
    if (image == undefined) wrong.push(`${topic}: no image beside it`);
    else if (image.width !== c.width || image.height !== c.height) {
      wrong.push(`${topic}: ${c.width}×${c.height}, its images are ${image.width}×${image.height}`);
    } else if (image.frame_id !== c.frame_id) wrong.push(`${topic}: frame ${c.frame_id}, its images' is ${image.frame_id}`);
  }
  return wrong.sort();
}

function checkTransform(m, ctx) {
  const where = ctx.where;
  checkStamp(m.timestamp, ctx, `${where}.timestamp`);
  if (!nonEmpty(m.parent_frame_id)) fail(`${where}: no parent_frame_id`);
  if (!nonEmpty(m.child_frame_id)) fail(`${where}: no child_frame_id`);
  if (m.parent_frame_id === m.child_frame_id) fail(`${where}: ${m.child_frame_id} is its own parent`);
  checkVector(m.translation, `${where}.translation`);
  checkRotation(m.rotation, `${where}.rotation`);
  const parent = ctx.stats.parents.get(m.child_frame_id);
  if (parent != undefined && parent !== m.parent_frame_id) {
    fail(`${where}: ${m.child_frame_id} has parents ${parent} and ${m.parent_frame_id}`);
  }
  ctx.stats.parents.set(m.child_frame_id, m.parent_frame_id);
}

const PRIMITIVES = ["arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"];

function checkEntity(e, ctx, where) {
  if (!nonEmpty(e.id)) fail(`${where}: no id`);
  where = `${where} '${e.id}'`;
  if (!nonEmpty(e.frame_id)) fail(`${where}: no frame_id`);
  checkStamp(e.timestamp, ctx, `${where}.timestamp`);
  if (e.lifetime != undefined) checkTime(e.lifetime, `${where}.lifetime`);
  let drawn = 0;
  for (const kind of PRIMITIVES) {
    for (const [i, p] of (e[kind] ?? []).entries()) {
      const at = `${where}.${kind}[${i}]`;
      drawn += 1;
      checkPose(p.pose, at);
      if (p.size != undefined) checkSize(p.size, `${at}.size`);
      if (kind === "lines") {
        if (!isFiniteNumber(p.thickness) || p.thickness <= 0) fail(`${at}: thickness ${p.thickness}`);
        if (p.points.length < 2) fail(`${at}: a line of ${p.points.length} point(s)`);
        p.points.forEach((q, j) => checkVector(q, `${at}.points[${j}]`));
      }
      if (kind === "texts" && !nonEmpty(p.text)) fail(`${at}: no text`);
      if (kind === "models" && p.data?.length === 0 && !nonEmpty(p.url)) fail(`${at}: no model`);
      const colors = p.colors?.length ? p.colors : [p.color];
      colors.forEach((c, j) => checkColor(c, `${at}.color${p.colors?.length ? `s[${j}]` : ""}`));
    }
  }
  if (drawn === 0) fail(`${where}: an entity with nothing to draw`);
  ctx.stats.entityFrames.add(e.frame_id);
}

function checkSceneUpdate(m, ctx) {
  const where = ctx.where;
  if (m.entities.length === 0 && m.deletions.length === 0) fail(`${where}: an empty scene update`);
  const ids = new Set();
  m.entities.forEach((e, i) => {
    checkEntity(e, ctx, `${where}.entities[${i}]`);
    if (ids.has(e.id)) fail(`${where}: entity '${e.id}' twice in one update`);
    ids.add(e.id);
  });
  for (const d of m.deletions) checkStamp(d.timestamp, ctx, `${where}.deletions`);
}

function checkIntent(m, ctx) {
  const where = ctx.where;
  if (typeof m !== "object" || m === null) fail(`${where}: not a JSON object`);
  if (!nonEmpty(m.robot)) fail(`${where}: no robot`);
  if (!Array.isArray(m.beliefs) || m.beliefs.length === 0) fail(`${where}: no beliefs`);
  let sum = 0;
  const goals = new Set();
  for (const b of m.beliefs) {
    if (!Number.isInteger(b.goal)) fail(`${where}: belief goal ${b.goal}`);
    if (!isFiniteNumber(b.probability) || b.probability < 0 || b.probability > 1) {
      fail(`${where}: goal ${b.goal} has probability ${b.probability}`);
    }
    sum += b.probability;
    goals.add(b.goal);
  }
  if (Math.abs(sum - 1) > PROBABILITY_TOLERANCE) fail(`${where}: the beliefs' probabilities sum to ${sum}`);
  const byGoal = m.probability;
  if (typeof byGoal !== "object" || byGoal === null) fail(`${where}: no probability object`);
  const keys = Object.keys(byGoal).sort();
  const expected = [...goals].map((g) => `goal_${g}`).sort();
  if (keys.join() !== expected.join()) fail(`${where}: probability keys ${keys} for goals ${expected}`);
  const keyed = Object.values(byGoal).reduce((a, p) => a + p, 0);
  if (Math.abs(keyed - 1) > PROBABILITY_TOLERANCE) fail(`${where}: probability values sum to ${keyed}`);
  if (!isFiniteNumber(m.confidence) || m.confidence < 0 || m.confidence > 1) fail(`${where}: confidence ${m.confidence}`);
  if (m.predicted != null && !goals.has(m.predicted)) fail(`${where}: predicts goal ${m.predicted}, not among the beliefs`);
}

function checkTrial(m, ctx) {
  const where = ctx.where;
  if (typeof m !== "object" || m === null) fail(`${where}: not a JSON object`);
  if (!nonEmpty(m.robot)) fail(`${where}: no robot`);
  if (!Number.isInteger(m.trial)) fail(`${where}: trial ${m.trial}`);
  if (typeof m.success !== "boolean") fail(`${where}: success ${m.success}`);
  if (!isFiniteNumber(m.duration_s) || m.duration_s < 0) fail(`${where}: duration_s ${m.duration_s}`);
}

const SCHEMAS = {
  "foxglove.CompressedImage": { encoding: "protobuf", check: checkImage },
  "foxglove.CameraCalibration": { encoding: "protobuf", check: checkCalibration },
  "foxglove.FrameTransform": { encoding: "protobuf", check: checkTransform },
  "foxglove.SceneUpdate": { encoding: "protobuf", check: checkSceneUpdate },
  "atmas.IntentUpdate": { encoding: "json", check: checkIntent },
  "atmas.TrialResult": { encoding: "json", check: checkTrial },
};

// ---------------------------------------------------------------------------------------------
// Channels.

const utf8 = new TextDecoder("utf-8", { fatal: true });

function parseJson(bytes, where) {
  try {
    return JSON.parse(utf8.decode(bytes));
  } catch (e) {
    fail(`${where}: not UTF-8 JSON: ${e.message}`);
  }
}

/**
 * A channel's decoder, as the app builds it, or fails saying why the app could not show it.
 * `channel`: { topic, messageEncoding, schemaName, schemaEncoding, schemaData: Uint8Array }.
 */
function parseChannel(channel) {
  const { topic, messageEncoding, schemaName, schemaEncoding, schemaData } = channel;
  const where = `channel ${topic}`;
  const expected = TOPIC_SCHEMAS.find(([re]) => re.test(topic))?.[1];
  if (expected != undefined && expected !== schemaName) fail(`${where}: schema '${schemaName}', expected '${expected}'`);
  const known = SCHEMAS[schemaName];
  if (known == undefined) fail(`${where}: schema '${schemaName}' (${messageEncoding}) is not one this check knows`);
  if (messageEncoding !== known.encoding) fail(`${where}: message encoding '${messageEncoding}', expected '${known.encoding}'`);
  if (known.encoding === "protobuf") {
    if (schemaEncoding !== "protobuf") fail(`${where}: schema encoding '${schemaEncoding}', expected 'protobuf'`);
    let type;
    try {
      const set = descriptor.FileDescriptorSet.decode(schemaData);
      // As the app does, so that stamps come out as {sec, nsec}.
      for (const file of set.file) {
        if (file.package !== "google.protobuf") continue;
        for (const message of file.messageType ?? []) {
          if (message.name !== "Timestamp" && message.name !== "Duration") continue;
          for (const field of message.field ?? []) {
            if (field.name === "seconds") field.name = "sec";
            else if (field.name === "nanos") field.name = "nsec";
          }
        }
      }
      const root = protobuf.Root.fromDescriptor(set);
      root.resolveAll();
      type = root.lookupType(schemaName);
    } catch (e) {
      fail(`${where}: the embedded FileDescriptorSet does not give ${schemaName}: ${e.message}`);
    }
    if (type.fullName.replace(/^\./, "") !== schemaName) fail(`${where}: schema resolves to ${type.fullName}`);
    return {
      schemaName,
      check: known.check,
      decode(bytes, at) {
        let message;
        try {
          message = type.decode(bytes);
        } catch (e) {
          fail(`${at}: does not decode as ${schemaName}: ${e.message}`);
        }
        // protobufjs skips fields its schema lacks; a shorter re-encoding means the bytes were
        // written against another definition than the one in the file.
        const again = type.encode(message).finish().length;
        if (again !== bytes.length) {
          fail(`${at}: ${bytes.length - again} of ${bytes.length} bytes are fields the embedded ${schemaName} does not define`);
        }
        return type.toObject(message, { defaults: true, longs: Number });
      },
    };
  }
  if (schemaEncoding !== "jsonschema") fail(`${where}: schema encoding '${schemaEncoding}', expected 'jsonschema'`);
  const schema = parseJson(schemaData, `${where}: its JSON schema`);
  if (typeof schema !== "object" || schema === null || Array.isArray(schema)) fail(`${where}: the JSON schema is not an object`);
  appReadsJsonSchema(schema, schemaName, `${where}: the app cannot use its JSON schema`);
  return {
    schemaName,
    check: known.check,
    decode(bytes, at) {
      const value = parseJson(bytes, at);
      conforms(value, schema, at);
      return value;
    },
  };
}

/**
 * What the app accepts in a JSON schema (Lichtblick's parseJsonSchema turns it into the datatypes
 * its panels browse, and refuses the channel when it meets anything else): every object lists
 * its `properties`, each of one plain `type` (no type unions, no "null"), strings at most
 * base64-encoded, arrays of one plain item type, or a `oneOf` of numeric constants.
 */
function appReadsJsonSchema(schema, path, why) {
  if (schema.type !== "object") fail(`${why}: ${path} has type ${JSON.stringify(schema.type)}, expected "object"`);
  if (typeof schema.properties !== "object" || schema.properties === null) fail(`${why}: object ${path} lists no properties`);
  for (const [name, field] of Object.entries(schema.properties)) {
    const at = `${path}.${name}`;
    if (Array.isArray(field.oneOf)) {
      if (!field.oneOf.every((a) => typeof a.const === "number")) fail(`${why}: ${at}: oneOf of other than numeric constants`);
      continue;
    }
    switch (field.type) {
      case "boolean":
      case "number":
      case "integer":
        break;
      case "string":
        if (field.contentEncoding != undefined && field.contentEncoding !== "base64") {
          fail(`${why}: ${at}: contentEncoding ${field.contentEncoding}`);
        }
        break;
      case "object":
        appReadsJsonSchema(field, at, why);
        break;
      case "array": {
        const item = field.items ?? {};
        if (item.type === "object") appReadsJsonSchema(item, `${at}[]`, why);
        else if (item.type === "string" && item.contentEncoding != undefined) fail(`${why}: ${at}[]: contentEncoding on array items`);
        else if (!["boolean", "string", "number", "integer"].includes(item.type)) {
          fail(`${why}: ${at}[] has type ${JSON.stringify(item.type)}`);
        }
        break;
      }
      default:
        fail(`${why}: ${at} has type ${JSON.stringify(field.type)}`);
    }
  }
}

/** The message holds what its schema says: a panel browsing the schema finds these values. */
function conforms(value, schema, at) {
  const type = schema.type;
  const ok =
    type === "object" ? typeof value === "object" && value !== null && !Array.isArray(value)
    : type === "array" ? Array.isArray(value)
    : type === "boolean" ? typeof value === "boolean"
    : type === "string" ? typeof value === "string"
    // Not isSafeInteger: nanosecond stamps pass 2^53 and JSON.parse rounds them (to 256 ns), as
    // the app does; the raw channels keep them exact.
    : type === "integer" ? Number.isInteger(value)
    : type === "number" ? isFiniteNumber(value)
    : Array.isArray(schema.oneOf) ? schema.oneOf.some((a) => a.const === value)
    : true;
  if (!ok) fail(`${at}: ${JSON.stringify(value)} where the schema says ${JSON.stringify(type ?? schema.oneOf)}`);
  if (Array.isArray(schema.enum) && !schema.enum.includes(value)) fail(`${at}: ${JSON.stringify(value)} is not one of ${schema.enum}`);
  if (type === "object") {
    for (const [name, field] of Object.entries(schema.properties ?? {})) {
      if (value[name] !== undefined) conforms(value[name], field, `${at}.${name}`);
    }
    if (typeof schema.additionalProperties === "object") {
      for (const [name, v] of Object.entries(value)) {
        if (!(name in (schema.properties ?? {}))) conforms(v, schema.additionalProperties, `${at}.${name}`);
      }
    }
  } else if (type === "array" && schema.items != undefined) {
    value.forEach((v, i) => conforms(v, schema.items, `${at}[${i}]`));
  }
}

function newStats() {
  return {
    skew: {},
    images: {},
    calibrations: {},
    imageFrames: new Set(),
    entityFrames: new Set(),
    parents: new Map(),
  };
}

/** Decodes and checks one message; `state` is its channel's running state. */
function checkMessage(state, bytes, logTimeNs, stats, index) {
  const logTimeS = Number(logTimeNs) / 1e9;
  const at = `${state.topic} message ${index} (log time ${logTimeNs} ns)`;
  if (state.lastLogTimeNs != undefined && logTimeNs < state.lastLogTimeNs) {
    fail(`${at}: log time goes back from ${state.lastLogTimeNs} ns`);
  }
  state.lastLogTimeNs = logTimeNs;
  const value = state.parsed.decode(bytes, at);
  state.parsed.check(value, { where: at, topic: state.topic, schema: state.parsed.schemaName, logTimeS, stats });
  state.decoded += 1;
}

function schemaCounts(states) {
  const counts = {};
  for (const s of states) {
    if (s.parsed == undefined) continue;
    counts[s.parsed.schemaName] = (counts[s.parsed.schemaName] ?? 0) + s.decoded;
  }
  return counts;
}

function frameTree(stats) {
  return Object.fromEntries([...stats.parents].sort());
}

/** The frames a 3D panel would be asked to place, and whether the transforms reach them. */
function unplaced(stats) {
  const known = new Set([...stats.parents.keys(), ...stats.parents.values()]);
  return [...new Set([...stats.imageFrames, ...stats.entityFrames])].filter((f) => !known.has(f)).sort();
}

// ---------------------------------------------------------------------------------------------
// A recording.

async function checkFile(path) {
  const fh = await open(path, "r").catch((e) => fail(`opening ${path}: ${e.message}`));
  try {
    const { size } = await fh.stat();
    const readable = {
      size: async () => BigInt(size),
      read: async (offset, length) => {
        const buffer = new Uint8Array(Number(length));
        const { bytesRead } = await fh.read(buffer, 0, buffer.length, Number(offset));
        if (bytesRead !== buffer.length) fail(`${path}: short read at ${offset}`);
        return buffer;
      },
    };
    let reader;
    try {
      reader = await McapIndexedReader.Initialize({ readable });
    } catch (e) {
      fail(`${path}: McapIndexedReader cannot open it (unfinished, or its summary is bad): ${e.message}`);
    }
    if (reader.chunkIndexes.length === 0) fail(`${path}: no chunk index: the app would have to scan the whole file`);
    if (reader.statistics == undefined) fail(`${path}: no statistics record`);

    const stats = newStats();
    const states = new Map();
    for (const [id, channel] of [...reader.channelsById].sort(([a], [b]) => a - b)) {
      const schema = reader.schemasById.get(channel.schemaId);
      const state = {
        topic: channel.topic,
        schemaName: schema?.name ?? "",
        schemaEncoding: schema?.encoding ?? "",
        messageEncoding: channel.messageEncoding,
        decoded: 0,
        read: 0,
        parsed: undefined,
      };
      if (channel.messageEncoding === RAW_ENCODING) {
        if (schema?.encoding !== RAW_ENCODING) fail(`raw channel ${channel.topic}: schema encoding '${schema?.encoding}'`);
      } else {
        if (schema == undefined) fail(`channel ${channel.topic}: no schema`);
        state.parsed = parseChannel({
          topic: channel.topic,
          messageEncoding: channel.messageEncoding,
          schemaName: schema.name,
          schemaEncoding: schema.encoding,
          schemaData: schema.data,
        });
      }
      states.set(id, state);
    }
    if (![...states.values()].some((s) => s.parsed != undefined)) fail(`${path}: no Foxglove channel`);

    // In time order, as the app plays it; the reader checks each chunk's CRC.
    let total = 0;
    const { messageStartTime, messageEndTime } = reader.statistics;
    try {
      for await (const m of reader.readMessages({ validateCrcs: true })) {
        const state = states.get(m.channelId);
        if (state == undefined) fail(`a message on unknown channel ${m.channelId}`);
        if (m.logTime < messageStartTime || m.logTime > messageEndTime) {
          fail(`${state.topic}: log time ${m.logTime} outside the statistics' ${messageStartTime}..${messageEndTime}`);
        }
        state.read += 1;
        total += 1;
        // Per-channel order is checked in file order below; here the reader has sorted them.
        if (state.parsed != undefined) {
          state.lastLogTimeNs = undefined;
          checkMessage(state, m.data, m.logTime, stats, state.read);
        }
      }
    } catch (e) {
      if (e instanceof CheckError) throw e;
      fail(`${path}: reading messages: ${e.message}`);
    }
    if (BigInt(total) !== reader.statistics.messageCount) {
      fail(`${path}: ${total} messages read, the statistics say ${reader.statistics.messageCount}`);
    }
    for (const [id, count] of reader.statistics.channelMessageCounts) {
      const read = states.get(id)?.read ?? 0;
      if (BigInt(read) !== count) fail(`channel ${states.get(id)?.topic ?? id}: ${read} messages read, the statistics say ${count}`);
    }

    await checkFileOrder(fh, size, reader, states);

    const missing = unplaced(stats);
    if (missing.length > 0) fail(`no transform places frame(s) ${missing.join(", ")}: a 3D panel cannot show them`);
    const astray = uncalibrated(stats);
    if (astray.length > 0) fail(`calibrations that fit no image: ${astray.join("; ")}`);

    const all = [...states.values()];
    return {
      mode: "file",
      file: path,
      library: reader.header.library,
      profile: reader.header.profile,
      messages: total,
      duration_s: Number(messageEndTime - messageStartTime) / 1e9,
      channels: all.map((s) => ({
        topic: s.topic,
        schema: s.schemaName,
        schema_encoding: s.schemaEncoding,
        message_encoding: s.messageEncoding,
        messages: s.read,
        foxglove: s.parsed != undefined,
      })),
      schemas: schemaCounts(all),
      raw: {
        channels: all.filter((s) => s.parsed == undefined).length,
        messages: all.filter((s) => s.parsed == undefined).reduce((a, s) => a + s.read, 0),
      },
      images: stats.images,
      calibrations: stats.calibrations,
      frames: frameTree(stats),
      max_stamp_skew_s: stats.skew,
    };
  } finally {
    await fh.close();
  }
}

/**
 * The whole file once more, front to back, with the streaming reader (CRCs again) and the data
 * section's CRC: the order messages were written in is the order a live viewer saw them.
 */
async function checkFileOrder(fh, size, indexed, states) {
  const stream = new McapStreamReader({ validateCrcs: true });
  const dataEnd = Number(indexed.dataEndOffset);
  let crc = crc32Init();
  const last = new Map();
  const counts = new Map();
  const buffer = new Uint8Array(1 << 20);
  let offset = 0;
  try {
    while (offset < size) {
      const { bytesRead } = await fh.read(buffer, 0, buffer.length, offset);
      if (bytesRead === 0) fail(`short read at ${offset}`);
      const piece = buffer.subarray(0, bytesRead);
      if (offset < dataEnd) crc = crc32Update(crc, piece.subarray(0, Math.min(bytesRead, dataEnd - offset)));
      offset += bytesRead;
      stream.append(piece);
      for (let r; (r = stream.nextRecord()); ) {
        if (r.type !== "Message") continue;
        const topic = states.get(r.channelId)?.topic ?? `#${r.channelId}`;
        const previous = last.get(r.channelId);
        if (previous != undefined && r.logTime < previous) {
          fail(`${topic}: in file order, log time ${r.logTime} ns follows ${previous} ns`);
        }
        last.set(r.channelId, r.logTime);
        counts.set(r.channelId, (counts.get(r.channelId) ?? 0) + 1);
      }
    }
  } catch (e) {
    if (e instanceof CheckError) throw e;
    fail(`McapStreamReader: ${e.message}`);
  }
  if (!stream.done()) fail("McapStreamReader did not reach the footer");
  crc = crc32Final(crc);
  if (indexed.dataSectionCrc && crc !== indexed.dataSectionCrc) {
    fail(`data section CRC ${crc}, the file says ${indexed.dataSectionCrc}`);
  }
  for (const [id, state] of states) {
    if ((counts.get(id) ?? 0) !== state.read) {
      fail(`${state.topic}: ${counts.get(id) ?? 0} messages streamed, ${state.read} through the index`);
    }
  }
}

// ---------------------------------------------------------------------------------------------
// The live view.

/** Whether the server accepts a client offering only `protocols`; the answer, not a check. */
function probeSubprotocol(url, protocols) {
  return new Promise((resolve) => {
    const ws = new WebSocket(url, protocols);
    ws.on("open", () => {
      const negotiated = ws.protocol;
      ws.close();
      resolve(`accepted (${negotiated})`);
    });
    ws.on("error", (e) => resolve(`refused: ${e.message}`));
  });
}

async function checkLive(url, seconds, until) {
  const legacy = await probeSubprotocol(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  // The app offers both names: `foxglove.websocket.v1` (the library's) and `foxglove.sdk.v1`
  // (what the Foxglove SDK's servers negotiate since the protocol was renamed).
  const offered = [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"];
  const ws = new WebSocket(url, offered);
  const client = new FoxgloveClient({ ws });
  const stats = newStats();
  const channels = new Map();
  const bySubscription = new Map();
  const statuses = [];
  let serverInfo;
  let negotiated;

  const outcome = await new Promise((resolve) => {
    let settled = false;
    const finish = (error) => {
      if (settled) return;
      settled = true;
      clearTimeout(timer);
      resolve(error);
    };
    const guard = (f) => (...args) => {
      try {
        f(...args);
      } catch (e) {
        finish(e);
      }
    };
    const timer = setTimeout(() => finish(undefined), seconds * 1000);
    const reached = () =>
      until.length > 0 &&
      until.every((t) => [...channels.values()].some((c) => c.topic === t && c.decoded > 0));

    client.on("open", guard(() => {
      negotiated = ws.protocol;
    }));
    client.on("error", guard((e) => fail(`WebSocket: ${e?.message ?? e}`)));
    client.on("close", guard((e) => fail(`the server closed the connection (${e?.code ?? "?"} ${e?.reason ?? ""})`)));
    client.on("serverInfo", guard((info) => {
      serverInfo = info;
    }));
    client.on("status", guard((s) => statuses.push({ level: s.level, message: s.message })));
    client.on("advertise", guard((advertised) => {
      if (serverInfo == undefined) fail("a channel advertised before serverInfo");
      for (const c of advertised) {
        const schemaData = c.encoding === "json" ? new TextEncoder().encode(c.schema) : Buffer.from(c.schema, "base64");
        const state = {
          topic: c.topic,
          schemaName: c.schemaName,
          schemaEncoding: c.schemaEncoding ?? (c.encoding === "json" ? "jsonschema" : c.encoding),
          messageEncoding: c.encoding,
          decoded: 0,
        };
        state.parsed = parseChannel({ ...state, schemaData });
        channels.set(c.id, state);
        bySubscription.set(client.subscribe(c.id), state);
      }
    }));
    client.on("unadvertise", guard(() => {}));
    client.on("message", guard((m) => {
      const state = bySubscription.get(m.subscriptionId);
      if (state == undefined) fail(`a message on subscription ${m.subscriptionId}, never made`);
      const bytes = new Uint8Array(m.data.buffer, m.data.byteOffset, m.data.byteLength);
      checkMessage(state, bytes, m.timestamp, stats, state.decoded + 1);
      if (reached()) finish(undefined);
    }));
  });
  ws.removeAllListeners("close");
  client.close();
  if (outcome != undefined) throw outcome;
  if (serverInfo == undefined) fail(`no serverInfo from ${url} in ${seconds} s`);

  const all = [...channels.values()];
  const counts = schemaCounts(all);
  const summary = {
    mode: "live",
    url,
    server: serverInfo.name,
    capabilities: serverInfo.capabilities,
    subprotocol: negotiated,
    subprotocols: { [FoxgloveClient.SUPPORTED_SUBPROTOCOL]: legacy },
    channels: all.map((s) => ({
      topic: s.topic,
      schema: s.schemaName,
      schema_encoding: s.schemaEncoding,
      message_encoding: s.messageEncoding,
      messages: s.decoded,
      foxglove: true,
    })),
    schemas: counts,
    images: stats.images,
    calibrations: stats.calibrations,
    uncalibrated: uncalibrated(stats),
    frames: frameTree(stats),
    unplaced_frames: unplaced(stats),
    statuses,
    max_stamp_skew_s: stats.skew,
  };
  const missing = ["foxglove.CompressedImage", "foxglove.SceneUpdate"].filter((s) => !(counts[s] > 0));
  if (missing.length > 0) {
    process.stdout.write(`${JSON.stringify(summary, null, 2)}\n`);
    fail(`no ${missing.join(" and no ")} arrived in ${seconds} s`);
  }
  const pending = until.filter((t) => !all.some((c) => c.topic === t && c.decoded > 0));
  if (pending.length > 0) {
    process.stdout.write(`${JSON.stringify(summary, null, 2)}\n`);
    fail(`nothing arrived on ${pending.join(", ")} in ${seconds} s`);
  }
  return summary;
}

// ---------------------------------------------------------------------------------------------

async function main(argv) {
  const [mode, target, ...rest] = argv;
  if (mode === "file" && target != undefined && rest.length === 0) return checkFile(target);
  if (mode === "live" && target != undefined && rest.length >= 1) {
    const seconds = Number(rest[0]);
    if (!(seconds > 0)) usage();
    let until = [];
    if (rest.length === 3 && rest[1] === "--until") until = rest[2].split(",").filter(Boolean);
    else if (rest.length !== 1) usage();
    return checkLive(target, seconds, until);
  }
  usage();
}

try {
  const summary = await main(process.argv.slice(2));
  process.stdout.write(`${JSON.stringify(summary, null, 2)}\n`);
  // The WebSocket library may hold the loop open a little while after close.
  process.exit(0);
} catch (e) {
  process.stderr.write(`check.mjs: FAIL: ${e instanceof CheckError ? e.message : (e?.stack ?? e)}\n`);
  process.exit(1);
}
