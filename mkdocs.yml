site_name: atr-jax
site_description: Actuation topology reduction of robot hands (Hammond et al.) in JAX + MuJoCo
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
exclude_docs: |
  hooks/
not_in_nav: |
  cpu_run/
  cpu_seeds/
  paper_h100/
  paper_seeds/
  shadow_hand/
hooks:
  - docs/hooks/pages.py
  - docs/hooks/structure.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_options:
              warnings: false
nav:
  - Home: index.md
  - User guide: guide.md
  - Configuration reference: configuration.md
  - Outputs and file schemas: outputs.md
  - Planners and performance: performance.md
  - "Searches: annealing and gradients": planners.md
  - Reliability: reliability.md
  - Fidelity: fidelity.md
  - Architecture: architecture.md
  - Contributing: contributing.md
  - API reference: api.md
validation:
  links:
    anchors: warn
