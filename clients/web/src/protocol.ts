// The gateway's WebSocket protocol (src/racon/gateway/frames.py is the other side).

export interface ReferencePose {
  database: string;
  clip_id: number;
  frame_in_clip: number;
  root_position_m: number[];
  root_orientation_wxyz: number[];
  joint_angles_rad: number[];
}

export interface GoalEcho {
  goal_id: number;
  direction_rad: number;
  speed_mps: number;
  database: string;
}

export interface Frame {
  type: "frame";
  session_id: string;
  tick: number;
  sim_time_s: number;
  scheduled_unix_s: number;
  mode: "kinematic" | "physics" | "unspecified";
  policy_version: string;
  policy_generation: number;
  root_position_m: number[];
  root_orientation_wxyz: number[];
  root_velocity_mps: number[];
  heading_rad: number;
  speed_mps: number;
  joint_angles_rad: number[];
  body_positions_m: number[];
  reference: ReferencePose;
  retrieved: boolean;
  retrieval_weights: number[];
  goal: GoalEcho;
  respawned: boolean;
  frames_dropped: number;
  gateway_unix_s?: number;
  gateway_dropped?: number;
  replay?: { index: number; of: number; loop: number };
}

export interface ControllerStatus {
  mode: string;
  policy_version: string;
  policy_generation: number;
  databases: string[];
  joint_names: string[];
  body_names: string[];
  control_hz: number;
  max_speed_mps: number;
  max_impulse_mps: number;
}

export interface Hello {
  type: "hello";
  mode: "live" | "replay";
  controller: ControllerStatus | null;
  recording?: { frames: number; duration_s: number; databases: string[] };
}

export interface ErrorEvent {
  type: "error";
  kind: string;
  message: string;
  goal_id?: number;
}

export interface Pong {
  type: "pong";
  t: number;
}

export interface End {
  type: "end";
  code: string;
  details: string;
}

export type ServerMessage = Frame | Hello | ErrorEvent | Pong | End;

export interface GoalMessage {
  type: "goal";
  stick?: { x: number; y: number };
  database?: string;
  push?: { x: number; y: number; z: number };
  goal_id: number;
}

export interface DatabaseRow {
  name: string;
  controller: boolean;
  retriever: boolean | null;
  clips?: number | null;
}

export interface DatabaseList {
  databases: DatabaseRow[];
  controller_error: string | null;
  retriever_error: string | null;
}

export interface GatewayConfig {
  mode: "live" | "replay";
  recording: { frames: number; duration_s: number } | null;
}

/** qpos in MuJoCo order: root position (3), root quaternion wxyz (4), joint angles. */
export function frameQpos(f: Frame): number[] {
  return [...f.root_position_m, ...f.root_orientation_wxyz, ...f.joint_angles_rad];
}

export function referenceQpos(f: Frame): number[] {
  const r = f.reference;
  return [...r.root_position_m, ...r.root_orientation_wxyz, ...r.joint_angles_rad];
}
