site_name: riskmpc
site_description: Risk-aware MPC navigation among moving people with learned, uncertainty-aware prediction
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Quickstart: index.md
  - The paper in code: paper.md
  - Parameters and tuning: tuning.md
  - Benchmarks: benchmarks.md
  - Robots and ROS 2: robot.md
  - Gymnasium: gymnasium.md
  - Command line: cli.md
  - Design:
      - Architecture: architecture.md
      - Solvers: solvers.md
      - Prediction: prediction.md
      - Real time: realtime.md
      - Faults: faults.md
  - API reference: api.md
markdown_extensions:
  - admonition
  - tables
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 3
validation:
  links:
    # pages include README.md and benchmarks/README.md, whose links point into the repository (src/, tests/)
    not_found: info
    unrecognized_links: info
