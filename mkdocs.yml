site_name: slungsim
site_description: Live simulation of three quadrotors carrying a slung payload under a neural CCM controller and a UDE
copyright: Apache-2.0; the authors' checkpoint and recordings are theirs (NOTICE)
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

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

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
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false

validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Installing and running: install.md
  - The live service: live-service.md
  - A/B twin: twin.md
  - Scenarios and recordings: scenarios.md
  - Monte-Carlo campaigns: campaigns.md
  - Baseline controllers and Gymnasium: controllers.md
  - Training and certification: training.md
  - Sweeps: sweeps.md
  - Reproduce the paper: reproduction.md
  - The model: model.md
  - Python API: python-api.md
  - Command line: cli.md
  - Architecture: architecture.md
  - Benchmarks:
      - Current figures: benchmarks.md
      - History: benchmarks-history.md
  - History: history.md
  - Troubleshooting: troubleshooting.md
  - Glossary: glossary.md
  - API reference:
      - sim_core: api/sim_core.md
      - sim_core.params: api/params.md
      - sim_core.ccm: api/ccm.md
      - Scenarios and recordings: api/scenarios.md
      - sim_core.campaign: api/campaign.md
      - sim_core.sweep: api/sweep.md
      - sim_core.twin: api/twin.md
