// Validates glTF/GLB files with the Khronos glTF-Validator (npm `gltf-validator`) and prints each report's
// counts and messages. Exits 1 when any file has an error or a warning (infos and hints are printed, not fatal).
//
//   NODE_PATH=DIR/node_modules node scripts/validate_gltf.mjs FILE.glb [FILE.glb ...]
//
// where DIR holds `npm install gltf-validator` (.ci/run installs it under $HOME/.cache/m2dm-npm).
import { createRequire } from "node:module";
import { readFileSync } from "node:fs";

const require = createRequire(import.meta.url);
const validator = require(process.env.NODE_PATH ? `${process.env.NODE_PATH}/gltf-validator` : "gltf-validator");

let failed = false;
for (const path of process.argv.slice(2)) {
  const report = await validator.validateBytes(new Uint8Array(readFileSync(path)), {
    maxIssues: 100,
    writeTimestamp: false,
  });
  const i = report.issues;
  console.log(
    `${path}: ${i.numErrors} errors, ${i.numWarnings} warnings, ${i.numInfos} infos, ${i.numHints} hints ` +
      `(glTF-Validator ${report.validatorVersion})`,
  );
  for (const m of i.messages) {
    const severity = ["error", "warning", "info", "hint"][m.severity] ?? m.severity;
    console.log(`  ${severity} ${m.code} at ${m.pointer ?? m.offset ?? "-"}: ${m.message}`);
  }
  if (i.numErrors > 0 || i.numWarnings > 0) failed = true;
}
process.exit(failed ? 1 : 0);
