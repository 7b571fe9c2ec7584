"""The HTML page of a run: its summary, its figures, and the acceptance report if any."""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = ["run_page"]

_STYLE = """
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; } td, th { border: 1px solid #ccc; padding: 2px 8px; text-align: left; }
img { max-width: 100%; } code, pre { background: #f4f4f4; }
.fail { color: #b00; font-weight: bold; } .pass { color: #070; font-weight: bold; }
"""


def _value(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict | list):
        return f"<code>{html.escape(json.dumps(v, default=str))}</code>"
    return html.escape(str(v))


def run_page(
    title: str,
    summary: Mapping[str, object],
    figures: Sequence[Path],
    acceptance_markdown: str | None = None,
) -> str:
    """The page's HTML text; figure paths are written relative to the page's directory."""
    reason = str(summary.get("stop_reason", "unknown"))
    ok = reason in ("completed", "requested")
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>stopped: <span class='{'pass' if ok else 'fail'}'>{html.escape(reason)}</span>"
        + (f": {html.escape(str(summary['stop_detail']))}" if summary.get("stop_detail") else "")
        + "</p>",
    ]
    if acceptance_markdown is not None:
        import markdown

        parts += ["<h2>Acceptance</h2>", markdown.markdown(acceptance_markdown, extensions=["tables"])]
    parts.append("<h2>Figures</h2>")
    parts += [f"<p><img src='{html.escape(p.name)}' alt='{html.escape(p.stem)}'></p>" for p in figures]
    parts.append("<h2>Summary</h2><table>")
    parts += [f"<tr><th>{html.escape(str(k))}</th><td>{_value(v)}</td></tr>" for k, v in summary.items()]
    parts.append("</table></body></html>\n")
    return "\n".join(parts)
