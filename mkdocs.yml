# The documentation site: docs/*.md and an API reference from the docstrings.
# Build: pip install ".[docs]" && mkdocs build --strict (tests/test_docs_site.py does it).
site_name: bio2haptic
site_description: Biomechanical models of brain surgery rendered as torque on a magnetorheological haptic knob
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Models:
      - Infusion model: infusion-model.md
      - Needle model: needle-model.md
      - Actuator model: actuator-model.md
      - Parameter files: parameter-files.md
  - Rendering:
      - Rendering and checks: rendering.md
      - Controllers: controllers.md
      - Interactive mode: interactive.md
  - Recordings:
      - Diagnosis: diagnosis.md
      - Batch work: batch.md
  - Rig:
      - Rig protocol: rig-protocol.md
      - Rig on the target: rig-target.md
      - Console: console.md
  - Examples:
      - A custom tissue parameter set: examples/custom-tissue.md
      - Stream, then diagnose: examples/stream-and-diagnose.md
      - Identify from sweeps: examples/identify-from-sweeps.md
  - Architecture: architecture.md
  - API reference: api.md
