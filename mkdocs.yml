site_name: mdpdsl
site_description: A declarative language and compiler for Markov decision processes
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Language reference: language.md
  - CLI reference: cli.md
  - Python API: api.md
  - Solving and scaling: solvers.md
  - Model checkers, Gymnasium and editors: ecosystem.md
  - Bi-level guide: bilevel.md
  - Distributed runs: distributed.md
  - Results: results.md
  - Performance: performance.md
  - State counts: state_counts.md
  - Architecture: architecture.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
hooks:
  - scripts/mkdocs_hooks.py
