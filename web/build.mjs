// Bundle src/viewer.js (three.js core + GLTFLoader + OrbitControls, tree-shaken, minified) into
// the package data file animepipe/preview/viewer.min.js, which the Python side inlines into each
// preview.html. `node build.mjs --check` builds in memory and exits 1 when the committed file
// differs from a fresh build.
import { readFileSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import * as esbuild from "esbuild";

const here = dirname(fileURLToPath(import.meta.url));
const out = join(here, "..", "animepipe", "preview", "viewer.min.js");
const result = await esbuild.build({
  entryPoints: [join(here, "src", "viewer.js")],
  bundle: true,
  minify: true,
  format: "iife",
  target: ["es2020"],
  legalComments: "eof",
  charset: "utf8",
  write: false,
  logLevel: "warning",
});
const code = result.outputFiles[0].text;
if (/<\/script/i.test(code)) {
  console.error("error: the bundle contains '</script', which cannot be inlined into a page");
  process.exit(1);
}
if (process.argv.includes("--check")) {
  let committed = "";
  try {
    committed = readFileSync(out, "utf8");
  } catch {
    committed = "";
  }
  if (committed !== code) {
    console.error(`error: ${out} differs from a fresh build of web/src (run: make bundle)`);
    process.exit(1);
  }
  console.log(`${out}: matches a fresh build (${code.length} bytes)`);
} else {
  writeFileSync(out, code);
  console.log(`${out}: ${code.length} bytes`);
}
