// Runs the Khronos glTF validator on each file given: prints one JSON line per file with the
// number of errors, warnings, infos and hints and the messages; exits 1 if any file has errors.
//
//   node tests/validate-gltf.mjs assets/avatars/kamen.glb
import { readFile } from 'node:fs/promises';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
let validator;
try {
    validator = require('gltf-validator');
} catch {
    console.error('gltf-validator is not installed in tests/node_modules: run scripts/setup.sh --test');
    process.exit(2);
}

const files = process.argv.slice(2);
if (files.length === 0) {
    console.error('usage: node tests/validate-gltf.mjs FILE.glb|FILE.gltf ...');
    process.exit(2);
}

let failed = false;
for (const file of files) {
    const bytes = new Uint8Array(await readFile(file));
    const report = await validator.validateBytes(bytes, { uri: file, maxIssues: 200 });
    const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
    console.log(JSON.stringify({
        file,
        validator: report.validatorVersion,
        errors: numErrors,
        warnings: numWarnings,
        infos: numInfos,
        hints: numHints,
        messages: messages.map(({ code, message, severity, pointer }) => ({ code, severity, pointer, message })),
    }));
    failed ||= numErrors > 0;
}
process.exit(failed ? 1 : 0);
