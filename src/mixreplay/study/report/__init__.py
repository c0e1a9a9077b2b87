"""The report of a study: figures, tables and the paper's claims, from saved results only.

One module per job, imports pointing one way (loading <- statistics <- claims <-
variant_claims; tables, figures <- writing <- cli):

- `loading`: a run folder's finished cells as arrays (`collect`, `policy_view`), the
  metrics and policies reported (`METRICS`, `POLICIES`), `ReportError`.
- `statistics`: per-seed final values, AUC and volatility, bootstrap intervals, the
  t-tests; `summary_table`.
- `claims`: the paper's four claims on one grid (`check_claims`, `ClaimRecord`).
- `variant_claims`: the two claims across a study's variants (quality speed-up,
  alignment dip).
- `tables`: the Markdown tables and the lines on the study's set-up.
- `figures`: the learning-curve figures.
- `writing`: run_dir/report/ (`write_report`, `write_variants_report`).
- `cli`: `mixreplay report RUN_DIR` (its --help lists what the report holds and how
  each claim is tested).
"""

from mixreplay.study.report.claims import (
    ALPHA,
    CLAIM_TESTS,
    CLAIMS,
    SIMILAR_MARGIN,
    ClaimRecord,
    check_claims,
    claim_faster_convergence,
    claim_fewer_steps,
    claim_half_most_volatile,
    claim_similar_success,
)
from mixreplay.study.report.figures import plot_metric, plot_variants
from mixreplay.study.report.loading import (
    FINAL_WINDOW,
    METRICS,
    NO_SUCCESS_RULE,
    POLICIES,
    MismatchedCellError,
    ReportError,
    collect,
    policy_view,
)
from mixreplay.study.report.mixing_claims import (
    MIXING_CLAIMS,
    PRIORITY_CLAIM,
    SCHEDULE_CLAIM,
    SYMMETRIC_CLAIM,
    claim_priority_finds_best_p,
    claim_schedule_beats_constant,
    claim_symmetric_differs,
)
from mixreplay.study.report.statistics import (
    N_RESAMPLES,
    bootstrap_ci,
    interpolated_episodes_to_threshold,
    summary_table,
)
from mixreplay.study.report.tables import (
    CROSS_COLUMNS,
    axis_lines,
    markdown_table,
    variants_table,
)
from mixreplay.study.report.variant_claims import (
    ALIGNMENT_CLAIM,
    QUALITY_CLAIM,
    VARIANT_CLAIMS,
    claim_alignment_dip,
    claim_quality_speedup,
)
from mixreplay.study.report.writing import write_report, write_variants_report

__all__ = [
    "ALIGNMENT_CLAIM", "ALPHA", "CLAIMS", "CLAIM_TESTS", "CROSS_COLUMNS", "FINAL_WINDOW",
    "METRICS", "MIXING_CLAIMS", "NO_SUCCESS_RULE", "PRIORITY_CLAIM", "SCHEDULE_CLAIM",
    "SYMMETRIC_CLAIM", "N_RESAMPLES", "POLICIES", "QUALITY_CLAIM",
    "SIMILAR_MARGIN", "VARIANT_CLAIMS", "ClaimRecord", "MismatchedCellError", "ReportError",
    "axis_lines",
    "bootstrap_ci", "check_claims", "claim_alignment_dip", "claim_faster_convergence",
    "claim_fewer_steps", "claim_half_most_volatile", "claim_priority_finds_best_p",
    "claim_quality_speedup", "claim_schedule_beats_constant", "claim_symmetric_differs",
    "claim_similar_success", "collect", "interpolated_episodes_to_threshold",
    "markdown_table", "plot_metric", "plot_variants", "policy_view", "summary_table",
    "variants_table", "write_report", "write_variants_report",
]
