site_name: hidyn
site_description: Hierarchical inverse dynamics (strict-priority QP cascades) for torque-controlled humanoids
repo_name: hidyn
docs_dir: docs
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  _hooks/
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
hooks:
  - docs/_hooks/cli_reference.py
  - docs/_hooks/sphinx_roles.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # types live in the signatures, not in the docstrings
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            filters: ["!^_"]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Tasks and constraints: tasks.md
  - Stacks: stacks.md
  - Robots: robots.md
  - Experiments: experiments.md
  - Balance: balance.md
  - Results: results.md
  - CLI reference: cli.md
  - Robot drivers: robot-driver.md
  - Real time: realtime.md
  - Design notes: design.md
  - Contributing: contributing.md
  - API reference:
      - hidyn.errors: api/errors.md
      - hidyn.hqp: api/hqp.md
      - hidyn.model: api/model.md
      - hidyn.tasks: api/tasks.md
      - hidyn.controller: api/controller.md
      - hidyn.sim: api/sim.md
      - hidyn.experiments: api/experiments.md
