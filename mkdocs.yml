site_name: jaxmec
site_description: JAX end-to-end vectorised simulator and trainer for UAV-assisted MEC in the Internet of Vehicles
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Results: results.md
  - Guide:
      - The model: model.md
      - Traces: traces.md
      - Your own city: your-city.md
      - Training: training.md
      - Baselines and references: baselines.md
      - Reproducing the paper: reproduce.md
      - Sweeps: sweep.md
      - Scaling: scaling.md
      - Reliability: reliability.md
      - Ecosystem: ecosystem.md
      - Performance: performance.md
      - Architecture: architecture.md
  - API reference:
      - jaxmec.env: api/env.md
      - jaxmec.channel: api/channel.md
      - jaxmec.gat: api/gat.md
      - jaxmec.ppo: api/ppo.md
      - jaxmec.load_policy: api/policy.md
      - jaxmec.compat.jaxmarl: api/jaxmarl.md
      - jaxmec.compat.pettingzoo: api/pettingzoo.md
      - jaxmec.compat.torchrl: api/torchrl.md
  - Paper profile report: results/paper/report.md
  - Changelog: changelog.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
  - pymdownx.highlight
  - pymdownx.arithmatex:
      generic: true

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
            show_root_full_path: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            filters: ["!^_"]

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
