// Tokenise files with VS Code's TextMate engine (vscode-textmate + vscode-oniguruma).
//
//   node tokenize.js GRAMMAR.json FILE...
//
// Prints one JSON object: {FILE: [[line, start, end, [scope, ...]], ...], ...}, lines 0-based,
// columns in UTF-16 code units (as VS Code counts them).  Used by tests/interop/test_textmate_grammar.py.
"use strict";
const fs = require("fs");
const path = require("path");
const vsctm = require("vscode-textmate");
const oniguruma = require("vscode-oniguruma");

async function main() {
  const [grammarPath, ...files] = process.argv.slice(2);
  const wasm = fs.readFileSync(path.join(path.dirname(require.resolve("vscode-oniguruma")), "onig.wasm"));
  await oniguruma.loadWASM(wasm.buffer);
  const registry = new vsctm.Registry({
    onigLib: Promise.resolve({
      createOnigScanner: (patterns) => new oniguruma.OnigScanner(patterns),
      createOnigString: (s) => new oniguruma.OnigString(s),
    }),
    loadGrammar: async () => vsctm.parseRawGrammar(fs.readFileSync(grammarPath, "utf8"), grammarPath),
  });
  const grammar = await registry.loadGrammar("source.mdp");
  const out = {};
  for (const file of files) {
    const lines = fs.readFileSync(file, "utf8").split(/\r?\n/);
    let stack = vsctm.INITIAL;
    const tokens = [];
    lines.forEach((line, no) => {
      const r = grammar.tokenizeLine(line, stack);
      for (const t of r.tokens) tokens.push([no, t.startIndex, Math.min(t.endIndex, line.length), t.scopes]);
      stack = r.ruleStack;
    });
    out[file] = tokens;
  }
  process.stdout.write(JSON.stringify(out));
}

main().catch((err) => { console.error(err); process.exit(1); });
