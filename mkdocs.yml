site_name: wheel-legged-manipulation
site_description: Loco-manipulation toolkit for an arm-equipped wheel-legged robot on MuJoCo
docs_dir: docs
theme:
  name: material
  features:
    - content.code.copy
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.highlight
  - pymdownx.superfences
# a broken link or anchor fails `mkdocs build --strict`
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Commands: commands.md
  - How the parts fit: architecture.md
  - Observation and action: observation.md
  - Tasks: tasks.md
  - Sharded runs: sharding.md
  - Measured figures: figures.md
  - Result folders and staleness: results.md
  - The hybrid supervisor: hybrid.md
  - A precise policy: precision.md
  - Earlier policies: policy_history.md
  - Design notes: design.md
  - Domain randomisation: randomization.md
  - Expert datasets: datasets.md
