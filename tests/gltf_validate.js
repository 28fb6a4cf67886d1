// Validate a GLB with the Khronos glTF-Validator (npm package gltf-validator).
// usage: node gltf_validate.js VALIDATOR_DIR FILE.glb  -> prints the issue counts as JSON
const v = require(process.argv[2]);
const fs = require('fs');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[3])))
  .then(r => console.log(JSON.stringify({errors: r.issues.numErrors, warnings: r.issues.numWarnings,
                                         messages: r.issues.messages.filter(m => m.severity < 2)})))
  .catch(e => { console.error(String(e)); process.exit(1); });
