# The documentation site: `make docs` builds it into site/ (mkdocs build --strict: any
# warning, such as a broken link or a notebook cell that raises, fails the build).
site_name: broil
site_description: >-
  B-REX reward posteriors from ranked demonstrations and BROIL robust policies:
  exact (linear programming) and by policy gradients
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false   # site/ opens from the file system, page.html beside page.html

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy

nav:
  - Home: index.md
  - Tutorial:
      - tutorial/index.md
      - tutorial/01_risk_by_hand.md
      - tutorial/02_the_exact_answer.md
      - tutorial/03_brex.md
      - tutorial/04_policy_gradients.md
      - tutorial/05_end_to_end.md
  - Guide:
      - python.md
      - cli.md
      - brex.md
      - pg.md
      - erm.md
      - robustness.md
  - Results:
      - lp-benchmark.md
      - colgen.md
      - references.md
      - pg-vs-references.md
      - lp-vs-pg.md
      - gradient-check.md
      - pointbot.md
      - mujoco.md
      - learned.md
      - gallery.md
  - Design:
      - design.md
      - layout.md
  - API reference:
      - api/index.md
      - api/broil.md
      - api/envs.md
      - api/lp.md
      - api/pg.md
      - api/app.md

# generated pages beside their data, kept out of the navigation (the data, JSON, stays
# out of the site: exclude_docs)
not_in_nav: |
  references/
  learned/
exclude_docs: |
  __pycache__/
  tutorial/conftest.py
  agreement/
  references/*.json
  gradient_check/*.json
  learned/**/*.json

# the tutorial's notebook pages share one style sheet (docs_hooks.py)
hooks:
  - docs_hooks.py

plugins:
  - search
  - mkdocs-jupyter:
      include: ["tutorial/0*.md"]
      execute: true
      allow_errors: false
      cache: false          # always run them: the outputs show what the code does now
      include_source: true  # a download link to the notebook's source
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]
            show_attribute_values: false   # a field's default is in its table, not its code

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - pymdownx.details
  - pymdownx.superfences
  - toc:
      permalink: true
