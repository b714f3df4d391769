site_name: wormjax
site_description: A differentiable simulator of worm gear drive dynamics in JAX
docs_dir: docs
site_dir: site
strict: true
# packages.md is shown inside internals.md; the Griffe extension is code, not a page.
exclude_docs: |
  _ext/
  packages.md
not_in_nav: |
  figures/report.md

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - The model: guide/model.md
      - Start-up and operating state: guide/responses.md
      - Contact laws: guide/contact.md
      - Sweeps and gradients: guide/sweeps-and-gradients.md
      - Tuning: guide/tuning.md
      - Speed response: guide/speed-response.md
      - Several machines: distributed.md
      - The command line and TOML: cli.md
  - The model, term by term: model.md
  - API reference: api.md
  - Results: results.md
  - Internals: internals.md

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            members_order: __all__
            filters: public
            show_submodules: false
            show_source: false
            show_if_no_docstring: true
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
