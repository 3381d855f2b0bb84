// Khronos glTF validator on one .glb/.gltf: prints its JSON report (issues, info) on stdout.
// Usage: node web/validate.mjs FILE.glb   (exit 0 when the report was made, 2 when the file is unreadable)
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

const path = process.argv[2];
if (!path) {
  console.error("usage: node validate.mjs FILE.glb");
  process.exit(2);
}
let data;
try {
  data = new Uint8Array(await readFile(path));
} catch (err) {
  console.error(`error: ${path}: ${err.message}`);
  process.exit(2);
}
const report = await validator.validateBytes(data, {
  uri: path,
  maxIssues: 1000,
  externalResourceFunction: (uri) => Promise.reject(new Error(`external resource ${uri} not allowed`)),
});
process.stdout.write(JSON.stringify(report) + "\n");
