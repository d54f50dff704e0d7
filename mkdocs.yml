site_name: symilc
site_description: Iterative learning control for nonlinear systems with an uncertain state delay
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
  /benchmarks/
hooks:
  - docs/hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - awesome-pages          # the nav comes from docs/.pages; every file in docs/guide/ is listed on its own
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_if_no_docstring: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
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
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
