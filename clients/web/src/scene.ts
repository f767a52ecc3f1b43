// The 3D world: a floor that follows the character, lights, the follow camera, arrows,
// and a second scene for the retrieved reference, drawn in a corner inset.
//
// MuJoCo's axes are kept as they are: +Z up, headings from +X toward +Y.

import * as THREE from "three";

function checkerTexture(): THREE.Texture {
  const canvas = document.createElement("canvas");
  canvas.width = canvas.height = 128;
  const g = canvas.getContext("2d")!;
  g.fillStyle = "#3b4048";
  g.fillRect(0, 0, 128, 128);
  g.fillStyle = "#4a5059";
  g.fillRect(0, 0, 64, 64);
  g.fillRect(64, 64, 64, 64);
  g.strokeStyle = "#59606a";
  g.lineWidth = 2;
  g.strokeRect(0, 0, 128, 128);
  const tex = new THREE.CanvasTexture(canvas);
  tex.wrapS = tex.wrapT = THREE.RepeatWrapping;
  tex.colorSpace = THREE.SRGBColorSpace;
  tex.anisotropy = 4;
  return tex;
}

export const FLOOR_SIZE_M = 80;
const CHECKER_M = 2; // one texture repeat: a 2 x 2 m checker of 1 m squares

export function makeFloor(): THREE.Mesh {
  const tex = checkerTexture();
  tex.repeat.set(FLOOR_SIZE_M / CHECKER_M, FLOOR_SIZE_M / CHECKER_M);
  const floor = new THREE.Mesh(
    new THREE.PlaneGeometry(FLOOR_SIZE_M, FLOOR_SIZE_M), // lies in XY: the floor of a Z-up world
    new THREE.MeshStandardMaterial({ map: tex, roughness: 0.95 }),
  );
  floor.receiveShadow = true;
  return floor;
}

/** Keep a finite floor under ``at`` by moving it in whole checker periods (looks endless). */
export function followFloor(floor: THREE.Object3D, at: THREE.Vector3): void {
  floor.position.set(
    Math.round(at.x / CHECKER_M) * CHECKER_M,
    Math.round(at.y / CHECKER_M) * CHECKER_M,
    0,
  );
}

export function addLights(scene: THREE.Scene, shadows: boolean): THREE.DirectionalLight {
  scene.add(new THREE.HemisphereLight(0xdfe8ff, 0x30343a, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 2.2);
  sun.position.set(-3, -4, 8);
  if (shadows) {
    sun.castShadow = true;
    sun.shadow.mapSize.set(1024, 1024);
    const c = sun.shadow.camera;
    c.left = c.bottom = -4;
    c.right = c.top = 4;
    c.near = 0.5;
    c.far = 20;
  }
  scene.add(sun, sun.target);
  return sun;
}

/** A camera that trails a target at a distance, azimuth and elevation set by the player. */
export class FollowCamera {
  readonly camera: THREE.PerspectiveCamera;
  readonly target = new THREE.Vector3(0, 0, 0.9);
  azimuth = 0; // the direction the camera looks, rad from +X toward +Y
  elevation = 0.3;
  distance = 4.2;
  private initialised = false;

  constructor(fov = 50) {
    this.camera = new THREE.PerspectiveCamera(fov, 1, 0.05, 200);
    this.camera.up.set(0, 0, 1);
  }

  /** Follow ``at`` smoothly (time constant ``tau`` s); ``dt`` s since the last call. */
  update(at: THREE.Vector3, dt: number, tau = 0.18): void {
    const goal = new THREE.Vector3(at.x, at.y, Math.max(0.6, at.z * 0.5 + 0.45));
    if (!this.initialised) {
      this.target.copy(goal);
      this.initialised = true;
    } else {
      this.target.lerp(goal, 1 - Math.exp(-dt / tau));
    }
    const back = Math.cos(this.elevation) * this.distance;
    this.camera.position.set(
      this.target.x - Math.cos(this.azimuth) * back,
      this.target.y - Math.sin(this.azimuth) * back,
      this.target.z + Math.sin(this.elevation) * this.distance,
    );
    this.camera.lookAt(this.target);
  }

  /** Camera-frame stick (x right, y forward) to a world-frame stick (x along +X, y along +Y). */
  toWorld(x: number, y: number): { x: number; y: number } {
    const c = Math.cos(this.azimuth);
    const s = Math.sin(this.azimuth);
    return { x: c * y + s * x, y: s * y - c * x };
  }
}

export function arrow(color: number): THREE.ArrowHelper {
  const a = new THREE.ArrowHelper(new THREE.Vector3(1, 0, 0), new THREE.Vector3(), 1, color, 0.18, 0.1);
  a.renderOrder = 2;
  return a;
}

export function setArrow(a: THREE.ArrowHelper, at: THREE.Vector3, dir: number, length: number): void {
  a.visible = length > 0.02;
  if (!a.visible) return;
  a.position.set(at.x, at.y, 0.02);
  a.setDirection(new THREE.Vector3(Math.cos(dir), Math.sin(dir), 0));
  a.setLength(Math.max(length, 0.25), 0.18, 0.1);
}
