// Validates a .gltf with the Khronos glTF-Validator (npm gltf-validator), resolving external
// resources (the .bin, the PNGs) beside it. Prints the report's counts and every message as
// JSON on stdout; exits 0 when it ran (the caller judges the counts), 2 when it could not.
const fs = require('fs');
const path = require('path');
const validator = require('gltf-validator');
const file = process.argv[2];
if (!file) { console.error('usage: gltf_validate.js FILE.gltf'); process.exit(2); }
const dir = path.dirname(file);
validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
  uri: path.basename(file),
  externalResourceFunction: (uri) => new Promise((resolve, reject) => {
    fs.readFile(path.join(dir, decodeURIComponent(uri)), (err, data) => err ? reject(err.toString()) : resolve(new Uint8Array(data)));
  }),
}).then((report) => {
  console.log(JSON.stringify({
    errors: report.issues.numErrors, warnings: report.issues.numWarnings,
    infos: report.issues.numInfos, hints: report.issues.numHints,
    messages: report.issues.messages, info: report.info,
  }));
}).catch((e) => { console.error('validation failed: ' + e); process.exit(2); });
