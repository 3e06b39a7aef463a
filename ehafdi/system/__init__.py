"""The assembled FDI system on plain arrays (notes/fdi-system-evaluation.md).

A *system* is detectors — hypotheses with fixed thresholds and the fault group each declares —
read from a system file (:func:`load_system`). :func:`diagnose` turns the detectors' per-sample
decisions into NF / a group / ambiguous; :func:`run_outcomes` gives each run's decision, detection
time, first permanent detection and isolation; :func:`mode_result` and :func:`evaluation` give the
run and sample confusion matrices, delays, DAMADICS-style indices and minimum magnitudes;
:func:`choose_point` picks a detector's thresholds within its share of a false-alarm budget.
This package works on arrays and evaluators: it never imports the plant, the estimators, the
bank or the studies.
"""

from ehafdi.system.diagnosis import (
    RunOutcomes,
    detector_decisions,
    diagnose,
    first_permanent,
    persistent_first,
    run_outcomes,
)
from ehafdi.system.evaluate import Evaluation, evaluation, mode_outcomes
from ehafdi.system.metrics import (
    MinMagnitude,
    ModeResult,
    false_alarms_per_hour,
    min_magnitude,
    mode_result,
)
from ehafdi.system.spec import (
    AMBIGUOUS,
    NF_LABEL,
    DesignRuns,
    Detector,
    System,
    group_label,
    load_system,
    parse_group,
    system_from_toml,
    system_to_toml,
)
from ehafdi.system.thresholds import SPLITS, Choice, choose_point, split_budget

__all__ = [
    "AMBIGUOUS",
    "NF_LABEL",
    "SPLITS",
    "Choice",
    "DesignRuns",
    "Detector",
    "Evaluation",
    "MinMagnitude",
    "ModeResult",
    "RunOutcomes",
    "System",
    "choose_point",
    "detector_decisions",
    "diagnose",
    "evaluation",
    "false_alarms_per_hour",
    "first_permanent",
    "group_label",
    "load_system",
    "min_magnitude",
    "mode_outcomes",
    "mode_result",
    "parse_group",
    "persistent_first",
    "run_outcomes",
    "split_budget",
    "system_from_toml",
    "system_to_toml",
]
