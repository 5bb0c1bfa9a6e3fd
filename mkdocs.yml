site_name: plume-rl
site_description: TorchRL-native plume tracing — AUVs learn to find a chemical source in a turbulent flow.
repo_name: plume-rl
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  font: false  # system fonts: the site loads nothing from the internet (MathJax is vendored below)
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
hooks:
  - docs/hooks/cli_reference.py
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
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
extra_javascript:
  - assets/mathjax/es5/tex-mml-chtml.js  # MathJax 3.2.2 (Apache-2.0), from its npm package: the docs work offline
nav:
  - Home: index.md
  - Concepts:
      - The plume-tracing POMDP: concepts.md
      - Plume and flow models: physics.md
      - Scenarios: scenarios.md
      - The DP expert: dp-expert.md
  - Tutorials:
      - tutorials/index.md
      - 1. First episodes and a recording: tutorials/first-episodes.md
      - 2. Write a scenario: tutorials/write-a-scenario.md
      - 3. Write a transform: tutorials/write-a-transform.md
      - 4. Train each recipe: tutorials/train-recipes.md
      - 5. Supervised pretraining: tutorials/supervised-pretraining.md
      - 6. Evaluate and compare policies: tutorials/evaluate-and-compare.md
      - 7. Visualise with rerun: tutorials/visualise-with-rerun.md
      - 8. Bring your own plume data: tutorials/bring-your-own-plume.md
      - 9. Sweep seeds and values on Ray: tutorials/sweep-on-ray.md
      - 10. Gymnasium, Stable-Baselines3 and CleanRL: tutorials/gymnasium-and-sb3.md
      - 11. Measure a plume: tutorials/plume-statistics.md
  - Guides:
      - Command line: cli.md
      - Training: training.md
      - "Scale-out: sweeps on Ray": scale-out.md
      - Collectors and parallel envs: collectors.md
      - Evaluation protocol: evaluation.md
      - Classical baselines: baselines.md
      - Demonstrations: demonstrations.md
      - Recorded plumes: recorded-plumes.md
      - Plume statistics: plume-statistics.md
      - Visualisation: visualisation.md
  - Figures of merit: figures-of-merit.md
  - API reference:
      - Environment: api/envs.md
      - Physics: api/physics.md
      - Transforms: api/transforms.md
      - Networks and exploration: api/modules.md
      - Training: api/training.md
      - Evaluation: api/evaluation.md
      - Policies: api/policies.md
      - Visualisation: api/viz.md
      - Runs: api/runs.md
      - Scale-out: api/scaleout.md
  - Development: development.md
  - Changelog: changelog.md
