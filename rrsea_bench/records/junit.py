"""JUnit XML for CI servers and production lines (the format Jenkins, GitLab and GitHub read).

One <testsuite> a run, its unit, operator and station as properties; in it one <testcase> for
the run itself (an <error> where it was ABORTED or ERROR, a <failure> where it FAILed) and one
per checked metric (a <failure> where it is outside its limits). Built with xml.etree.
"""

from __future__ import annotations

import datetime as dt
import math
import re
import socket
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rrsea_bench.log.folder import write_atomic
from rrsea_bench.types import Outcome

_NOT_XML = re.compile(r"[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


@dataclass
class CheckResult:
    """One metric checked against the protocol's limits."""

    name: str
    value: float | None
    passed: bool
    unit: str = ""
    min: float | None = None
    max: float | None = None

    def describe(self) -> str:
        """`overshoot_pct_6nm = 50.8 % (limits ≤ 40)`."""
        value = "not finite" if self.value is None or not math.isfinite(self.value) else f"{self.value:.6g}"
        unit = f" {self.unit}" if self.unit and self.value is not None else ""
        bounds = " and ".join(b for b in (f"≥ {self.min:g}" if self.min is not None else "",
                                          f"≤ {self.max:g}" if self.max is not None else "") if b)
        return f"{self.name} = {value}{unit} (limits {bounds or 'none'})"


@dataclass
class RunVerdict:
    """A run as JUnit reports it: its outcome, why, and the checks that judged it."""

    name: str                      # e.g. "step" or "#12 step SN-0042": the suite's name
    outcome: str                   # PASS, FAIL, ABORTED, ERROR
    reason: str = ""               # why it did not PASS
    time_s: float = 0.0
    timestamp: dt.datetime | None = None
    checks: list[CheckResult] = field(default_factory=list)
    properties: dict[str, str] = field(default_factory=dict)   # unit, operator, station, log


def from_metrics(payload: Mapping[str, Any], *, name: str | None = None, time_s: float = 0.0,
                 timestamp: dt.datetime | None = None,
                 properties: Mapping[str, str | None] | None = None) -> RunVerdict:
    """A verdict from a run's metrics.json (what Analysis.to_dict writes, or an ABORTED one)."""
    units = payload.get("units") or {}
    checks = [CheckResult(str(metric), _number(c.get("value")), bool(c.get("pass")),
                          str(units.get(metric, "")), _number(c.get("min")), _number(c.get("max")))
              for metric, c in (payload.get("checks") or {}).items() if isinstance(c, Mapping)]
    outcome = str(payload.get("outcome") or Outcome.ERROR)
    failures = payload.get("failures") or []
    reason = str(payload.get("reason") or "; ".join(map(str, failures))
                 or ("" if outcome == Outcome.PASS else f"ended: {payload.get('end_reason')}"))
    return RunVerdict(name or str(payload.get("protocol", "run")), outcome, reason, time_s, timestamp, checks,
                      {k: str(v) for k, v in (properties or {}).items() if v is not None and v != ""})


def junit_tree(results: Iterable[RunVerdict], name: str = "rrsea-bench") -> ET.ElementTree:
    """The XML document: <testsuites> holding one <testsuite> per run."""
    root = ET.Element("testsuites", name=_text(name))
    totals = {"tests": 0, "failures": 0, "errors": 0}
    total_time = 0.0
    for run in results:
        suite = _suite(run)
        root.append(suite)
        for key in totals:
            totals[key] += int(suite.get(key, "0"))
        total_time += max(run.time_s, 0.0)
    root.set("tests", str(totals["tests"]))
    root.set("failures", str(totals["failures"]))
    root.set("errors", str(totals["errors"]))
    root.set("time", _seconds(total_time))
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(results: Iterable[RunVerdict], path: Path, name: str = "rrsea-bench") -> Path:
    """Write the JUnit XML file whole or not at all (a temporary file, then renamed)."""
    root = junit_tree(results, name).getroot()
    assert root is not None  # junit_tree always has its <testsuites>
    data = ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"
    return write_atomic(path, data, "--junit")


def _suite(run: RunVerdict) -> ET.Element:
    when = (run.timestamp or dt.datetime.now(dt.UTC)).replace(microsecond=0)
    suite = ET.Element("testsuite", name=_text(run.name), timestamp=when.replace(tzinfo=None).isoformat(),
                       hostname=_text(socket.gethostname()), time=_seconds(run.time_s))
    if run.properties:
        props = ET.SubElement(suite, "properties")
        for key, value in run.properties.items():
            ET.SubElement(props, "property", name=_text(key), value=_text(value))
    failures = errors = 0
    case = ET.SubElement(suite, "testcase", name="run", classname=_text(run.name), time=_seconds(run.time_s))
    if run.outcome in (Outcome.ABORTED, Outcome.ERROR):
        errors += 1
        ET.SubElement(case, "error", type=run.outcome, message=_text(run.reason or run.outcome)).text = \
            _text(run.reason)
    elif run.outcome != Outcome.PASS:   # FAIL, or anything else that is not a pass: never hidden
        failures += 1
        ET.SubElement(case, "failure", type=run.outcome, message=_text(run.reason or run.outcome)).text = \
            _text(run.reason)
    for check in run.checks:
        metric = ET.SubElement(suite, "testcase", name=_text(check.name), classname=_text(run.name), time="0")
        if check.passed:
            ET.SubElement(metric, "system-out").text = _text(check.describe())
        else:
            failures += 1
            ET.SubElement(metric, "failure", type="limit", message=_text(check.describe()))
    suite.set("tests", str(1 + len(run.checks)))
    suite.set("failures", str(failures))
    suite.set("errors", str(errors))
    suite.set("skipped", "0")
    return suite


def _seconds(s: float) -> str:
    """JUnit's time: seconds, plain digits (no exponent, no sign)."""
    return f"{s:.3f}" if math.isfinite(s) and s > 0 else "0"


def _text(value: object) -> str:
    """Text XML 1.0 can hold: characters it forbids (control codes) are dropped."""
    return _NOT_XML.sub("", str(value))


def _number(value: Any) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None
