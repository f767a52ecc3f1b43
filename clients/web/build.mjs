// Bundles the viewer into dist/ with esbuild: no CDN, no network, everything from
// node_modules (installed by `npm ci` from the committed package-lock.json).
import { build } from "esbuild";
import { copyFileSync, mkdirSync, rmSync } from "node:fs";

const out = "dist";
rmSync(out, { recursive: true, force: true });
mkdirSync(out, { recursive: true });
await build({
  entryPoints: ["src/main.ts"],
  bundle: true,
  minify: true,
  sourcemap: true,
  format: "esm",
  target: "es2020",
  outfile: `${out}/viewer.js`,
  legalComments: "linked",
  logLevel: "info",
});
for (const file of ["index.html", "style.css"]) copyFileSync(`src/${file}`, `${out}/${file}`);
