// The humanoid rebuilt from the geometry the gateway exports from the MJCF
// (GET /api/model, src/racon/gateway/model.py), and posed from a frame's qpos by the
// same rule as MuJoCo's mj_kinematics: a body sits at its parent's frame moved by its
// offset; a free joint replaces that with the qpos pose; each hinge then turns the body
// about its axis through the joint's anchor, in the order the joints are listed.

import * as THREE from "three";

export interface JointSpec {
  name: string;
  type: "free" | "hinge" | "ball" | "slide";
  qpos_index: number;
  axis: number[];
  pos: number[];
}

export interface GeomSpec {
  name: string;
  type: "sphere" | "capsule" | "box" | "cylinder" | "ellipsoid" | "plane";
  size: number[];
  pos: number[];
  quat: number[]; // w, x, y, z
  rgba: number[];
}

export interface BodySpec {
  name: string;
  parent: number; // -1: the world
  pos: number[];
  quat: number[];
  joints: JointSpec[];
  geoms: GeomSpec[];
}

export interface ModelSpec {
  format: string;
  version: number;
  nq: number;
  bodies: BodySpec[];
  body_names: string[];
  joint_names: string[];
}

const wxyz = (q: number[]) => new THREE.Quaternion(q[1], q[2], q[3], q[0]);
const vec = (v: number[]) => new THREE.Vector3(v[0], v[1], v[2]);

function geometryOf(g: GeomSpec): THREE.BufferGeometry | null {
  const [a, b, c] = g.size;
  switch (g.type) {
    case "sphere":
      return new THREE.SphereGeometry(a, 24, 16);
    case "ellipsoid":
      return new THREE.SphereGeometry(1, 24, 16).scale(a, b, c);
    case "capsule": // three's capsule runs along +Y, MuJoCo's along the geom's +Z
      return new THREE.CapsuleGeometry(a, 2 * b, 6, 16).rotateX(Math.PI / 2);
    case "cylinder":
      return new THREE.CylinderGeometry(a, a, 2 * b, 20).rotateX(Math.PI / 2);
    case "box":
      return new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
    default:
      return null; // planes are the floor, drawn by the scene
  }
}

export class Character {
  readonly root = new THREE.Group();
  readonly bodies: THREE.Group[] = [];
  readonly material: THREE.MeshStandardMaterial;
  private readonly accent: THREE.MeshStandardMaterial;
  private readonly tmpQ = new THREE.Quaternion();
  private readonly tmpV = new THREE.Vector3();

  constructor(
    readonly spec: ModelSpec,
    options: { opacity?: number; castShadow?: boolean } = {},
  ) {
    const opacity = options.opacity ?? 1;
    this.material = new THREE.MeshStandardMaterial({
      color: 0xb8bcc4,
      roughness: 0.55,
      metalness: 0.05,
      transparent: opacity < 1,
      opacity,
      depthWrite: opacity >= 1,
    });
    this.accent = this.material.clone();
    for (const body of spec.bodies) {
      const group = new THREE.Group();
      group.name = body.name;
      group.position.copy(vec(body.pos));
      group.quaternion.copy(wxyz(body.quat));
      (body.parent < 0 ? this.root : this.bodies[body.parent]).add(group);
      this.bodies.push(group);
      for (const g of body.geoms) {
        const geometry = geometryOf(g);
        if (geometry === null) continue;
        // Left limbs a shade lighter, so the way the character faces reads at a glance.
        const mesh = new THREE.Mesh(geometry, body.name.startsWith("left_") ? this.accent : this.material);
        mesh.name = g.name;
        mesh.position.copy(vec(g.pos));
        mesh.quaternion.copy(wxyz(g.quat));
        mesh.castShadow = options.castShadow ?? true;
        group.add(mesh);
      }
    }
  }

  setColor(hex: string): void {
    const color = new THREE.Color(hex);
    this.material.color.copy(color);
    this.accent.color.copy(color).lerp(new THREE.Color(0xffffff), 0.35);
  }

  /** Pose every body from qpos (root position, root quaternion wxyz, joint angles). */
  setPose(qpos: number[]): void {
    const spec = this.spec;
    for (let i = 0; i < spec.bodies.length; i++) {
      const body = spec.bodies[i];
      const group = this.bodies[i];
      const pos = group.position.set(body.pos[0], body.pos[1], body.pos[2]);
      const quat = group.quaternion.set(body.quat[1], body.quat[2], body.quat[3], body.quat[0]);
      for (const j of body.joints) {
        const k = j.qpos_index;
        if (j.type === "free") {
          pos.set(qpos[k], qpos[k + 1], qpos[k + 2]);
          quat.set(qpos[k + 4], qpos[k + 5], qpos[k + 6], qpos[k + 3]).normalize();
        } else if (j.type === "hinge") {
          // anchor = pos + R jpos; R' = R * turn; pos' = anchor - R' jpos
          const jp = this.tmpV.set(j.pos[0], j.pos[1], j.pos[2]);
          const anchor = jp.clone().applyQuaternion(quat).add(pos);
          this.tmpQ.setFromAxisAngle(vec(j.axis), qpos[k]);
          quat.multiply(this.tmpQ);
          pos.copy(anchor.sub(jp.applyQuaternion(quat)));
        }
      }
    }
    this.root.updateMatrixWorld(true);
  }

  /** World positions of the bodies' frames (after setPose), flat x, y, z per body. */
  bodyPositions(): number[] {
    const out: number[] = [];
    const p = new THREE.Vector3();
    for (const group of this.bodies) {
      group.getWorldPosition(p);
      out.push(p.x, p.y, p.z);
    }
    return out;
  }
}
