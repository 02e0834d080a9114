site_name: drs_torchrl
site_description: TorchRL components for Dynamic Residual Safe RL (DRS-RL) in SUMO
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
# the figure scripts and the raw result files stay in docs/ but are not pages
exclude_docs: |
  *.py
  _ext/
nav:
  - Home: index.md
  - Design: design.md
  - Environment: environment.md
  - Scenarios: scenarios.md
  - Risk: risk.md
  - Learner: learner.md
  - Replay and baselines: replay_and_baselines.md
  - Recipes: recipes.md
  - Extending: extending.md
  - Performance: performance.md
  - Reliability: reliability.md
  - Results:
      - Results: results.md
      - "Issue 31: levers and the trust region": results/issue31/issue31_log.md
      - "Issue 27: many worlds, 3 seeds": results/issue27/issue27_learning.md
      - "Issue 24: log": results/issue24/issue24_log.md
      - "Issue 16: gates": results/issue16/issue16_gates.md
      - "Issue 16: rungs": results/issue16/learnability/learnability.md
      - "Issue 16: reference rows at 0.5 s": results/issue16/reference_di5/reference_di5.md
      - Founding results: results_founding.md
  - API reference:
      - drs_torchrl.envs: api/envs.md
      - drs_torchrl.transforms: api/transforms.md
      - drs_torchrl.modules: api/modules.md
      - drs_torchrl.objectives: api/objectives.md
      - drs_torchrl.data: api/data.md
      - drs_torchrl.evaluation: api/evaluation.md
      - drs_torchrl.training: api/training.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              # types come from the signatures; a documented name that is not a parameter still fails the build
              warn_missing_types: false
              warn_unknown_params: true
            extensions:
              - docs/_ext/griffe_grouped_args.py:GroupedArgs
            show_source: false
            show_submodules: true
            members_order: source
            show_root_heading: true
            heading_level: 2
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
