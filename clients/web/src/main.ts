// The RACon web viewer: steer a simulated humanoid in the browser and watch it live.
//
// GET /api/config says live or replay; GET /api/model brings the geometry (from the
// MJCF); a WebSocket (/ws/drive, or /ws/replay) brings frames and takes goals. The main
// view follows the simulated character, the inset shows the retrieved reference pose
// (the paper's Fig. 1), and the character takes the colour of the database it plays.

import * as THREE from "three";
import { Character, type ModelSpec } from "./character";
import { databaseColor } from "./colors";
import { Connection } from "./connection";
import { PlayerInput, type Stick } from "./input";
import {
  frameQpos,
  referenceQpos,
  type DatabaseList,
  type DatabaseRow,
  type Frame,
  type GatewayConfig,
  type Hello,
} from "./protocol";
import { FollowCamera, addLights, arrow, followFloor, makeFloor, setArrow } from "./scene";

const $ = <T extends HTMLElement>(id: string) => document.getElementById(id) as T;
const params = new URLSearchParams(window.location.search);
const SEND_INTERVAL_MS = 50; // at most 20 goals a second
const STICK_EPS = 0.02;
// Input is read on its own clock, not per rendered frame: software WebGL on a loaded machine
// can render at 1 fps, and the stick must still ramp and reach the server in real time.
const INPUT_TICK_MS = 1000 / 60;
const PUSH_MPS = 1.5;
const HISTORY = 600; // frames kept for the debug handle (20 s)

interface Sample {
  t: number; // performance.now() at arrival, ms
  tick: number;
  speed: number;
  vx: number;
  vy: number;
  goal_speed: number;
  goal_direction: number;
  goal_database: string;
  reference_database: string;
  goal_id: number;
  mode: string;
}

async function getJSON<T>(path: string): Promise<T> {
  const r = await fetch(path, { cache: "no-store" });
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return (await r.json()) as T;
}

function toast(text: string, kind: "info" | "error" = "info"): void {
  const box = $("toasts");
  const div = document.createElement("div");
  div.className = `toast ${kind}`;
  div.textContent = text;
  box.prepend(div);
  window.setTimeout(() => div.remove(), 5000);
  while (box.children.length > 4) box.lastElementChild?.remove();
}

class Viewer {
  readonly renderer: THREE.WebGLRenderer;
  readonly scene = new THREE.Scene();
  readonly refScene = new THREE.Scene();
  readonly follow = new FollowCamera();
  readonly refCam = new FollowCamera(40);
  readonly character: Character;
  readonly reference: Character;
  readonly ghost: Character;
  readonly floor = makeFloor();
  readonly refFloor = makeFloor();
  readonly goalArrow = arrow(0xffd166);
  readonly velArrow = arrow(0xffffff);
  readonly sun: THREE.DirectionalLight;
  readonly input: PlayerInput;
  conn: Connection | null = null;
  live = true;
  frame: Frame | null = null;
  frames = 0;
  history: Sample[] = [];
  databases: DatabaseRow[] = [];
  database = params.get("database") ?? "";
  controllerDatabases: string[] = [];
  mode = "-";
  private arrivals: number[] = [];
  private renders: number[] = [];
  private lastSent: Stick | null = null;
  private lastSentAt = 0;
  private stick: Stick = { x: 0, y: 0 };
  private lastRender = performance.now();
  private lastInput = performance.now();
  private color = "";

  constructor(readonly spec: ModelSpec, readonly quality: "high" | "low") {
    const canvas = $("view") as unknown as HTMLCanvasElement;
    const high = quality === "high";
    const shadows = high && params.get("shadows") !== "0";
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: high });
    this.renderer.setPixelRatio(high ? Math.min(window.devicePixelRatio, 2) : 1);
    this.renderer.shadowMap.enabled = shadows;
    this.renderer.shadowMap.type = THREE.PCFShadowMap;
    this.renderer.autoClear = false;
    this.scene.background = new THREE.Color(0x1d2127);
    this.scene.fog = new THREE.Fog(0x1d2127, 18, 38);
    this.refScene.background = new THREE.Color(0x262b33);
    this.sun = addLights(this.scene, shadows);
    addLights(this.refScene, false);
    this.scene.add(this.floor, this.goalArrow, this.velArrow);
    this.refScene.add(this.refFloor);
    this.character = new Character(spec);
    this.reference = new Character(spec, { castShadow: false });
    this.ghost = new Character(spec, { opacity: 0.28, castShadow: false });
    this.ghost.root.visible = params.get("ghost") === "1";
    this.scene.add(this.character.root, this.ghost.root);
    this.refScene.add(this.reference.root);
    this.refCam.distance = 2.9;
    this.refCam.elevation = 0.22;
    this.input = new PlayerInput({
      push: () => this.push(),
      selectDatabase: (i) => {
        const names = this.pickable();
        if (i < names.length) this.selectDatabase(names[i]);
      },
      cycleDatabase: (step) => {
        const names = this.pickable();
        if (!names.length) return;
        const at = Math.max(0, names.indexOf(this.database));
        this.selectDatabase(names[(at + step + names.length) % names.length]);
      },
      toggleGhost: () => (this.ghost.root.visible = !this.ghost.root.visible),
    });
    this.wireDom();
    window.addEventListener("resize", () => this.resize());
    this.resize();
    window.setInterval(() => this.inputTick(performance.now()), INPUT_TICK_MS);
    requestAnimationFrame((t) => this.loop(t));
  }

  private wireDom(): void {
    const select = $<HTMLSelectElement>("database");
    select.addEventListener("change", () => {
      this.selectDatabase(select.value);
      select.blur(); // arrow keys steer again instead of changing the option
    });
    select.addEventListener("focus", () => void this.refreshDatabases());
    $<HTMLButtonElement>("push").addEventListener("click", (e) => {
      this.push();
      (e.currentTarget as HTMLElement).blur();
    });
    // Drag to turn the camera, wheel to zoom.
    const canvas = this.renderer.domElement;
    let dragging: { x: number; y: number } | null = null;
    canvas.addEventListener("pointerdown", (e) => (dragging = { x: e.clientX, y: e.clientY }));
    window.addEventListener("pointerup", () => (dragging = null));
    window.addEventListener("pointermove", (e) => {
      if (!dragging) return;
      this.follow.azimuth -= (e.clientX - dragging.x) * 0.006;
      this.follow.elevation = Math.min(1.3, Math.max(0.05, this.follow.elevation + (e.clientY - dragging.y) * 0.004));
      dragging = { x: e.clientX, y: e.clientY };
    });
    canvas.addEventListener("wheel", (e) => {
      this.follow.distance = Math.min(15, Math.max(1.5, this.follow.distance * Math.exp(e.deltaY * 0.001)));
      e.preventDefault();
    }, { passive: false });
  }

  pickable(): string[] {
    return this.databases.map((d) => d.name);
  }

  selectDatabase(name: string): void {
    if (!name) return;
    this.database = name;
    $<HTMLSelectElement>("database").value = name;
    const row = this.databases.find((d) => d.name === name);
    if (row && !row.controller) {
      toast(`${name} is registered in the retriever; the controller may not serve it yet`, "error");
    }
    this.conn?.send({ database: name });
  }

  push(): void {
    if (!this.live || !this.frame) return;
    const side = this.frame.heading_rad + Math.PI / 2;
    this.conn?.send({ push: { x: PUSH_MPS * Math.cos(side), y: PUSH_MPS * Math.sin(side), z: 0 } });
    toast(this.frame.mode === "physics" ? "push" : "push sent: it acts in physics mode only");
  }

  async refreshDatabases(): Promise<void> {
    try {
      const list = await getJSON<DatabaseList>("api/databases");
      this.databases = list.databases;
      if (list.retriever_error) $("retriever-note").textContent = `retriever: ${list.retriever_error}`;
      else $("retriever-note").textContent = "";
    } catch (e) {
      $("retriever-note").textContent = String(e);
      return;
    }
    const select = $<HTMLSelectElement>("database");
    const want = this.database;
    const options = this.databases.map((d, i) => {
      const o = document.createElement("option");
      o.value = d.name;
      const where = d.controller ? "" : " (retriever only)";
      const clips = d.clips ? `, ${d.clips} clips` : "";
      o.textContent = `${i < 9 ? `${i + 1} ` : ""}${d.name}${clips}${where}`;
      o.style.color = databaseColor(d.name);
      return o;
    });
    const same = options.length === select.options.length &&
      options.every((o, i) => o.textContent === select.options[i].textContent);
    if (!same) select.replaceChildren(...options);
    if (want) select.value = want;
  }

  connect(config: GatewayConfig): void {
    this.live = config.mode === "live";
    document.body.classList.toggle("replay", !this.live);
    const path = this.live ? "ws/drive" : "ws/replay";
    this.conn = new Connection(
      path,
      {
        hello: (h) => this.onHello(h),
        frame: (f) => this.onFrame(f),
        error: (e) => toast(`${e.kind}: ${e.message}`, "error"),
        end: (e) => toast(`stream ended: ${e.code} ${e.details}`, e.code === "OK" ? "info" : "error"),
        state: (s) => ($("conn").textContent = s),
      },
    );
  }

  private onHello(h: Hello): void {
    if (h.controller) {
      const dbs = h.controller.databases;
      this.controllerDatabases = dbs;
      this.mode = h.controller.mode;
      if (!dbs.includes(this.database)) {
        this.database = dbs.includes("locomotion") ? "locomotion" : dbs[0] ?? "";
      }
    }
    if (h.mode === "live") {
      // The first goal opens the character: it must name a database the controller serves.
      this.lastSent = this.worldStick();
      this.lastSentAt = performance.now();
      this.conn?.send({ database: this.database, stick: this.lastSent });
    }
    void this.refreshDatabases();
  }

  private onFrame(f: Frame): void {
    const now = performance.now();
    this.frame = f;
    this.frames++;
    this.arrivals.push(now);
    this.history.push({
      t: now,
      tick: f.tick,
      speed: f.speed_mps,
      vx: f.root_velocity_mps[0],
      vy: f.root_velocity_mps[1],
      goal_speed: f.goal.speed_mps,
      goal_direction: f.goal.direction_rad,
      goal_database: f.goal.database,
      reference_database: f.reference.database,
      goal_id: f.goal.goal_id,
      mode: f.mode,
    });
    if (this.history.length > HISTORY) this.history.splice(0, this.history.length - HISTORY);
    this.character.setPose(frameQpos(f));
    const ref = referenceQpos(f);
    this.reference.setPose(ref);
    this.ghost.setPose(ref);
    const color = databaseColor(f.reference.database);
    if (color !== this.color) {
      this.color = color;
      this.character.setColor(color);
      this.reference.setColor(color);
      this.ghost.setColor(color);
      $("swatch").style.background = color;
    }
    if (!this.live && f.goal.database) this.database = f.goal.database;
  }

  /** The stick in the world frame (what the controller takes), from the camera-frame stick. */
  worldStick(): Stick {
    return this.follow.toWorld(this.stick.x, this.stick.y);
  }

  private maybeSendStick(now: number): void {
    if (!this.live || !this.conn) return;
    const w = this.worldStick();
    const last = this.lastSent;
    const changed = !last || Math.abs(w.x - last.x) > STICK_EPS || Math.abs(w.y - last.y) > STICK_EPS;
    const toZero = last !== null && (last.x !== 0 || last.y !== 0) && w.x === 0 && w.y === 0;
    if ((changed || toZero) && now - this.lastSentAt >= SEND_INTERVAL_MS) {
      if (this.conn.send({ stick: { x: w.x, y: w.y } })) {
        this.lastSent = w;
        this.lastSentAt = now;
      }
    }
  }

  private resize(): void {
    const w = window.innerWidth;
    const h = window.innerHeight;
    this.renderer.setSize(w, h, false);
    this.follow.camera.aspect = w / h;
    this.follow.camera.updateProjectionMatrix();
  }

  private insetRect(): { x: number; y: number; w: number; h: number } {
    const W = window.innerWidth;
    const H = window.innerHeight;
    const w = Math.round(Math.min(360, Math.max(180, W * 0.26)));
    const h = Math.round(w * 0.8);
    return { x: W - w - 14, y: H - h - 14, w, h }; // top right; WebGL counts y from the bottom
  }

  private inputTick(now: number): void {
    // A throttled (background) tab may skip ticks; one long gap must not spin the camera.
    const dt = Math.min(0.25, (now - this.lastInput) / 1000);
    this.lastInput = now;
    this.stick = this.input.poll(dt);
    this.follow.azimuth -= this.input.cameraTurn * dt;
    this.maybeSendStick(now);
  }

  private loop(t: number): void {
    const dt = Math.min(0.1, (t - this.lastRender) / 1000);
    this.lastRender = t;
    this.renders.push(t);
    const f = this.frame;
    const at = new THREE.Vector3(0, 0, 0.9);
    if (f) {
      at.set(f.root_position_m[0], f.root_position_m[1], f.root_position_m[2]);
      setArrow(this.goalArrow, at, f.goal.direction_rad, f.goal.speed_mps * 0.45);
      const v = f.root_velocity_mps;
      setArrow(this.velArrow, at, Math.atan2(v[1], v[0]), Math.hypot(v[0], v[1]) * 0.45);
      const r = f.reference.root_position_m;
      const refAt = new THREE.Vector3(r[0], r[1], r[2]);
      this.refCam.azimuth = this.follow.azimuth;
      this.refCam.update(refAt, dt, 0.12);
      followFloor(this.refFloor, refAt);
    }
    this.follow.update(at, dt);
    followFloor(this.floor, at);
    this.sun.target.position.copy(at);
    this.sun.position.set(at.x - 3, at.y - 4, 8);

    const W = window.innerWidth;
    const H = window.innerHeight;
    const R = this.renderer;
    R.setScissorTest(false);
    R.setViewport(0, 0, W, H);
    R.clear();
    R.render(this.scene, this.follow.camera);
    const inset = this.insetRect();
    R.setScissorTest(true);
    R.setScissor(inset.x, inset.y, inset.w, inset.h);
    R.setViewport(inset.x, inset.y, inset.w, inset.h);
    this.refCam.camera.aspect = inset.w / inset.h;
    this.refCam.camera.updateProjectionMatrix();
    R.clear();
    R.render(this.refScene, this.refCam.camera);
    R.setScissorTest(false);
    const box = $("inset");
    box.style.width = `${inset.w}px`;
    box.style.height = `${inset.h}px`;
    this.hud(t);
    requestAnimationFrame((tt) => this.loop(tt));
  }

  private rate(times: number[], now: number): number {
    while (times.length && times[0] < now - 1000) times.shift();
    return times.length;
  }

  private hud(now: number): void {
    const f = this.frame;
    const set = (id: string, text: string) => {
      const el = $(id);
      if (el.textContent !== text) el.textContent = text;
    };
    const ms = (v: number | null) => (v === null ? "-" : `${v.toFixed(0)} ms`);
    set("fps", `${this.rate(this.arrivals, now)} frames/s · ${this.rate(this.renders, now)} fps`);
    set("latency", `goal→frame ${ms(this.conn?.goalLatencyMs ?? null)} · rtt ${ms(this.conn?.rttMs ?? null)}`);
    set("mode", f ? f.mode : this.mode);
    set("policy", f ? `${f.policy_version} (gen ${f.policy_generation})` : "-");
    set("speed", f ? `${f.speed_mps.toFixed(2)} m/s` : "-");
    set("target", f ? `${f.goal.speed_mps.toFixed(2)} m/s @ ${((f.goal.direction_rad * 180) / Math.PI).toFixed(0)}°` : "-");
    set("db", f ? f.goal.database : this.database || "-");
    set("ref", f ? `${f.reference.database} · clip ${f.reference.clip_id} · frame ${f.reference.frame_in_clip}` : "-");
    set("ticks", f ? `tick ${f.tick} · t ${f.sim_time_s.toFixed(1)} s · dropped ${f.frames_dropped}+${f.gateway_dropped ?? 0}` : "-");
    set("quality", `${this.quality} quality`);
    set("input", this.input.source === "gamepad" ? `gamepad ${this.input.gamepadName.slice(0, 24)}` : `${this.input.source} · walk ${this.input.walk.toFixed(1)}`);
    if (f?.replay) set("conn", `replay ${f.replay.index + 1}/${f.replay.of} · loop ${f.replay.loop + 1}`);
    const mode = $("mode");
    mode.dataset.mode = f?.mode ?? "";
    // The stick widget: the input in the camera frame; the needle is the goal direction.
    const dot = $("stick-dot");
    dot.setAttribute("cx", String(50 + this.stick.x * 40));
    dot.setAttribute("cy", String(50 - this.stick.y * 40));
    if (f) {
      const rel = f.goal.direction_rad - this.follow.azimuth; // 0 = straight away from the camera
      const len = 40 * Math.min(1, f.goal.speed_mps / 4);
      const needle = $("stick-goal");
      needle.setAttribute("x2", String(50 - Math.sin(rel) * len));
      needle.setAttribute("y2", String(50 - Math.cos(rel) * len));
    }
    set("inset-label", f ? `retrieved reference · ${f.reference.database} #${f.reference.clip_id}` : "retrieved reference");
  }

  /** Largest distance (m) between the bodies posed here and the frame's own body positions. */
  fkError(): number {
    const f = this.frame;
    if (!f) return NaN;
    const mine = this.character.bodyPositions();
    let worst = 0;
    for (let i = 0; i < mine.length; i++) worst = Math.max(worst, Math.abs(mine[i] - f.body_positions_m[i]));
    return worst;
  }
}

/** True on a software WebGL (SwiftShader, llvmpipe): draw with less, to keep the frame rate. */
function softwareRendering(): boolean {
  const gl = document.createElement("canvas").getContext("webgl2");
  if (!gl) return true;
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return /swiftshader|llvmpipe|softpipe|software/i.test(name);
}

async function main(): Promise<void> {
  try {
    const [config, spec] = await Promise.all([
      getJSON<GatewayConfig>("api/config"),
      getJSON<ModelSpec>("api/model"),
    ]);
    const quality = params.get("quality") ?? (softwareRendering() ? "low" : "high");
    const viewer = new Viewer(spec, quality === "low" ? "low" : "high");
    viewer.connect(config);
    void viewer.refreshDatabases();
    window.setInterval(() => void viewer.refreshDatabases(), 5000);
    // A handle for tests and for the curious (console): read-only views of the state.
    (window as unknown as { racon: object }).racon = {
      viewer,
      frames: () => viewer.frames,
      last: () => viewer.frame,
      history: () => viewer.history,
      fkError: () => viewer.fkError(),
      color: () => `#${viewer.character.material.color.getHexString()}`,
      stick: () => viewer.worldStick(),
      database: () => viewer.database,
      databases: () => viewer.databases.map((d) => d.name),
    };
    document.body.dataset.ready = "1";
  } catch (e) {
    $("conn").textContent = `failed: ${e}`;
    document.body.dataset.ready = "error";
    throw e;
  }
}

void main();
