# The documentation site: `mkdocs serve` (after `pip install -e ".[docs]"`) serves it at
# http://127.0.0.1:8000; `mkdocs build --strict` builds it into site/ with warnings as errors.
site_name: aippms_opt
site_description: >-
  Adaptive informative path planning with multimodal sensing: GP-PTO trajectory optimisation,
  its baselines and the Rover Exploration benchmark
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: true
exclude_docs: |
  _hooks.py
hooks:
  - docs/_hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/brightness-7
        name: dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/brightness-4
        name: light mode

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
      include: ["notebooks/*.ipynb"]
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: public
            show_if_no_docstring: true
            heading_level: 2
            summary: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Choosing a method: guide/choosing-a-method.md
      - The command line: guide/command-line.md
      - The library at a glance: guide/library.md
      - Your own map: guide/your-own-map.md
      - Custom objectives and constraints: guide/objectives-and-constraints.md
      - Solvers: guide/solvers.md
      - Sweeps, on one machine and on a cluster: guide/sweeps.md
      - Reliability: guide/reliability.md
  - Notebooks:
      - Solver comparison: notebooks/solver_comparison.ipynb
      - Sensor selection: notebooks/sensor_selection.ipynb
      - Custom objectives and dynamics: notebooks/custom_objectives.ipynb
      - A reduced reproduction: notebooks/reproduce_paper.ipynb
      - Your own field: notebooks/your_own_field.ipynb
  - The method: method.md
  - Results:
      - Reproduction of the paper: reproduction.md
      - Benchmarks: benchmarks.md
      - Fields and hyperparameters: fields.md
  - Architecture: architecture.md
  - Development: development.md
  - API reference:
      - reference/index.md
      - Worlds (aippms_opt.problems): reference/problems.md
      - Solvers (aippms_opt.solvers): reference/solvers.md
      - Optimiser (aippms_opt.optim): reference/optim.md
      - Sensor selection (aippms_opt.sensing): reference/sensing.md
      - Planners (aippms_opt.planners): reference/planners.md
      - Belief (aippms_opt.gp and kin): reference/belief.md
      - Episodes, records, metrics: reference/episodes.md
      - Pictures: reference/pictures.md
      - Sweeps (aippms_opt.experiments): reference/experiments.md
      - Errors and input checks: reference/errors.md
      - Command line: reference/cli.md
