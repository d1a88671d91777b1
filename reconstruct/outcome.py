"""Whether a reconstruction is complete, partial or failed, read from its report.json content.

A run is *complete* when every listed image was loaded and registered and no stage raised;
*partial* when a model was made but images were skipped, failed or left unregistered, a pair
defeated an estimator (its reason says "failed ("), or GPS fixes could not georeference it
(too few, along one line with no cue for the turn about it, or far off the model); *failed* when no image was registered. Pairs
that simply do not overlap (too few matches or inliers) are normal in exhaustive matching and are
counted, not held against the run. The CLI maps the three to exit statuses 0, 3 and 2.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

COMPLETE, PARTIAL, FAILED = "complete", "partial", "failed"


@dataclass(frozen=True, slots=True)
class RunOutcome:
    """status: COMPLETE, PARTIAL or FAILED. problems: one line per thing skipped and why (what
    makes the run partial). notes: counts worth showing that do not (e.g. non-overlapping pairs)."""

    status: str
    problems: tuple[str, ...]
    notes: tuple[str, ...]


def _reason_counts(items: list[dict]) -> str:
    counts = Counter((it.get("reason") or "unknown").split(":")[0] for it in items)
    return "; ".join(f"{n} x {reason}" for reason, n in counts.most_common(3)) + (" ..." if len(counts) > 3 else "")


def reconstruction_outcome(report: dict, max_listed: int = 10) -> RunOutcome:
    """The outcome of the run whose report.json content is `report` (`reconstruct.report`)."""
    problems: list[str] = []
    notes: list[str] = []
    images = report.get("images", {})
    for item in images.get("failed", [])[:max_listed]:
        problems.append(f"image {item['name']} skipped: {item['reason']}")
    if len(images.get("failed", [])) > max_listed:
        problems.append(f"... and {len(images['failed']) - max_listed} more images skipped (report.json: images.failed)")
    failed_names = {it["name"] for it in images.get("failed", [])}
    unregistered = [u for u in report.get("registration", {}).get("unregistered", []) if u["name"] not in failed_names]
    for item in unregistered[:max_listed]:
        problems.append(f"image {item['name']} not registered: {item['reason']}")
    if len(unregistered) > max_listed:
        problems.append(f"... and {len(unregistered) - max_listed} more images not registered "
                        "(report.json: registration.unregistered)")
    pairs = report.get("pairs", {})
    failed_pairs = pairs.get("failed", [])
    broken = [p for p in failed_pairs if "failed (" in (p.get("reason") or "")]
    for item in broken[:max_listed]:
        problems.append(f"pair {item['pair'][0]} / {item['pair'][1]}: {item['reason']}")
    if len(failed_pairs) > len(broken):
        rest = [p for p in failed_pairs if p not in broken]
        notes.append(f"{len(rest)} of {pairs.get('num_pairs', 0)} pairs not verified ({_reason_counts(rest)})")
    for err in report.get("stage_errors", []):
        problems.append(f"stage error: {err}")
    georef = report.get("georeference") or {}
    if georef and not georef.get("applied"):
        problems.append(f"not georeferenced ({georef.get('reason')}): the model is in its own frame, not the GPS "
                        "fixes' east-north-up")
    elif str(georef.get("roll_about_line", "")).startswith("undetermined"):
        problems.append(f"georeferenced along one line, its turn about the line {georef['roll_about_line']}")
    if georef.get("misfit"):
        problems.append(f"georeference: {georef['misfit']}")
    registered = report.get("registration", {}).get("num_registered", 0)
    status = FAILED if registered == 0 else PARTIAL if problems else COMPLETE
    return RunOutcome(status, tuple(problems), tuple(notes))
