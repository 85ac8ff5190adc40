# The documentation site: `mkdocs serve` (live) or `mkdocs build --strict` (into site/).
# Needs the `docs` extra (`pip install -e '.[docs]'`); `make test` builds it with --strict
# (tests/docs/test_site.py), offline. Tutorials under docs/tutorials/ run as tests:
# docs/tutorials/index.md says how a page's code blocks are run and checked.
site_name: prgcn_modules
site_description: PR-GCN (ICCV 2021) for RGB-D 6D object pose estimation as drop-in PyTorch modules
docs_dir: docs
strict: true
exclude_docs: |
  api/_package_dir.py

theme:
  name: material
  font: false  # no web fonts: the site reads offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: light mode}

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            # adapters/ and integrations/ are installed as prgcn_modules.adapters and
            # prgcn_modules.integrations (pyproject's package-dir): this extension tells griffe
            extensions:
              - docs/api/_package_dir.py:PackageDir
            docstring_style: google
            docstring_options:
              # the project's docstrings document several parameters in one line
              # ("width, height: image size") and take the types from the annotations
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_signature_annotations: true
            separate_signature: true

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
  - Tutorials:
      - tutorials/index.md
      - "1. Refine a partial cloud with PRN": tutorials/01-refine-with-prn.md
      - "2. Fuse RGB and points with MMF-GCN": tutorials/02-fuse-with-mmfgcn.md
      - "3. Train and evaluate PR-GCN": tutorials/03-train-and-evaluate.md
      - "4. PRN and MMF-GCN in a host model": tutorials/04-adapters.md
      - "5. A module of your own through a plugin": tutorials/05-plugin.md
      - "6. Export to ONNX": tutorials/06-export-onnx.md
  - Guides:
      - Conventions: conventions.md
      - Modules: modules.md
      - Metrics: metrics.md
      - Data: data.md
      - Training and the prgcn commands: engine.md
      - Command-line reference: cli.md
      - Architecture: architecture.md
      - Benchmarks: benchmarks.md
      - Registry and plugins: plugins.md
      - Export: export.md
      - DenseFusion adapter: adapters.md
      - PVN3D adapter: pvn3d.md
      - Studies: studies.md
  - API reference:
      - api/index.md
      - prgcn_modules: api/package.md
      - prgcn_modules.nn: api/nn.md
      - prgcn_modules.ops: api/ops.md
      - prgcn_modules.losses: api/losses.md
      - prgcn_modules.metrics: api/metrics.md
      - prgcn_modules.report: api/report.md
      - prgcn_modules.data: api/data.md
      - prgcn_modules.engine: api/engine.md
      - prgcn_modules.cli: api/cli.md
      - prgcn_modules.errors: api/errors.md
      - prgcn_modules.io: api/io.md
      - prgcn_modules.registry: api/registry.md
      - prgcn_modules.hookspecs: api/hookspecs.md
      - prgcn_modules.plugins: api/plugins.md
      - prgcn_modules.testing: api/testing.md
      - prgcn_modules.export: api/export.md
      - prgcn_modules.adapters: api/adapters.md
      - prgcn_modules.integrations: api/integrations.md
