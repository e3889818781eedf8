// Validate glTF/GLB files with the Khronos glTF-Validator (npm gltf-validator, pinned in package.json).
// Usage: node scripts/validate_gltf.mjs FILE.glb [...]  — prints one JSON line per file:
// {"file", "errors", "warnings", "infos", "hints", "messages": [{code, message, severity, pointer}]}
// and exits 1 when any file has an error or a warning, 0 otherwise.
import { readFile } from "node:fs/promises";
import validator from "gltf-validator";

let failed = false;
for (const file of process.argv.slice(2)) {
  const bytes = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(bytes, { maxIssues: 200 });
  const issues = report.issues;
  console.log(
    JSON.stringify({
      file,
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      infos: issues.numInfos,
      hints: issues.numHints,
      messages: issues.messages.map((m) => ({ code: m.code, message: m.message, severity: m.severity, pointer: m.pointer })),
    }),
  );
  if (issues.numErrors > 0 || issues.numWarnings > 0) failed = true;
}
process.exit(failed ? 1 : 0);
