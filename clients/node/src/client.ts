// A Node client of racon.v1.ControllerService on @grpc/grpc-js.
//
// The service is loaded at run time from the repository's proto files
// (proto/racon/v1/controller.proto, with @grpc/proto-loader); the TypeScript types come
// from the same file, generated at build time into src/generated (npm run generate).
// Every call carries a deadline; keepalive matches the Python clients
// (src/racon/runtime/grpc_options.py).

import * as path from "node:path";
import * as grpc from "@grpc/grpc-js";
import * as protoLoader from "@grpc/proto-loader";
import type { ProtoGrpcType } from "./generated/controller";
import type { ControllerServiceClient } from "./generated/racon/v1/ControllerService";
import type { DriveGoal } from "./generated/racon/v1/DriveGoal";
import type { DriveRequest } from "./generated/racon/v1/DriveRequest";
import type { DriveResponse__Output } from "./generated/racon/v1/DriveResponse";
import type { CharacterFrame__Output } from "./generated/racon/v1/CharacterFrame";
import type { DriveError__Output } from "./generated/racon/v1/DriveError";
import type { GetControllerStatusResponse__Output } from "./generated/racon/v1/GetControllerStatusResponse";

export type Frame = CharacterFrame__Output;
export type DriveErrorEvent = DriveError__Output;
export type ControllerStatus = GetControllerStatusResponse__Output;
export type Goal = DriveGoal;

export const DEFAULT_DEADLINE_MS = 5_000;
export const STREAM_DEADLINE_MS = 24 * 3600 * 1000;
const MAX_MESSAGE_BYTES = 64 * 1024 * 1024;

/** Where proto/ is: $RACON_PROTO_DIR, else the repository's, next to clients/node. */
export function protoRoot(): string {
  return process.env.RACON_PROTO_DIR ?? path.resolve(__dirname, "..", "..", "..", "proto");
}

export function loadService(root = protoRoot()): ProtoGrpcType {
  const definition = protoLoader.loadSync(path.join(root, "racon", "v1", "controller.proto"), {
    keepCase: true, // field names as in the proto: speed_mps, goal_id, ...
    longs: Number,
    enums: String,
    defaults: true,
    oneofs: true,
    includeDirs: [root],
  });
  return grpc.loadPackageDefinition(definition) as unknown as ProtoGrpcType;
}

const deadline = (ms: number) => new Date(Date.now() + ms);

export class ControllerClient {
  readonly stub: ControllerServiceClient;

  constructor(readonly address: string, service: ProtoGrpcType = loadService()) {
    this.stub = new service.racon.v1.ControllerService(address, grpc.credentials.createInsecure(), {
      "grpc.max_send_message_length": MAX_MESSAGE_BYTES,
      "grpc.max_receive_message_length": MAX_MESSAGE_BYTES,
      "grpc.keepalive_time_ms": 30_000,
      "grpc.keepalive_timeout_ms": 10_000,
      "grpc.keepalive_permit_without_calls": 1,
    });
  }

  /** Resolve once the channel is connected (rejects after ``timeoutMs``). */
  waitForReady(timeoutMs = DEFAULT_DEADLINE_MS): Promise<void> {
    return new Promise((resolve, reject) =>
      this.stub.waitForReady(deadline(timeoutMs), (err) => (err ? reject(err) : resolve())),
    );
  }

  status(timeoutMs = DEFAULT_DEADLINE_MS): Promise<ControllerStatus> {
    return new Promise((resolve, reject) =>
      this.stub.GetControllerStatus({}, { deadline: deadline(timeoutMs) }, (err, resp) =>
        err || !resp ? reject(err) : resolve(resp),
      ),
    );
  }

  /** Open one character's Drive stream; the first goal must name a database. */
  drive(first: Goal, handlers: DriveHandlers): DriveSession {
    return new DriveSession(this.stub, first, handlers);
  }

  close(): void {
    this.stub.close();
  }
}

export interface DriveHandlers {
  frame(f: Frame): void;
  error?(e: DriveErrorEvent): void;
  /** The stream ended: status OK, or an error (CANCELLED after close() is not reported). */
  end?(status: grpc.StatusObject): void;
}

export class DriveSession {
  private readonly call: grpc.ClientDuplexStream<DriveRequest, DriveResponse__Output>;
  private nextId = 1;
  private closed = false;

  constructor(stub: ControllerServiceClient, first: Goal, handlers: DriveHandlers) {
    this.call = stub.Drive({ deadline: deadline(STREAM_DEADLINE_MS) });
    this.call.on("data", (resp: DriveResponse__Output) => {
      if (resp.event === "frame" && resp.frame) handlers.frame(resp.frame);
      else if (resp.event === "error" && resp.error) handlers.error?.(resp.error);
    });
    this.call.on("status", (s: grpc.StatusObject) => {
      if (!(this.closed && s.code === grpc.status.CANCELLED)) handlers.end?.(s);
    });
    this.call.on("error", () => undefined); // reported through "status"
    this.send(first);
  }

  /** Send a goal (stick or velocity, database, perturbation); returns its goal_id. */
  send(goal: Goal): number {
    const goal_id = this.nextId++;
    this.call.write({ goal: { ...goal, goal_id } });
    return goal_id;
  }

  close(): void {
    this.closed = true;
    this.call.end();
    this.call.cancel();
  }
}
