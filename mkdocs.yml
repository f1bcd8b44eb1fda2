# The API reference: `python -m mkdocs build --strict --site-dir DIR` (tests/test_api_docs.py
# builds it so in a temporary directory; `site/` is never written into the checkout by the suite).
site_name: mapopt
site_description: Multi-MAP 3D trajectory planning beside a macro base station
docs_dir: docs
strict: true

theme:
  name: material
  # No Google Fonts: the pages use the system fonts and load nothing from the network
  font: false
  features:
    - navigation.sections

nav:
  - Home: index.md
  - Model: model.md
  - Results: results.md
  - Robustness: robustness.md
  - Optimality: optimality.md
  - City: city.md
  - Performance: performance.md
  - Architecture: architecture.md
  - API reference:
      - mapopt: api/mapopt.md
      - mapopt.env: api/mapopt.env.md
      - baselines: api/baselines.md
      - learned: api/learned.md
      - evaluation: api/evaluation.md

# The griffe extension and the hook are code, not pages; api/home.md is served as index.md
exclude_docs: |
  api/*.py
  api/home.md
not_in_nav: |
  figures/*.md
hooks:
  - docs/api/hooks.py

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # reST-flavoured plain docstrings (no sections): roles and doctests made Markdown
            extensions:
              - docs/api/griffe_rst.py:ReSTDocstrings
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_submodules: false
            members_order: source
            filters: public
            # a constant such as PRESETS has a #: comment, which griffe does not read as its
            # docstring: listed all the same
            show_if_no_docstring: true
            separate_signature: true
            show_signature_annotations: true
