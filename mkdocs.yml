site_name: metis-eval
site_description: NAVSIM-style closed-loop driving evaluation with the Metis world-action model
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Scoring: scoring.md
  - Scenarios and suites: scenarios.md
  - Towns: towns.md
  - Urban navigation: urban-navigation.md
  - Real logs: real-logs.md
  - The environment: environment.md
  - Metis: metis.md
  - Running at scale: scale.md
  - Recordings and viewers: recordings.md
  - Reports: reports.md
  - Reliability promises: reliability.md
  - Benchmarks: benchmarks.md
  - Design notes: design-notes.md
  - API reference:
      - metrics: api/metrics.md
      - scenarios: api/scenarios.md
      - agents: api/agents.md
      - metis_eval: api/metis_eval.md
