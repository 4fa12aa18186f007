"""One self-contained HTML page: tables, figures (inlined), the suite file, the environment.

The page checks itself when it loads: a script counts the images that
failed to decode and the script errors, and writes them into
``#omnibench-selfcheck`` (``data-images``, ``data-broken``, ``data-errors``),
which a headless browser can read back (``tests/test_report.py``).
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from .tables import fmt

SELFCHECK = """<div id="omnibench-selfcheck" data-status="pending"></div>
<script>
window.__errors = [];
window.addEventListener("error", function (e) { window.__errors.push(String(e.message || e)); });
window.addEventListener("load", function () {
  var imgs = document.images, broken = 0;
  for (var i = 0; i < imgs.length; i++) {
    if (!imgs[i].complete || imgs[i].naturalWidth === 0) broken++;
  }
  var box = document.getElementById("omnibench-selfcheck");
  box.setAttribute("data-images", imgs.length);
  box.setAttribute("data-broken", broken);
  box.setAttribute("data-errors", window.__errors.length);
  box.setAttribute("data-status", "done");
  box.textContent = "self-check: " + imgs.length + " images, " + broken + " broken, " +
                    window.__errors.length + " script errors";
});
</script>"""

CSS = """body{font-family:system-ui,sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:12px;margin:0.5em 0 1.5em}th,td{border:1px solid #ccc;padding:2px 6px}
th{background:#f0f0f0}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.failed td,tr.timeout td,tr.skipped td{color:#a33}figure{margin:1em 0}figcaption{font-size:12px;color:#555}
img{max-width:100%}pre{background:#f7f7f7;padding:1em;overflow:auto;font-size:12px}
#omnibench-selfcheck{font-size:11px;color:#888}
dl.definitions{font-size:12px;display:grid;grid-template-columns:max-content auto;gap:2px 1em;margin:0 0 1.5em}
dl.definitions dt{font-weight:600}dl.definitions dd{margin:0}"""


def note_section(note: str) -> tuple[list[str], str, list]:
    """A report section that is only a note: its Markdown lines, HTML and (no) figures."""
    return [note, ""], f"<p>{html.escape(note)}</p>", []


def table_html(t, status_col: str | None = None) -> str:
    cols = list(t.columns)
    out = ["<table><thead><tr>" + "".join(f"<th>{html.escape(str(c))}</th>" for c in cols) + "</tr></thead><tbody>"]
    for _, r in t.iterrows():
        cls = f' class="{html.escape(str(r[status_col]))}"' if status_col and status_col in t.columns else ""
        cells = []
        for c in cols:
            v = r[c]
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            cells.append(f'<td{" class=num" if num else ""}>{html.escape(fmt(v))}</td>')
        out.append(f"<tr{cls}>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def definitions_html(definitions: dict) -> str:
    """A ``<dl>`` of ``column -> definition`` (backquoted names as code)."""
    def code(text: str) -> str:
        parts = html.escape(text).split("`")
        return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))

    items = "".join(f"<dt>{html.escape(c)}</dt><dd>{code(t)}</dd>" for c, t in definitions.items())
    return f'<dl class="definitions">{items}</dl>'


def image_html(png: Path, caption: str) -> str:
    data = base64.b64encode(Path(png).read_bytes()).decode()
    return (f'<figure><img alt="{html.escape(png.stem)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def page(title: str, sections: list[tuple[str, str]]) -> str:
    body = "\n".join(f"<h2>{html.escape(h)}</h2>\n{content}" if h else content for h, content in sections)
    return (f"<!DOCTYPE html><html><head><meta charset=utf-8><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>\n{body}\n{SELFCHECK}</body></html>\n")


def pre(text: str) -> str:
    return f"<pre>{html.escape(text)}</pre>"
