site_name: ase_foam
site_description: Ripening wet foams and jammed soft spheres, an ASE plugin
repo_url: ""
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - The model: model.md
  - Protocols: protocols.md
  - Integrators, speed and accuracy: integrators.md
  - Analysis: analysis.md
  - Rheology and shear: rheology.md
  - Command line: cli.md
  - ASE, MDAnalysis and OVITO: ecosystem.md
  - The paper at its scale: paper.md
  - Figure gallery: gallery.md
  - Studies on Dask: study.md
  - Reliability: reliability.md
  - Benchmarks: benchmarks.md
  - API reference: api.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
extra_javascript:
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            merge_init_into_class: true
            show_signature_annotations: false
            filters: ["!^_"]
