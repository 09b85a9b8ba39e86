// node gltf_validate.js FILE.glb -> the Khronos glTF validator's report summary as one JSON line.
// The validator is the npm package gltf-validator; NODE_PATH points at the node_modules holding it.
const fs = require("fs");
const validator = require("gltf-validator");
const data = new Uint8Array(fs.readFileSync(process.argv[2]));
validator
  .validateBytes(data, { maxIssues: 50 })
  .then((r) => console.log(JSON.stringify({
    errors: r.issues.numErrors, warnings: r.issues.numWarnings, messages: r.issues.messages,
  })))
  .catch((e) => { console.error(String(e)); process.exit(1); });
