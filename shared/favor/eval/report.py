"""``favor eval … --report DIR``: an HTML page with plots of an evaluation and contact sheets of its failures.

The page (``DIR/index.html``) is self-contained apart from its images beside it (``DIR/plots/*.png``,
``DIR/cases/*_sheet.png``): no scripts, no network.  Plots are drawn with matplotlib's Agg backend:

- ``eval motion``: one histogram per check of the measured values over the cases, with the bound of
  :class:`favor.motion.bounds.MotionBounds` as a line, the pass counts, a table of every case and, for
  each failing case that produced a motion, the contact sheet of :func:`favor.motion.render_motion.render_motion`
  (its grasp and release frames and the phases between);
- ``eval grounding``: accuracy per tag, the latency percentiles and the failing cases.

A contact sheet that cannot be rendered here (no EGL / OSMesa) is left out with the reason on the page.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from favor.errors import FavorError
from favor.schemas.motion import Motion
from favor.schemas.scene import Scene

_UNITS = {
    "hand_object": "mm", "static_penetration": "mm", "foot_skating": "cm/s", "feet_on_floor": "mm",
    "object_penetration": "mm", "vertex_speed": "m/s", "free_arm_height": "m", "free_arm_behind": "m",
    "free_arm_swing": "m", "relation": "problems",
}  # fmt: skip
_STYLE = (
    "body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse}"
    "td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}.fail{background:#fde2e2}"
    "img{max-width:100%}.plots img{width:380px;margin:4px}"
)


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise FavorError(
            "report-unavailable", "evaluation reports need matplotlib (the 'report' extra: make setup installs it)", 503
        ) from e
    return plt


def _histogram(path: Path, values: list[float], limit: float | None, title: str, unit: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.2, 2.8), dpi=100)
    finite = [v for v in values if v is not None and math.isfinite(v)]
    ax.hist(finite, bins=min(30, max(5, len(finite) // 3 or 1)), color="#4c78a8")
    if limit is not None:
        ax.axvline(limit, color="#d62728", linestyle="--", label=f"bound {limit:g} {unit}")
        ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(unit, fontsize=9)
    ax.set_ylabel("cases", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _bars(path: Path, labels: list[str], values: list[float], title: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(4.2, 0.45 * len(labels)), 2.8), dpi=100)
    ax.bar(range(len(labels)), values, color="#4c78a8")
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _page(title: str, body: list[str]) -> str:
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    return html.escape("" if v is None else str(v))


def write_motion_report(
    report: Mapping[str, Any], out_dir: Path, motions: Mapping[str, tuple[Scene, Motion]] | None = None
) -> Path:
    """The ``eval motion`` page for ``report`` (:func:`favor.motion.evaluate.run_motion_eval`'s); its path.

    Args:
        motions: the motion of each case by case id with its scene, for the failing cases' contact sheets.
    """
    out_dir = Path(out_dir)
    (out_dir / "plots").mkdir(parents=True, exist_ok=True)
    results = list(report.get("results", []))
    measured = [r for r in results if r.get("checks")]
    limits = report.get("thresholds", {})
    body = [
        f"<p>{report.get('passed', 0)} of {report.get('total', 0)} cases pass every check "
        f"({report.get('errors', 0)} errors, {report.get('skipped', 0)} skipped); cases from "
        f"<code>{html.escape(str(report.get('cases', '')))}</code>.</p>",
        "<h2>Distributions</h2><div class='plots'>",
    ]
    for check, unit in _UNITS.items():
        values = [r["checks"][check]["value"] for r in measured if check in r["checks"]]
        limit = next((r["checks"][check]["limit"] for r in measured if check in r["checks"]), None)
        counts = report.get("checks", {}).get(check, {})
        title = f"{check}: {counts.get('passed', 0)}/{counts.get('total', 0)} pass"
        _histogram(out_dir / "plots" / f"{check}.png", values, limit, title, unit)
        body.append(f"<img src='plots/{check}.png' alt='{check}'>")
    body.append("</div>")
    body.append(f"<p>Bounds: <code>{html.escape(json.dumps(limits))}</code></p>")
    body.append("<h2>Failures</h2>")
    failures = [r for r in results if not r.get("passed")]
    if not failures:
        body.append("<p>None.</p>")
    for r in failures:
        cid = str(r.get("id"))
        reasons = "; ".join(str(c["reason"]) for c in r.get("checks", {}).values() if not c["passed"])
        body.append(f"<h3>{html.escape(cid)}: {html.escape(r.get('instruction', ''))}</h3>")
        body.append(f"<p>{html.escape(r.get('error') or reasons)}</p>")
        if motions and cid in motions:
            body.append(_sheet(out_dir, cid, *motions[cid]))
    body.append("<h2>Cases</h2><table><tr><th>id</th><th>instruction</th><th>s</th>")
    body.append("".join(f"<th>{c}</th>" for c in _UNITS) + "</tr>")
    for r in results:
        cls = "" if r.get("passed") else " class='fail'"
        cells = "".join(
            f"<td>{_cell(r['checks'][c]['value']) if c in r.get('checks', {}) else ''}</td>" for c in _UNITS
        )
        body.append(
            f"<tr{cls}><td>{_cell(r.get('id'))}</td><td>{_cell(r.get('instruction'))}</td>"
            f"<td>{_cell(r.get('seconds'))}</td>{cells}</tr>"
        )
    body.append("</table>")
    page = out_dir / "index.html"
    page.write_text(_page("favor eval motion", body), encoding="utf-8")
    return page


def _sheet(out_dir: Path, cid: str, scene: Scene, motion: Motion) -> str:
    """The failing case's contact sheet as an ``<img>`` (or why there is none)."""
    from favor.motion.render_motion import render_motion

    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in cid)
    gif = out_dir / "cases" / f"{safe}.gif"
    try:
        paths = render_motion(motion, scene, gif, size=240, every=max(1, motion.num_frames // 8))
    except FavorError as e:
        return f"<p><em>no contact sheet: {html.escape(e.detail)}</em></p>"
    gif.unlink(missing_ok=True)  # the page shows the sheet; the clip is left out to keep the report small
    return f"<img src='cases/{paths[1].name}' alt='contact sheet of {html.escape(cid)}'>"


def write_grounding_report(report: Mapping[str, Any], out_dir: Path) -> Path:
    """The ``eval grounding`` page for ``report`` (:func:`favor.grounding.evaluate.run_cases`'s); its path."""
    out_dir = Path(out_dir)
    (out_dir / "plots").mkdir(parents=True, exist_ok=True)
    tags = dict(sorted(report.get("by_tag", {}).items()))
    _bars(out_dir / "plots" / "by_tag.png", list(tags), [t["accuracy"] for t in tags.values()], "accuracy per tag")
    kinds = dict(sorted(report.get("by_kind", {}).items()))
    if kinds:
        _bars(
            out_dir / "plots" / "by_kind.png", list(kinds), [k["accuracy"] for k in kinds.values()], "accuracy per kind"
        )
    latency = report.get("latency_ms", {})
    body = [
        f"<p>{report.get('passed', 0)} of {report.get('total', 0)} cases grounded as expected "
        f"(accuracy {report.get('accuracy', 0):.3f}); latency per case p50 {_cell(latency.get('p50'))} ms, "
        f"p95 {_cell(latency.get('p95'))} ms, max {_cell(latency.get('max'))} ms.</p>",
        "<div class='plots'><img src='plots/by_tag.png' alt='accuracy per tag'>"
        + ("<img src='plots/by_kind.png' alt='accuracy per kind'>" if kinds else "")
        + "</div>",
        "<h2>Failures</h2>",
    ]
    failures = report.get("failures", [])
    body.append("<p>None.</p>" if not failures else "<table><tr><th>case</th><th>what went wrong</th></tr>")
    for f in failures:
        body.append(f"<tr class='fail'><td>{_cell(f.get('id'))}</td><td>{_cell(json.dumps(f))}</td></tr>")
    if failures:
        body.append("</table>")
    page = out_dir / "index.html"
    page.write_text(_page("favor eval grounding", body), encoding="utf-8")
    return page
