// The wasm package as an npm package (after scripts/web-build.sh): web/www/pkg/package.json
// names the module, the wasm and the TypeScript types; the types declare the API the README
// documents; and the Node snippet of web/README.md runs as written and prints the meta-policy's
// and the adapted policy's actions (finite, in [-1, 1], moved by adaptation).
// Run: `(cd web && node --test e2e/)`.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import { existsSync, readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';

const WEB = fileURLToPath(new URL('..', import.meta.url));
const PKG = `${WEB}www/pkg`;

test('the package has a package.json, its module, wasm and types', () => {
    const pkg = JSON.parse(readFileSync(`${PKG}/package.json`, 'utf8'));
    assert.equal(pkg.name, 'macaw-web');
    assert.equal(pkg.types, 'macaw_web.d.ts');
    for (const f of [pkg.module ?? pkg.main, pkg.types, 'macaw_web_bg.wasm']) {
        assert.ok(existsSync(`${PKG}/${f}`), `${f} is in the package`);
        assert.ok(pkg.files.includes(f), `${f} is listed in package.json's files`);
    }
    const types = readFileSync(`${PKG}/macaw_web.d.ts`, 'utf8');
    assert.match(types, /export class MacawPolicy/);
    for (const m of ['act(', 'adaptBatchFile(', 'adaptEpisodes(', 'reset(', 'static randomInit(']) {
        assert.ok(types.includes(m), `the types declare ${m}`);
    }
});

test("the README's Node snippet runs and adapts", () => {
    const readme = readFileSync(`${WEB}README.md`, 'utf8');
    const m = readme.match(
        /<!-- node snippet: run by web\/e2e\/package\.test\.mjs -->\n```js\n([\s\S]*?)```\n<!-- end of the node snippet -->/,
    );
    assert.ok(m, 'web/README.md holds the marked snippet');
    // What the snippet logs, as JSON on the last line of stdout.
    const capture =
        'const __logged = []; const __log = console.log;' +
        'console.log = (...a) => { __logged.push(a.map((x) => (ArrayBuffer.isView(x) ? Array.from(x) : x))); __log(...a); };' +
        "process.on('exit', () => process.stdout.write('\\n' + JSON.stringify(__logged) + '\\n'));\n";
    const r = spawnSync(process.execPath, ['--input-type=module', '-e', capture + m[1]], {
        cwd: WEB,
        encoding: 'utf8',
        timeout: 120_000,
    });
    assert.equal(r.status, 0, `the snippet failed:\n${r.stderr}`);
    const logged = JSON.parse(r.stdout.trim().split('\n').at(-1));
    assert.equal(logged.length, 2, r.stdout);
    const [[metaLabel, meta], [adaptedLabel, adapted]] = logged;
    assert.equal(metaLabel, 'meta-policy');
    assert.match(adaptedLabel, /^adapted to task 23 in \d+\.\d ms$/);
    for (const a of [meta, adapted]) {
        assert.equal(a.length, 6, 'six Cheetah actions');
        assert.ok(a.every((v) => Number.isFinite(v) && Math.abs(v) <= 1), `${a}`);
    }
    const moved = Math.max(...meta.map((v, i) => Math.abs(v - adapted[i])));
    assert.ok(moved > 1e-3, `adaptation moved the actions (by ${moved})`);
});
