"""JUnit XML of an acceptance run, for the test station.

One test case per check, with the time its evaluation took; the suite
carries the station's records as properties, its start time and the whole
run's time. A check the verdict policy does not count is reported, but as
an informational case (its outcome in ``system-out``), so that the
station's count of failures is the policy's verdict: a check that decides
and is skipped (not shown, e.g. a stability evidence that is inconclusive)
is no pass, and where nothing else that decides failed it is the failure
("not shown: ..."), never a suite without failures under a failed verdict.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

from rig.config.acceptance import Check, Verdict
from rig.config.records import StationRecord

_ELEMENT = {Verdict.FAILED: "failure", Verdict.MARGINAL: "failure", Verdict.ERROR: "error", Verdict.SKIPPED: "skipped"}


def write_junit(
    path: Path, checks: list[Check], record: StationRecord, suite_time_s: float, properties: Mapping[str, object]
) -> None:
    """The file (see the module docstring)."""
    deciding = [c for c in checks if c.decides]
    count = {v: sum(c.verdict is v for c in deciding) for v in Verdict}
    # a failed verdict shows as a failure: the skipped checks are it when nothing else failed
    skip_fails = count[Verdict.FAILED] + count[Verdict.MARGINAL] == 0 and count[Verdict.SKIPPED] > 0
    failures = count[Verdict.FAILED] + count[Verdict.MARGINAL] + (count[Verdict.SKIPPED] if skip_fails else 0)
    suites = ET.Element("testsuites")
    suite = ET.SubElement(
        suites, "testsuite", name="gimbal-rig acceptance", tests=str(len(checks)),
        failures=str(failures), errors=str(count[Verdict.ERROR]),
        skipped=str(0 if skip_fails else count[Verdict.SKIPPED]), time=f"{suite_time_s:.3f}",
        timestamp=record.started, hostname=record.station or "unknown",
    )  # fmt: skip
    props = ET.SubElement(suite, "properties")
    for key, value in {**record.to_json(), **properties}.items():
        ET.SubElement(props, "property", name=str(key), value=str(value))
    for c in checks:
        classname = "gimbal-rig.acceptance" + ("" if c.decides else ".informational")
        case = ET.SubElement(suite, "testcase", classname=classname, name=c.name, time=f"{c.time_s:.3f}")
        if not c.decides:
            ET.SubElement(case, "system-out").text = f"informational ({c.verdict.value}): {c.detail}"
        elif c.verdict is Verdict.PASSED:
            ET.SubElement(case, "system-out").text = c.detail
        elif c.verdict is Verdict.SKIPPED and skip_fails:
            message = "not shown: " + c.detail
            ET.SubElement(case, "failure", message=message).text = message
        else:
            message = ("marginal: " if c.verdict is Verdict.MARGINAL else "") + c.detail
            ET.SubElement(case, _ELEMENT[c.verdict], message=message).text = message
    ET.ElementTree(suites).write(path, encoding="utf-8", xml_declaration=True)


__all__ = ["write_junit"]
