// Player input: the keyboard and the browser Gamepad API, merged into one stick.
//
// The stick is in the camera's frame: y forward (away from the camera), x to the right.
// Gamepad sticks get a radial dead zone (rescaled so motion starts at zero just outside
// it); keyboard directions are smoothed so that a key press ramps instead of jumping.

export interface Stick {
  x: number;
  y: number;
}

export interface InputActions {
  push(): void;
  selectDatabase(index: number): void;
  cycleDatabase(step: number): void;
  toggleGhost(): void;
}

export const DEAD_ZONE = 0.15;
export const KEY_SMOOTHING_S = 0.08;

/** Radial dead zone: zero inside, then rescaled from 0 to 1, clamped to the unit disc. */
export function deadZone(x: number, y: number, zone = DEAD_ZONE): Stick {
  const m = Math.hypot(x, y);
  if (m <= zone) return { x: 0, y: 0 };
  const scaled = Math.min(1, (m - zone) / (1 - zone));
  return { x: (x / m) * scaled, y: (y / m) * scaled };
}

const FORWARD = new Set(["KeyW", "ArrowUp"]);
const BACK = new Set(["KeyS", "ArrowDown"]);
const LEFT = new Set(["KeyA", "ArrowLeft"]);
const RIGHT = new Set(["KeyD", "ArrowRight"]);
const GAME_KEYS = new Set([
  ...FORWARD, ...BACK, ...LEFT, ...RIGHT, "KeyQ", "KeyE", "KeyP", "KeyG", "Space",
  "ShiftLeft", "ShiftRight", "Equal", "Minus", "NumpadAdd", "NumpadSubtract",
]);

export class PlayerInput {
  /** Stick magnitude for walking with keys; Shift runs at 1. */
  walk = 0.45;
  source: "none" | "keyboard" | "gamepad" = "none";
  gamepadName = "";
  private keys = new Set<string>();
  private smooth: Stick = { x: 0, y: 0 };
  private buttonsDown = new Set<number>();
  cameraTurn = 0; // rad/s asked for by Q/E or the right stick

  constructor(private readonly actions: InputActions) {
    window.addEventListener("keydown", (e) => this.onKey(e, true));
    window.addEventListener("keyup", (e) => this.onKey(e, false));
    window.addEventListener("blur", () => this.keys.clear());
  }

  private onKey(e: KeyboardEvent, down: boolean): void {
    const target = e.target as HTMLElement | null;
    if (target && (target.tagName === "INPUT" || target.tagName === "SELECT" || target.tagName === "TEXTAREA")) {
      return;
    }
    if (GAME_KEYS.has(e.code) || /^Digit[1-9]$/.test(e.code)) e.preventDefault();
    if (!down) {
      this.keys.delete(e.code);
      return;
    }
    if (e.repeat) return;
    this.keys.add(e.code);
    if (e.code === "KeyP" || e.code === "Space") this.actions.push();
    else if (e.code === "KeyG") this.actions.toggleGhost();
    else if (e.code === "Equal" || e.code === "NumpadAdd") this.walk = Math.min(1, this.walk + 0.1);
    else if (e.code === "Minus" || e.code === "NumpadSubtract") this.walk = Math.max(0.1, this.walk - 0.1);
    else if (/^Digit[1-9]$/.test(e.code)) this.actions.selectDatabase(Number(e.code.slice(5)) - 1);
  }

  private keyStick(): Stick {
    const has = (set: Set<string>) => [...set].some((k) => this.keys.has(k));
    let x = (has(RIGHT) ? 1 : 0) - (has(LEFT) ? 1 : 0);
    let y = (has(FORWARD) ? 1 : 0) - (has(BACK) ? 1 : 0);
    const m = Math.hypot(x, y);
    if (m > 0) {
      const mag = this.keys.has("ShiftLeft") || this.keys.has("ShiftRight") ? 1 : this.walk;
      x = (x / m) * mag;
      y = (y / m) * mag;
    }
    return { x, y };
  }

  /** Read everything once per animation frame; ``dt`` in seconds. */
  poll(dt: number): Stick {
    const target = this.keyStick();
    const alpha = 1 - Math.exp(-dt / KEY_SMOOTHING_S);
    this.smooth.x += (target.x - this.smooth.x) * alpha;
    this.smooth.y += (target.y - this.smooth.y) * alpha;
    if (Math.hypot(target.x, target.y) === 0 && Math.hypot(this.smooth.x, this.smooth.y) < 0.02) {
      this.smooth = { x: 0, y: 0 };
    }
    let turn = (this.keys.has("KeyE") ? 1 : 0) - (this.keys.has("KeyQ") ? 1 : 0);
    let stick = { ...this.smooth };
    let source: PlayerInput["source"] = this.keys.size > 0 ? "keyboard" : "none";
    const pad = this.gamepad();
    if (pad) {
      const left = deadZone(pad.axes[0] ?? 0, -(pad.axes[1] ?? 0));
      const right = deadZone(pad.axes[2] ?? 0, 0);
      if (Math.hypot(left.x, left.y) > 0) {
        stick = left;
        source = "gamepad";
      }
      if (right.x !== 0) turn = right.x;
      this.gamepadName = pad.id;
      this.buttons(pad);
    }
    this.cameraTurn = turn * 1.6;
    this.source = source === "none" && pad ? "gamepad" : source;
    return stick;
  }

  private gamepad(): Gamepad | null {
    if (!navigator.getGamepads) return null;
    for (const pad of navigator.getGamepads()) if (pad && pad.connected) return pad;
    return null;
  }

  private buttons(pad: Gamepad): void {
    // A / cross: push; LB / RB: previous / next database (standard mapping).
    const pressed = (i: number) => pad.buttons[i]?.pressed ?? false;
    const edge = (i: number, act: () => void) => {
      if (pressed(i) && !this.buttonsDown.has(i)) act();
      if (pressed(i)) this.buttonsDown.add(i);
      else this.buttonsDown.delete(i);
    };
    edge(0, () => this.actions.push());
    edge(4, () => this.actions.cycleDatabase(-1));
    edge(5, () => this.actions.cycleDatabase(1));
    edge(3, () => this.actions.toggleGhost());
  }
}
