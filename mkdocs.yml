# The docs site: python -m mkdocs serve (live preview) or python -m mkdocs build --strict (tests/test_docs.py builds it)
site_name: blrhac-rl
site_description: BLR-HAC on TorchRL — assistive agents that learn a person's preferences while working with them
docs_dir: docs
site_dir: site
# evidence is data for recipes/docs_tables.py, not pages; the site links to it by path
exclude_docs: |
  evidence/
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            show_signature_annotations: false
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Reproduction and the authors' protocol: reproduction.md
  - The adaptation experiment: adaptation.md
  - Asking: asking.md
  - The live assistant and running a study: assistant.md
  - A study online (Prolific, MTurk, a proxy): study-online.md
  - Real human preferences (Housekeep): housekeep.md
  - Scaling out: scaling.md
  - Speed: speed.md
  - Speed history (the dated lab log): speed-history.md
  - What is checked: checks.md
  - Architecture: architecture.md
  - Ablations: ablations.md
  - API reference: reference.md
