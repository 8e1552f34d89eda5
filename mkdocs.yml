site_name: omega0
site_description: "ω-0: a latent predictive world-action model for humanoid whole-body loco-manipulation"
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

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Command-line reference: cli.md
  - The benchmark: benchmark.md
  - Training: training.md
  - The paper's tables: paper-tables.md
  - Learning log: learning-log.md
  - Human motion: human-motion.md
  - Deployment:
      - SONIC on a real G1: deployment.md
      - Runtime and policy server: runtime.md
      - Policy protocol: protocol.md
  - Data format: data-format.md
  - Errors and failure behaviour: errors.md
  - Performance: performance.md
  - What is simplified, and why: simplified.md
  - Licenses: licenses.md

markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
  - pymdownx.superfences
  - pymdownx.snippets:
      # Pages include the package READMEs from the source tree, so the two never drift apart.
      base_path: ["."]
      check_paths: true

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
