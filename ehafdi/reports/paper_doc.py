"""The paper report as data, and its writers: one self-contained HTML page, Markdown, CSV, JSON.

A :class:`Report` is plain data: a title, a claims table (:mod:`ehafdi.reports.paper_claims`),
sections of blocks (:class:`Text`, :class:`Bullets`, :class:`Table`, :class:`Figure`) and the
metadata (scenario fingerprint, seeds, run ranges, versions, commit, timings). The writers know
nothing of the study: :func:`write_report` turns a report into

- ``index.html``: one page, no JavaScript, no network; the PNG figures are embedded as
  ``data:`` URIs, the SVGs beside it are linked;
- ``index.md``: the same content for a repository viewer (figures linked under ``figures/``);
- ``tables/<id>.csv``: every table, cell values as numbers where the cell holds one;
- ``report.json``: every number of the page (claims' evidence, tables), the metadata and the
  list of files the report wrote (so that a later run can tell its own files from a user's).

Text blocks use a tiny inline markup that both writers understand: ``**bold**``, `` `code` ``
and ``[text](#anchor)`` / ``[text](relative/path)`` links. Everything else is escaped.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehafdi.errors import ConfigError

__all__ = [
    "MANIFEST_KEY",
    "Block",
    "Bullets",
    "Cell",
    "Figure",
    "Report",
    "Section",
    "Table",
    "Text",
    "inline_html",
    "render_html",
    "render_markdown",
    "report_json",
    "save_figure",
    "write_report",
]

MANIFEST_KEY = "files"
"""Key of ``report.json`` listing every file the report wrote, relative to its folder."""


@dataclass(frozen=True)
class Text:
    """A paragraph in the inline markup (``**bold**``, `` `code` ``, ``[text](target)``)."""

    text: str


@dataclass(frozen=True)
class Bullets:
    """A bulleted list; each item in the inline markup."""

    items: tuple[str, ...]


@dataclass(frozen=True)
class Cell:
    """One table cell: the text shown, the value behind it (for CSV/JSON) and a mark.

    ``mark`` styles the cell: ``""``, ``"differ"`` (ours differs from the paper), ``"ok"``,
    ``"bad"``, ``"variant"``, ``"head"`` (a row header).
    """

    text: str
    value: float | int | str | None = None
    mark: str = ""

    def json_value(self) -> Any:
        """The value (the text when there is none); NaN → ``None``."""
        v = self.value if self.value is not None else self.text
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    def csv_value(self) -> Any:
        """The value as a CSV field (NaN → empty)."""
        v = self.json_value()
        return "" if v is None else v


def _cell(x: Cell | str | float | int) -> Cell:
    if isinstance(x, Cell):
        return x
    if isinstance(x, str):
        return Cell(x)
    return Cell(_num_text(x), x)


def _num_text(x: float | int) -> str:
    if isinstance(x, bool | int):
        return str(x)
    if not math.isfinite(x):
        return "–"
    return f"{x:.3f}" if abs(x) < 1000 else f"{x:.0f}"


@dataclass(frozen=True)
class Table:
    """A table with an id (its CSV is ``tables/<id>.csv`` and its HTML anchor ``t-<id>``)."""

    id: str
    title: str
    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    note: str = ""
    fold: bool = False  # HTML: folded under its title (a <details> element, no JavaScript)

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[a-z0-9][a-z0-9_-]*", self.id):
            raise ConfigError(f"table id {self.id!r}: expected lower-case letters, digits, - or _")
        rows = tuple(tuple(_cell(c) for c in row) for row in self.rows)
        for i, row in enumerate(rows):
            if len(row) != len(self.header):
                raise ConfigError(
                    f"table {self.id}: row {i} has {len(row)} cells, the header {len(self.header)}"
                )
        object.__setattr__(self, "rows", rows)

    @property
    def csv_path(self) -> str:
        return f"tables/{self.id}.csv"


@dataclass(frozen=True)
class Figure:
    """A figure written by :func:`save_figure`: ``figures/<id>.png`` and ``figures/<id>.svg``."""

    id: str
    caption: str
    png: str
    svg: str | None = None


Block = Text | Bullets | Table | Figure


@dataclass(frozen=True)
class Section:
    """A titled part of the page; ``id`` is its anchor, ``paper`` where it sits in the paper."""

    id: str
    title: str
    blocks: tuple[Block, ...]
    paper: str = ""


@dataclass(frozen=True)
class Report:
    """The whole report.

    Attributes
    ----------
    title
        Page title.
    lead
        Paragraphs under the title, before the claims (inline markup).
    claims
        :class:`ehafdi.reports.paper_claims.Claim` objects; their verdicts are computed when
        the report is rendered.
    rule
        The stated verdict rule, shown above the claims table.
    sections
        The evidence.
    meta
        Scenario fingerprint, seeds, run ranges, package versions, git commit, timings: goes to
        ``report.json`` as is and to the page's last section.
    """

    title: str
    lead: tuple[str, ...]
    claims: tuple[Any, ...]
    rule: str
    sections: tuple[Section, ...]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def tables(self) -> list[Table]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Table)]

    def figures(self) -> list[Figure]:
        return [b for s in self.sections for b in s.blocks if isinstance(b, Figure)]

    def claims_table(self) -> Table:
        """The claims table as a :class:`Table` (id ``claims``), verdicts evaluated now."""
        rows = []
        for c in self.claims:
            a = c.assess()
            rows.append(
                (
                    Cell(c.id, c.id, "head"),
                    Cell(f"{c.text} ({c.where})", c.text),
                    Cell(a.detail, a.detail),
                    Cell(a.verdict.value, a.verdict.value, a.verdict.mark),
                    Cell(f"[evidence](#{c.anchor})", f"#{c.anchor}"),
                )
            )
        return Table(
            "claims",
            "Claims of the paper and our verdicts",
            ("#", "the paper says", "our numbers", "verdict", "see"),
            tuple(rows),
        )


# --- inline markup ---------------------------------------------------------------------------

_INLINE = re.compile(r"\*\*(.+?)\*\*|`([^`]+)`|\[([^\]]+)\]\(([^)\s]+)\)")


def inline_html(text: str) -> str:
    """The inline markup as HTML; everything else escaped."""
    out, pos = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[pos : m.start()]))
        if m.group(1) is not None:
            out.append(f"<strong>{inline_html(m.group(1))}</strong>")
        elif m.group(2) is not None:
            out.append(f"<code>{html.escape(m.group(2))}</code>")
        else:
            href = html.escape(m.group(4), quote=True)
            out.append(f'<a href="{href}">{inline_html(m.group(3))}</a>')
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


# --- figures ---------------------------------------------------------------------------------


def save_figure(fig: Any, out_dir: str | Path, fig_id: str, caption: str) -> Figure:
    """Save a matplotlib figure as ``figures/<fig_id>.png`` (at the figure's dpi) and ``.svg``
    under ``out_dir``. Make the figure with :class:`matplotlib.figure.Figure` (not pyplot), so
    that nothing keeps it alive afterwards."""
    base = Path(out_dir) / "figures"
    base.mkdir(parents=True, exist_ok=True)
    png, svg = base / f"{fig_id}.png", base / f"{fig_id}.svg"
    try:
        # no dates in the metadata: the same numbers give the same files
        fig.savefig(png, dpi=fig.dpi, metadata={"Software": None})
        fig.savefig(svg, metadata={"Date": None, "Creator": None})
    except OSError as exc:
        raise ConfigError(f"out: cannot write {png.parent}: {exc.strerror or exc}") from None
    return Figure(fig_id, caption, f"figures/{fig_id}.png", f"figures/{fig_id}.svg")


# --- HTML ------------------------------------------------------------------------------------

_CSS = """
body{font-family:-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif;
 font-size:15px;line-height:1.45;color:#1b1f24;margin:0;background:#fff}
main{max-width:74rem;margin:0 auto;padding:1.2rem 1.6rem 3rem}
h1{font-size:1.7rem;margin:.4rem 0 .6rem}h2{font-size:1.3rem;margin:2rem 0 .5rem;
 border-bottom:1px solid #d0d7de;padding-bottom:.2rem}h3{font-size:1.05rem;margin:1.2rem 0 .4rem}
p,li{max-width:60rem}code{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.88em;
 background:#f3f4f6;padding:0 .2em;border-radius:3px}
.wrap{overflow-x:auto;margin:.4rem 0 .8rem}
table{border-collapse:collapse;font-size:.86rem}
caption{text-align:left;font-weight:600;padding:.2rem 0;caption-side:top}
th,td{border:1px solid #d0d7de;padding:.22rem .45rem;vertical-align:top;text-align:left}
th{background:#f6f8fa;font-weight:600}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
td.head{font-weight:600;background:#fafbfc;white-space:nowrap}
td.differ{background:#fff1c2}td.ok{background:#dcf5e0}td.bad{background:#fde2e1}
td.variant{background:#fff1c2}td.none{background:#eceff1;color:#555}
.note{color:#444;font-size:.86rem;max-width:60rem}
figure{display:inline-table;vertical-align:top;margin:.6rem 1.2rem 1.2rem 0}
figure img{max-width:100%;height:auto;border:1px solid #eee;display:block}
figcaption{display:table-caption;caption-side:bottom;font-size:.86rem;color:#333;padding-top:.3rem}
details{margin:.4rem 0 .8rem}summary{cursor:pointer;font-weight:600}
nav.toc{font-size:.9rem;columns:2;max-width:60rem}nav.toc a{text-decoration:none}
.rule{border-left:4px solid #0969da;background:#f0f6ff;padding:.4rem .8rem;max-width:60rem}
table.claims td:nth-child(2){min-width:20rem}table.claims td:nth-child(3){min-width:18rem}
"""

_NUMERIC = re.compile(r"^[−+\-]?\d[\d.,]*(e[−+\-]?\d+)?( ?[%×])?$")


def _html_table(t: Table, css_class: str = "") -> str:
    cls = f' class="{css_class}"' if css_class else ""
    out = []
    if t.fold:
        out.append(f"<details><summary>{inline_html(t.title)} ({len(t.rows)} rows)</summary>")
    out.append(f'<div class="wrap"><table id="t-{t.id}"{cls}>')
    out.append(f"<caption>{inline_html(t.title)}</caption>" if t.title else "")
    out.append("<thead><tr>" + "".join(f"<th>{inline_html(h)}</th>" for h in t.header))
    out.append("</tr></thead><tbody>")
    for row in t.rows:
        cells = []
        for c in row:
            classes = [c.mark] if c.mark else []
            if _NUMERIC.match(c.text.strip()):
                classes.append("num")
            attr = f' class="{" ".join(classes)}"' if classes else ""
            cells.append(f"<td{attr}>{inline_html(c.text)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    if t.note:
        out.append(f'<p class="note">{inline_html(t.note)}</p>')
    out.append(f'<p class="note">CSV: <a href="{t.csv_path}">{t.csv_path}</a></p>')
    if t.fold:
        out.append("</details>")
    return "\n".join(x for x in out if x)


def _embed_png(out_dir: Path, rel: str) -> str:
    data = (out_dir / rel).read_bytes()
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _html_block(b: Block, out_dir: Path) -> str:
    if isinstance(b, Text):
        return f"<p>{inline_html(b.text)}</p>"
    if isinstance(b, Bullets):
        return "<ul>" + "".join(f"<li>{inline_html(i)}</li>" for i in b.items) + "</ul>"
    if isinstance(b, Table):
        return _html_table(b)
    if isinstance(b, Figure):
        alt = html.escape(re.sub(r"[*`]", "", b.caption), quote=True)
        links = f' (<a href="{b.svg}">SVG</a>)' if b.svg else ""
        return (
            f'<figure id="f-{b.id}"><img src="{_embed_png(out_dir, b.png)}" alt="{alt}">'
            f"<figcaption>{inline_html(b.caption)}{links}</figcaption></figure>"
        )
    raise TypeError(f"not a report block: {b!r}")


def render_html(report: Report, out_dir: str | Path) -> str:
    """The page as one HTML document (the figures' PNGs read from ``out_dir`` and embedded)."""
    out_dir = Path(out_dir)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(report.title)}</title><style>{_CSS}</style></head><body><main>",
        f"<h1>{inline_html(report.title)}</h1>",
    ]
    parts += [f"<p>{inline_html(p)}</p>" for p in report.lead]
    toc = "".join(f'<li><a href="#{s.id}">{inline_html(s.title)}</a></li>' for s in report.sections)
    parts.append(f'<nav class="toc"><ul><li><a href="#claims">Claims</a></li>{toc}</ul></nav>')
    parts.append('<h2 id="claims">Claims</h2>')
    parts.append(f'<div class="rule">{inline_html(report.rule)}</div>')
    parts.append(_html_table(report.claims_table(), "claims"))
    for s in report.sections:
        where = f' <span class="note">(paper: {inline_html(s.paper)})</span>' if s.paper else ""
        parts.append(f'<h2 id="{s.id}">{inline_html(s.title)}{where}</h2>')
        parts += [_html_block(b, out_dir) for b in s.blocks]
    parts.append("</main></body></html>")
    return "\n".join(parts) + "\n"


# --- Markdown --------------------------------------------------------------------------------


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _md_table(t: Table) -> str:
    lines = [f"**{t.title}**", ""] if t.title else []
    lines.append("| " + " | ".join(_md_cell(h) for h in t.header) + " |")
    lines.append("|" + "---|" * len(t.header))
    for row in t.rows:
        cells = [f"**{c.text}**" if c.mark == "differ" and c.text else c.text for c in row]
        lines.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
    if t.note:
        lines += ["", t.note]
    lines += ["", f"CSV: [{t.csv_path}]({t.csv_path})"]
    return "\n".join(lines)


def _md_block(b: Block) -> str:
    if isinstance(b, Text):
        return b.text
    if isinstance(b, Bullets):
        return "\n".join(f"- {i}" for i in b.items)
    if isinstance(b, Table):
        return _md_table(b)
    if isinstance(b, Figure):
        svg = f" ([SVG]({b.svg}))" if b.svg else ""
        alt = re.sub(r"[*`\[\]]", "", b.caption)
        return f'<a id="f-{b.id}"></a>\n\n![{alt}]({b.png})\n\n{b.caption}{svg}'
    raise TypeError(f"not a report block: {b!r}")


def render_markdown(report: Report) -> str:
    """The page as Markdown (GitHub-flavoured tables; anchors as ``<a id>``)."""
    parts = [f"# {report.title}", *report.lead]
    parts.append('<a id="claims"></a>\n\n## Claims')
    parts.append(report.rule)
    parts.append(_md_table(report.claims_table()))
    for s in report.sections:
        where = f" (paper: {s.paper})" if s.paper else ""
        parts.append(f'<a id="{s.id}"></a>\n\n## {s.title}{where}')
        parts += [_md_block(b) for b in s.blocks]
    return "\n\n".join(parts) + "\n"


# --- CSV and JSON ----------------------------------------------------------------------------


def _csv_text(t: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(t.header)
    for row in t.rows:
        w.writerow([c.csv_value() for c in row])
    return buf.getvalue()


def _jsonable(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # numpy scalars
        return _jsonable(x.item())
    return x


def report_json(report: Report, files: Sequence[str] = ()) -> dict[str, Any]:
    """Every number of the page: the claims with their evidence and verdicts, every table's
    cells, the figures, the metadata and ``files`` (what the report wrote)."""
    claims = [c.to_json() for c in report.claims]
    sections = []
    for s in report.sections:
        sections.append(
            {
                "id": s.id,
                "title": s.title,
                "paper": s.paper,
                "tables": [
                    {
                        "id": t.id,
                        "title": t.title,
                        "header": list(t.header),
                        "rows": [[c.json_value() for c in row] for row in t.rows],
                        "csv": t.csv_path,
                    }
                    for t in s.blocks
                    if isinstance(t, Table)
                ],
                "figures": [
                    {"id": f.id, "caption": f.caption, "png": f.png, "svg": f.svg}
                    for f in s.blocks
                    if isinstance(f, Figure)
                ],
            }
        )
    doc = {
        "title": report.title,
        "rule": report.rule,
        "claims": claims,
        "sections": sections,
        "meta": dict(report.meta),
        MANIFEST_KEY: sorted(files),
    }
    return _jsonable(doc)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        raise ConfigError(f"out: cannot write {path}: {exc.strerror or exc}") from None


def write_report(report: Report, out_dir: str | Path, extra_files: Iterable[str] = ()) -> list[str]:
    """Write ``index.html``, ``index.md``, ``tables/*.csv`` and ``report.json`` under ``out_dir``.

    The figures must already be there (:func:`save_figure`). Returns every file the report
    consists of, relative to ``out_dir`` (also stored in ``report.json`` under
    :data:`MANIFEST_KEY`); ``extra_files`` are other files the caller wrote for it.
    """
    out = Path(out_dir)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    files = set(extra_files)
    for f in report.figures():
        for rel in (f.png, f.svg):
            if rel is None:
                continue
            if not (out / rel).is_file():
                raise ConfigError(f"report figure {f.id}: {out / rel} was not written")
            files.add(rel)
    for t in [report.claims_table(), *report.tables()]:
        _write(out / t.csv_path, _csv_text(t))
        files.add(t.csv_path)
    _write(out / "index.md", render_markdown(report))
    _write(out / "index.html", render_html(report, out))
    files |= {"index.md", "index.html", "report.json"}
    doc = report_json(report, sorted(files))
    _write(out / "report.json", json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    return sorted(files)
