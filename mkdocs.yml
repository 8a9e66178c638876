site_name: bc2rl
site_description: From human demonstrations to a fine-tuned reinforcement-learning policy in one afternoon.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - docs/hooks/cli_reference.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  hooks/
nav:
  - Home: index.md
  - Getting started: guide/getting-started.md
  - User guide:
      - Tasks and experts: guide/tasks.md
      - Recording: guide/recording.md
      - Datasets: guide/datasets.md
      - Behaviour cloning: guide/bc.md
      - Fine-tuning: guide/finetuning.md
      - Corrections and DAgger: guide/corrections.md
      - Experiments: guide/experiments.md
  - The real arm:
      - Overview: guide/real-arm.md
      - Setup and sim-to-real: REAL.md
      - The emulator: guide/emulator.md
  - Results:
      - Results: RESULTS.md
      - What the policy must observe: results/observation.md
      - A warm start that keeps learning: results/warm-start.md
      - "BC's training budget": results/bc.md
      - Demonstration quality: results/demo-quality.md
      - The grasp tasks: results/grasp.md
      - Residual PPO: results/residual.md
      - "LeRobot's imitation policies": results/lerobot-policies.md
      - Few demonstrations: results/few-demos.md
      - The reality gap: results/reality-gap.md
      - System identification: results/sysid.md
      - Learning from corrections: results/corrections.md
      - Archive: results-archive.md
      - Success maps: MAPS.md
      - Benchmarks: BENCHMARKS.md
      - "A residual sweep's trials": residual/push-wide-sweep.md
  - Reference:
      - Command line: reference/cli.md
      - Architecture: guide/architecture.md
      - Contributing: contributing.md
