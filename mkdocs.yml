# The documentation site: `mkdocs serve` (live, http://127.0.0.1:8000) or
# `mkdocs build --strict` (into site/; tests/test_docs_site.py builds it in the suite
# and fails on any warning: a broken link, a page missing from the nav).
site_name: turner
site_description: Safety-layered PLC, CAN and OPC-UA control stack for an autonomous electric compost turner
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# Links between pages (and to their headings) are checked strictly. Files outside
# docs/ (code, results/) are written as code spans, never as links: mkdocs cannot
# check them, and a link to them would break on the built site.
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn

# The generated safety report's JSON and the hook's own source are not pages.
exclude_docs: |
  safety-report.json
  hooks/

hooks:
  - docs/hooks/config_reference.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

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
            heading_level: 2
            members_order: source
            show_signature_annotations: true
            separate_signature: true

nav:
  - Home: index.md
  - Architecture: architecture.md
  - PLC program and modes: plc.md
  - Safety:
      - The safety layer: safety.md
      - The safety case: SAFETY.md
      - Hazards, code and tests (generated): safety-report.md
  - CAN and the MCU handoff: can.md
  - OPC-UA:
      - Navigation to PLC over OPC-UA: opcua.md
      - Clients (UaExpert, node-opcua): opcua-clients.md
  - Navigation: navigation.md
  - Windrows and routes: windrows.md
  - Protective field: protective-field.md
  - Compost data: compost.md
  - Turning planner and hygienisation: planner.md
  - The operator's HMI: hmi.md
  - The bench and fault campaign: bench.md
  - Recording and replay: recording.md
  - Benchmarks: benchmarks.md
  - Configuration reference: configuration.md
  - Deployment:
      - Installing a part: install.md
      - Hosts and systemd units: deploy.md
      - PLC isolation: plc-isolation.md
  - API:
      - safety: api/safety.md
      - dbc: api/dbc.md
