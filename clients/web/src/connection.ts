// The WebSocket to the gateway: goals up, frames down; reconnects after a dropped line.
//
// Latency figures it keeps: ``goalLatencyMs`` (a goal sent until the first frame that
// echoes its goal_id: one control step plus the network both ways) and ``rttMs`` (a ping
// to the gateway and back, once a second).

import type { End, ErrorEvent, Frame, GoalMessage, Hello, ServerMessage } from "./protocol";

export interface ConnectionEvents {
  hello(h: Hello): void;
  frame(f: Frame): void;
  error(e: ErrorEvent): void;
  end(e: End): void;
  state(s: string): void;
}

const NO_RETRY = new Set(["INVALID_ARGUMENT", "FAILED_PRECONDITION"]);

export class Connection {
  ws: WebSocket | null = null;
  state = "connecting";
  goalLatencyMs: number | null = null;
  rttMs: number | null = null;
  private nextGoalId = 1;
  private sentAt = new Map<number, number>();
  private echoed = 0;
  private pingTimer = 0;
  private retryMs = 1000;
  private stopped = false;
  /** True between the gateway's hello and the end of the line: goals may go out. */
  ready = false;

  constructor(
    private readonly path: string,
    private readonly events: ConnectionEvents,
  ) {
    this.open();
  }

  private setState(s: string): void {
    this.state = s;
    this.events.state(s);
  }

  private open(): void {
    const url = new URL(this.path, window.location.href);
    url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(url);
    this.ws = ws;
    this.setState("connecting");
    ws.onopen = () => {
      this.retryMs = 1000;
      this.setState("open"); // the first goal goes out on "hello", once the databases are known
      this.pingTimer = window.setInterval(() => this.raw({ type: "ping", t: performance.now() }), 1000);
    };
    ws.onmessage = (ev) => this.onMessage(JSON.parse(ev.data as string) as ServerMessage);
    ws.onclose = () => {
      this.ready = false;
      window.clearInterval(this.pingTimer);
      if (this.ws !== ws) return;
      this.ws = null;
      if (this.stopped) {
        this.setState("closed");
        return;
      }
      this.setState(`reconnecting in ${(this.retryMs / 1000).toFixed(0)} s`);
      window.setTimeout(() => this.open(), this.retryMs);
      this.retryMs = Math.min(this.retryMs * 2, 8000);
    };
  }

  private onMessage(m: ServerMessage): void {
    switch (m.type) {
      case "frame": {
        const id = m.goal.goal_id;
        if (id > this.echoed) {
          const t = this.sentAt.get(id);
          if (t !== undefined) this.goalLatencyMs = performance.now() - t;
          for (const k of this.sentAt.keys()) if (k <= id) this.sentAt.delete(k);
          this.echoed = id;
        }
        this.events.frame(m);
        break;
      }
      case "pong":
        if (typeof m.t === "number") this.rttMs = performance.now() - m.t;
        break;
      case "hello":
        this.ready = true;
        this.events.hello(m);
        break;
      case "error":
        this.events.error(m);
        break;
      case "end":
        if (NO_RETRY.has(m.code)) this.stopped = true;
        this.events.end(m);
        break;
    }
  }

  private raw(obj: object): boolean {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(JSON.stringify(obj));
    return true;
  }

  /** Send a goal (any of stick, database, push); returns its goal_id, or 0 if not ready. */
  send(goal: Omit<GoalMessage, "type" | "goal_id">): number {
    if (!this.ready) return 0;
    const id = this.nextGoalId;
    if (!this.raw({ type: "goal", goal_id: id, ...goal })) return 0;
    this.nextGoalId++;
    this.sentAt.set(id, performance.now());
    if (this.sentAt.size > 256) this.sentAt.delete(this.sentAt.keys().next().value as number);
    return id;
  }
}
