site_name: ehafdi
site_description: Fault detection and isolation design for an electro-hydraulic actuator
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - Writing a plugin: plugins.md
  - Model: model.md
  - Estimators: estimators.md
  - Hypotheses: hypotheses.md
  - D-matrix: dmatrix.md
  - ROC: roc.md
