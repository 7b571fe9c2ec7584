"""``report.md``, the acceptance report a person reads, from the run's document.

The document is what ``acceptance.json`` holds (built by the acceptance
job); the per-frequency table comes from the measured arrays.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any, cast

import numpy as np


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(20 * np.log10(np.abs(x)))


def _cell(x: float, fmt: str) -> str:
    return "" if not np.isfinite(x) else format(x, fmt)


def frequency_table(
    f_hz: np.ndarray, S_o: np.ndarray, curves: Mapping[str, np.ndarray], coverage: float, std: np.ndarray
) -> list[str]:
    """One row per frequency: gain and phase of the diagonal, the cross terms, the tests."""
    db, deg = _db(S_o), np.degrees(np.angle(S_o))
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a point not measured is all NaN
        rel = coverage * np.nanmax(std.reshape(len(f_hz), -1), axis=1) / np.nanmax(np.abs(S_o).reshape(len(f_hz), -1), axis=1)
    names = [n for n in ("NP", "RS", "RP", "in set") if n in curves]
    head = "| f, Hz | S_o11 dB | S_o11 deg | S_o22 dB | S_o22 deg | S_o12 dB | S_o21 dB | ± % | " + " | ".join(names) + " |"
    rows = [head, "|" + "---:|" * (8 + len(names))]
    for k, f in enumerate(f_hz):
        cells = [
            f"{f:.4g}", _cell(db[k, 0, 0], ".2f"), _cell(deg[k, 0, 0], ".1f"), _cell(db[k, 1, 1], ".2f"),
            _cell(deg[k, 1, 1], ".1f"), _cell(db[k, 0, 1], ".1f"), _cell(db[k, 1, 0], ".1f"), _cell(100 * rel[k], ".2f"),
        ]  # fmt: skip
        cells += [_cell(float(curves[n][k]), ".3f") for n in names]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def report_markdown(doc: Mapping[str, Any], table: Sequence[str], figure: str | None) -> str:
    """The report (see the module docstring)."""
    verdicts = cast(dict[str, bool], doc["verdicts"])
    policy = str(doc["policy"])
    state = "PASSED" if doc["passed"] else "FAILED"
    if not doc.get("complete", True):
        state += " (incomplete measurement)"
    other = ", ".join(f"under `{p}`: {'PASS' if ok else 'FAIL'}" for p, ok in verdicts.items())
    lines = [
        f"# Acceptance: {state}",
        "",
        f"Verdict policy `{policy}` (rig file `[acceptance] policy`); {other}.",
        "",
        *[f"- {line}" for line in cast(list[str], doc["record_lines"])],
        f"- method: {doc['method_text']}",
        f"- rig time {float(doc['rig_time_s']):.2f} s, wall time {float(doc['wall_time_s']):.2f} s",
        "",
        "| result | decides | check | measured |",
        "|---|---|---|---|",
    ]
    for c in cast(list[dict[str, Any]], doc["checks"]):
        verdict = c["verdict_text"] if c["verdict"] == "passed" else f"**{c['verdict_text']}**"
        lines.append(f"| {verdict} | {'yes' if c['decides'] else 'no'} | {c['id']}. {c['name']} | {c['detail']} |")
    notes = cast(list[str], doc.get("notes", []))
    if notes:
        lines += ["", "Notes:", *[f"- {n}" for n in notes]]
    design = doc.get("design")
    if isinstance(design, dict):
        delay = design["computation_delay_samples"] + design["computation_delay_fraction"]
        made = "verified with" if design["method"] == "paper" else "designed for"
        lines += ["", f"Controller: {design['method']} method, {made} {delay:g} sample(s) of computation delay."]
    cert = doc.get("certificate")
    if isinstance(cert, dict):
        lines += [
            "",
            f"Design certificate (the nominal model sampled as the rig runs it, held input, exact delay, "
            f"{doc.get('computation_delay_samples'):g} sample(s) of computation delay): NP {cert['np_peak']:.4f}, "
            f"RP {cert['rp_peak']:.4f} at {cert['rp_peak_hz']:.3g} Hz.",
        ]
    deviations = cast(dict[str, float], doc.get("deviation_from_prediction_db", {}))
    if deviations:
        lines.append(
            "Largest deviation of the measured |S_o11|, |S_o22| from "
            + "; ".join(f"the {name}: {v:.2f} dB" for name, v in deviations.items()) + "."
        )  # fmt: skip
    if table:
        lines += ["", "## S_o and the tests per frequency", "", "± %: the uncertainty of the point (coverage "
                  f"{doc.get('coverage', 2):g}) relative to its largest entry.", "", *table]  # fmt: skip
    if figure:
        lines += ["", f"![acceptance figure]({figure})"]
    return "\n".join(lines) + "\n"


__all__ = ["frequency_table", "report_markdown"]
