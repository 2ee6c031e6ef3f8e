site_name: sb3_pointcloud
site_description: 3D point-cloud reinforcement learning for Stable-Baselines3 (PointNet, sparse conv, DrQ)
repo_name: sb3_pointcloud
docs_dir: docs
strict: true
# The hook and griffe extension live beside the pages but are not pages.
exclude_docs: |
  *.py
  __pycache__/

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
  palette:
    - scheme: default

nav:
  - Home: index.md
  - Installation: installation.md
  - Quickstart: quickstart.md
  - Observation pipeline: pipeline.md
  - Algorithms: algorithms.md
  - Sparse conv speed: sparse_conv.md
  - Environments: envs.md
  - Your own env: your_own_env.md
  - ManiSkill3: maniskill.md
  - RL Zoo and Optuna: zoo.md
  - Visualisation: visualization.md
  - Results:
      - At a glance: results.md
      - Reacher3D: experiments/reacher3d.md
      - Robustness: experiments/robustness.md
      - Augmentation and sparse conv: experiments/augmentation.md
      - More augmentations: experiments/more_augmentations.md
      - Max-pool: experiments/maxpool.md
      - DMC point counts: experiments/dmc_points.md
      - Temporal encoding: experiments/temporal.md
      - PlaNet-100k: experiments/planet100k.md
      - bf16: experiments/bf16.md
      - GPU-sized: experiments/gpu_sized.md
      - The grid on a cluster: experiments/cluster_grid.md
  - Experiments on a cluster: cluster.md
  - Troubleshooting: troubleshooting.md
  - API reference: api.md

validation:
  nav:
    not_found: warn
  links:
    not_found: warn
    anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            docstring_options:
              warn_missing_types: false
            extensions:
              - docs/griffe_rst.py:ReSTRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3
            filters: ["!^_"]
            merge_init_into_class: true
