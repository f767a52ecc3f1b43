// One colour per database: fixed for the committed defaults, hashed for any other name
// (so a database registered at run time gets a stable colour of its own).

const FIXED: Record<string, string> = {
  locomotion: "#4d8fe0",
  cartwheel: "#e8913a",
  zombie: "#62b04a",
};

export function databaseColor(name: string): string {
  if (FIXED[name]) return FIXED[name];
  let h = 2166136261;
  for (let i = 0; i < name.length; i++) h = Math.imul(h ^ name.charCodeAt(i), 16777619);
  const hue = ((h >>> 0) % 360 + 360) % 360;
  return hslToHex(hue, 0.62, 0.55);
}

function hslToHex(h: number, s: number, l: number): string {
  const k = (n: number) => (n + h / 30) % 12;
  const a = s * Math.min(l, 1 - l);
  const f = (n: number) => l - a * Math.max(-1, Math.min(k(n) - 3, Math.min(9 - k(n), 1)));
  const hex = (x: number) => Math.round(x * 255).toString(16).padStart(2, "0");
  return `#${hex(f(0))}${hex(f(8))}${hex(f(4))}`;
}
