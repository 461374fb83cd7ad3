site_name: mmteleop
site_description: Shared teleoperation of robot arms under large time-varying delays
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Set-up and command line: setup.md
  - Using a console: console.md
  - Live server:
      - Reference: server.md
      - The door: live_server.md
      - Security: security.md
      - Deployment across sites: deployment.md
  - Simulation: simulation.md
  - Results: results.md
  - Method: method.md
  - Architecture: architecture.md
  - The arm: arm.md
  - A real arm: real_arm.md
  - Performance: performance.md
  - API reference: api.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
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
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]
            members_order: source
