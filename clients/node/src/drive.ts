#!/usr/bin/env node
// Drive one character for a few seconds and print a JSON summary.
//
//   node dist/drive.js --address 127.0.0.1:50052 --database locomotion \
//     --direction-deg 90 --speed 1.2 --seconds 5 [--switch-to zombie --switch-at 2.5]

import { ControllerClient, type Frame } from "./client";

interface Args {
  address: string;
  database: string;
  directionDeg: number;
  speed: number;
  seconds: number;
  switchTo: string;
  switchAt: number;
}

function parseArgs(argv: string[]): Args {
  const a: Args = {
    address: "127.0.0.1:50052",
    database: "locomotion",
    directionDeg: 0,
    speed: 1.0,
    seconds: 5,
    switchTo: "",
    switchAt: 0,
  };
  for (let i = 0; i < argv.length; i += 2) {
    const [key, value] = [argv[i], argv[i + 1]];
    if (value === undefined) throw new Error(`${key} needs a value`);
    switch (key) {
      case "--address": a.address = value; break;
      case "--database": a.database = value; break;
      case "--direction-deg": a.directionDeg = Number(value); break;
      case "--speed": a.speed = Number(value); break;
      case "--seconds": a.seconds = Number(value); break;
      case "--switch-to": a.switchTo = value; break;
      case "--switch-at": a.switchAt = Number(value); break;
      default: throw new Error(`unknown option ${key}`);
    }
  }
  if (!(a.seconds > 0)) throw new Error("--seconds must be > 0");
  return a;
}

async function main(): Promise<number> {
  const args = parseArgs(process.argv.slice(2));
  const client = new ControllerClient(args.address);
  await client.waitForReady();
  const status = await client.status();
  const frames: Frame[] = [];
  const errors: string[] = [];
  let ended: string | null = null;
  const started = Date.now();
  const session = client.drive(
    {
      database: args.database,
      velocity: { direction_rad: (args.directionDeg * Math.PI) / 180, speed_mps: args.speed },
    },
    {
      frame: (f) => frames.push(f),
      error: (e) => errors.push(`${e.kind}: ${e.message}`),
      end: (s) => (ended = `${s.code} ${s.details}`),
    },
  );
  if (args.switchTo) {
    setTimeout(() => session.send({ database: args.switchTo }), args.switchAt * 1000);
  }
  await new Promise((r) => setTimeout(r, args.seconds * 1000));
  session.close();
  client.close();
  const first = frames[0];
  const last = frames[frames.length - 1];
  const late = frames.slice(Math.floor(frames.length / 2));
  const mean = (xs: number[]) => (xs.length ? xs.reduce((s, x) => s + x, 0) / xs.length : null);
  const summary = {
    address: args.address,
    controller_mode: status.mode,
    controller_databases: status.databases,
    seconds: (Date.now() - started) / 1000,
    frames: frames.length,
    errors,
    ended,
    mode: last?.mode ?? null,
    policy_version: last?.policy_version ?? null,
    goal_speed_mps: last?.goal?.speed_mps ?? null,
    goal_direction_rad: last?.goal?.direction_rad ?? null,
    mean_velocity_mps_second_half: [
      mean(late.map((f) => f.root_velocity_mps[0])),
      mean(late.map((f) => f.root_velocity_mps[1])),
    ],
    displacement_m: first && last
      ? [last.root_position_m[0] - first.root_position_m[0], last.root_position_m[1] - first.root_position_m[1]]
      : null,
    goal_databases: [...new Set(frames.map((f) => f.goal?.database ?? ""))],
    reference_databases: [...new Set(frames.map((f) => f.reference?.database ?? ""))],
    ticks: first && last ? [first.tick, last.tick] : null,
  };
  process.stdout.write(JSON.stringify(summary) + "\n");
  return ended && !String(ended).startsWith("0 ") ? 1 : 0;
}

main().then(
  (code) => process.exit(code),
  (err) => {
    process.stderr.write(`error: ${err instanceof Error ? err.message : String(err)}\n`);
    process.exit(2);
  },
);
