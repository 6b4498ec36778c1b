# The documentation site: `mkdocs build --strict` (CI, .ci/run) or `mkdocs serve` (a live
# preview on http://127.0.0.1:8000). Offline: no CDN fonts, the local search plugin; the
# tutorials (docs/tutorials/*.py, jupytext percent scripts) are executed by
# docs/hooks/tutorials.py when the site is built.
site_name: pvfc
site_description: Passive Velocity Field Control of cooperative mobile robots, in Python and JAX
strict: true
docs_dir: docs
site_dir: site
use_directory_urls: true
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/tutorials.py
  - docs/hooks/reference.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            # the part protocols (pvfc.parts) document their methods' parameters in the
            # class docstring, which griffe would report as unknown parameters
            docstring_options: {warn_unknown_params: false, warn_missing_types: false}
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            heading_level: 2
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc: {permalink: true}
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.arithmatex: {generic: true}
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - tutorials/index.md
      - Reproduce the paper: tutorials/reproduce_paper.md
      - Your own payload and N robots: tutorials/payload_and_robots.md
      - A study and its report: tutorials/study_report.md
      - Tuning with gradients: tutorials/tuning.md
      - General PVFC on a two-link arm: tutorials/two_link_arm.md
  - User guide:
      - The paper reproduced: paper.md
      - The experiment as it really was: experiment.md
      - Passivity and its remedies: passivity-remedies.md
      - Passivity budget under noise: passivity.md
      - General PVFC for any mechanism: general-pvfc.md
      - Fields and tasks: fields.md
      - Missions (schedules): missions.md
      - N robots and payloads: robots-payloads.md
      - Sensors and the believed model: sensors.md
      - Identification: identification.md
      - Hardware values the paper does not give: hardware.md
      - Deployment on real robots: deploy.md
      - The network (delay, loss): network.md
      - MuJoCo: mujoco.md
      - Studies on Dask: studies.md
      - Stability analysis and tuning: stability.md
      - Robustness: robustness.md
      - The paper's open questions: open-questions.md
      - Results, export and reports: results.md
      - Export to Foxglove and ROS 2: export.md
      - Command line: cli.md
      - Guarantees: guarantees.md
      - Performance: performance.md
      - Extending pvfc: extending.md
  - API reference:
      - reference/index.md
      - pvfc.core: reference/core.md
      - pvfc.fields: reference/fields.md
      - pvfc.scenarios: reference/scenarios.md
      - pvfc.sim: reference/sim.md
      - pvfc.control: reference/control.md
      - pvfc.sensors: reference/sensors.md
      - pvfc.models: reference/models.md
      - pvfc.plants: reference/plants.md
      - pvfc.analysis: reference/analysis.md
      - pvfc.study: reference/study.md
      - pvfc.identify: reference/identify.md
      - pvfc.io: reference/io.md
      - pvfc.viz: reference/viz.md
      - pvfc.deploy: reference/deploy.md
      - pvfc.registry, parts, runtime: reference/infrastructure.md
      - Other modules: reference/other.md
