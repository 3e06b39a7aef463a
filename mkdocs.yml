site_name: ehafdi
site_description: Fault detection and isolation design for an electro-hydraulic actuator
docs_dir: docs
strict: true
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - The model: model.md
  - Estimators: estimators.md
  - Writing a plugin: plugins.md
  - Hypotheses: hypotheses.md
  - D-matrix and isolation: dmatrix.md
  - ROC and thresholds: roc.md
  - The assembled system: system.md
  - The paper, reproduced: paper.md
  - The residual bank: bank.md
  - CLI reference: cli.md
  - Performance: performance.md
