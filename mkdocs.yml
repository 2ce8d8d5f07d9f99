site_name: RIFT-sim
site_description: AV-centric closed-loop traffic simulation on highway-env road networks, with learned, controllable background vehicles.
repo_name: rift-sim
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/sphinx_roles.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [packages]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            docstring_section_style: list
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: false

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Guides:
      - The environment: environment.md
      - Scenarios: scenarios.md
      - Training an AV: av_training.md
      - External RL libraries: integrations.md
      - Forward simulation: forward_simulation.md
      - Metrics: metrics.md
      - AV testing: av_testing.md
      - AV zoo: av_zoo.md
      - The planner: planner.md
      - Fine-tuning: finetuning.md
      - Adversarial baselines: adversarial.md
      - Results: results.md
      - Performance: performance.md
      - Ray clusters: ray.md
      - Reliability: reliability.md
  - API reference:
      - Overview: api/index.md
      - PettingZoo env: api/parallel_env.md
      - Gymnasium CBV env: api/gym_env.md
      - Gymnasium AV env: api/av_env.md
      - Configuration: api/config.md
      - Scenarios: api/scenarios.md
      - Integrations: api/integrations.md
      - Policies, observations, actions: api/policies.md
      - Rewards and metrics: api/metrics.md
      - Planner (rift_agents): api/planner.md
      - Fine-tuning (rift_agents): api/finetuning.md
      - Adversarial baselines: api/adversarial.md
