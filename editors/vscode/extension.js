// Starts `mdpdsl lsp` (the .mdp language server) for .mdp files through vscode-languageclient.
"use strict";
const vscode = require("vscode");
const { LanguageClient, TransportKind } = require("vscode-languageclient/node");

let client;

function activate(context) {
  const config = vscode.workspace.getConfiguration("mdpdsl");
  // TransportKind.stdio adds --stdio to the arguments, which `mdpdsl lsp` accepts.
  const serverOptions = {
    command: config.get("server.command", "mdpdsl"),
    args: config.get("server.args", ["lsp"]),
    transport: TransportKind.stdio,
  };
  const clientOptions = {
    documentSelector: [
      { scheme: "file", language: "mdp" },
      { scheme: "untitled", language: "mdp" },
    ],
  };
  client = new LanguageClient("mdpdsl", "mdpdsl language server", serverOptions, clientOptions);
  client.start();
  context.subscriptions.push({ dispose: () => (client ? client.stop() : undefined) });
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
