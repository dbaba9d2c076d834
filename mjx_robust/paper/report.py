"""The paper's claims as a section of a report (``mjx-robust report --claims``)."""

from __future__ import annotations

from collections.abc import Sequence

from mjx_robust.experiments import RunRecord, departures_markdown
from mjx_robust.paper.claims import claims_by_variant, markdown_claims, settings_variant
from mjx_robust.paper.coverage import add_coverage

__all__ = ["claims_markdown"]


def claims_markdown(records: Sequence[RunRecord]) -> str:
    """The claims tables, one per settings variant, then where the scenarios' defaults differ from the
    paper: markdown for :func:`mjx_robust.experiments.markdown_report`'s ``sections``. Fills the search
    runs' ``coverage`` first (:func:`~mjx_robust.paper.coverage.add_coverage`)."""
    add_coverage(records)
    lines = [
        "## The paper's claims",
        "",
        "Each claim is judged on the runs of one settings variant at a time (the runs' recorded repair settings "
        "against `config.paper_settings()`), so the default matrix and the paper-exact matrix each get a table.",
        "",
    ]
    for label, verdicts in claims_by_variant(records).items():
        n = sum(settings_variant(r) == label for r in records)
        lines += [f"### Claims: {label}", "", f"{n} runs.", "", markdown_claims(verdicts, heading_level=4)]
    lines.append(departures_markdown([r.scenario for r in records]))
    return "\n".join(lines)  # departures_markdown ends the text with its newline
