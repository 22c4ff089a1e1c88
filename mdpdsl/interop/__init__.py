"""mdpdsl and other tools: model-checker exports (:mod:`.export`: PRISM files, DRN, the PRISM language,
with shared naming in :mod:`.naming`), a Gymnasium environment (:mod:`.gym_env`), the language server
(:mod:`.lsp`) and the Pygments lexer (:mod:`.pygments_lexer`)."""
