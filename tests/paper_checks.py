"""Structure checks of a written paper report, shared by the renderer's and the study's tests.

:func:`check_report_dir` opens every file a report folder holds and checks it independently of
the writer: PNGs by their signature and header (and by Pillow when installed), SVGs as XML,
CSVs with :mod:`csv`, ``index.html`` with :mod:`html.parser` (every ``src``/``href`` resolves: a
``#anchor`` to an element id, a relative path to a file, a ``data:`` URI to a PNG), and that
``report.json`` carries every number the claims table shows.
"""

from __future__ import annotations

import base64
import csv
import json
import re
import struct
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def check_png(data: bytes) -> tuple[int, int]:
    """Width and height of a PNG; AssertionError unless it is one."""
    assert data[:8] == PNG_MAGIC, "not a PNG signature"
    assert data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    assert w > 0 and h > 0
    assert data[-8:-4] == b"IEND", "PNG does not end with IEND"
    try:
        import io

        from PIL import Image

        with Image.open(io.BytesIO(data)) as im:
            im.verify()
    except ImportError:
        pass
    return w, h


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.ids: set[str] = set()
        self.refs: list[tuple[str, str]] = []
        self.stack: list[str] = []
        self.scripts = 0
        self.claims_rows: list[list[str]] = []
        self._in_claims = False
        self._cell: list[str] | None = None
        self._row: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            assert a["id"] not in self.ids, f"duplicate id {a['id']}"
            self.ids.add(a["id"])
        if tag == "script":
            self.scripts += 1
        if tag == "img":
            self.refs.append(("src", a.get("src", "")))
        if tag in ("a", "link") and "href" in a:
            self.refs.append(("href", a["href"]))
        if tag == "table" and a.get("id") == "t-claims":
            self._in_claims = True
        if self._in_claims and tag == "tr":
            self._row = []
        if self._in_claims and tag == "td":
            self._cell = []
        if tag not in ("img", "meta", "br", "link", "input", "hr"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, f"</{tag}> closes <{self.stack[-1:]}>"
        self.stack.pop()
        if self._in_claims and tag == "td" and self._cell is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        if self._in_claims and tag == "tr" and self._row:
            self.claims_rows.append(self._row)
            self._row = None
        if tag == "table":
            self._in_claims = False

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


_NUM = re.compile(r"[−\-]?\d+(?:\.\d+)?")


def _numbers(text: str) -> list[str]:
    return [m.group(0).replace("−", "-") for m in _NUM.finditer(text)]


def _same(a: str, b: str) -> bool:
    """Equal as printed, with −0.000 and 0.000 the same."""
    zero = re.compile(r"^-(?=[0.]+$)")
    return zero.sub("", a) == zero.sub("", b)


def check_claims_numbers(rows: list[list[str]], doc: dict) -> int:
    """Every number in a claim's 'our numbers' cell is one of the claim's evidence numbers
    (value, interval, paper value, at the decimals shown), a derived number the rule reports, or
    a number in a quantity's label or the claim's text (thresholds, magnitudes, table numbers).
    Returns how many were checked."""
    claims = {c["id"]: c for c in doc["claims"]}
    checked = 0
    for row in rows:
        claim = claims[row[0]]
        quantities = list(claim["evidence"].values())
        for v in claim["variants"]:
            quantities += list(v["evidence"].values())
        # numbers naming things (thresholds, magnitudes, "Table 6") come from labels and the claim
        names = [qq["label"] for qq in quantities] + [claim["text"], claim["where"]]
        label_nums = {n for text in names for n in _numbers(text)}
        values = [
            x for qq in quantities for x in (qq["value"], qq["lo"], qq["hi"], qq["paper"])
        ] + list(claim["derived"].values())
        values = [x for x in values if x is not None]
        for tok in _numbers(row[2]):
            checked += 1
            if tok in label_nums:
                continue
            dec = len(tok.split(".")[1]) if "." in tok else 0
            ok = any(_same(f"{x:.{dec}f}", tok) for x in values)
            assert ok, f"claim {row[0]}: {tok} shown but not in report.json ({row[2]!r})"
        assert row[3] == claim["verdict"]
    return checked


def check_report_dir(out: Path) -> dict:
    """Check a report folder; returns its parsed ``report.json``."""
    out = Path(out)
    doc = json.loads((out / "report.json").read_text())
    files = doc["files"]
    for rel in files:
        assert (out / rel).is_file(), f"report.json lists {rel}, which is missing"
    for name in ("index.html", "index.md", "report.json"):
        assert name in files
    pngs = [f for f in files if f.startswith("figures/") and f.endswith(".png")]
    svgs = [f for f in files if f.startswith("figures/") and f.endswith(".svg")]
    assert pngs and len(svgs) == len(pngs)
    for f in pngs:
        check_png((out / f).read_bytes())
    for f in svgs:
        root = ET.parse(out / f).getroot()
        assert root.tag.endswith("svg")
    for f in (f for f in files if f.endswith(".csv")):
        with open(out / f, newline="") as fh:
            rows = list(csv.reader(fh))
        assert len(rows) >= 2, f"{f}: no data row"
        assert all(len(r) == len(rows[0]) for r in rows), f"{f}: ragged rows"

    page = _Page()
    page.feed((out / "index.html").read_text())
    page.close()
    assert not page.stack, f"unclosed tags {page.stack}"
    assert page.scripts == 0
    for kind, ref in page.refs:
        assert ref, f"empty {kind}"
        if ref.startswith("#"):
            assert ref[1:] in page.ids, f"dangling link {ref}"
        elif ref.startswith("data:"):
            assert ref.startswith("data:image/png;base64,")
            check_png(base64.b64decode(ref.split(",", 1)[1]))
        else:
            assert "://" not in ref and not ref.startswith("/"), f"non-local {kind} {ref}"
            assert (out / ref).is_file(), f"dangling {kind} {ref}"
            assert ref in files
    imgs = [r for k, r in page.refs if k == "src"]
    assert len(imgs) == len(pngs), "every figure embedded once"
    assert len(page.claims_rows) == len(doc["claims"])
    check_claims_numbers(page.claims_rows, doc)

    md = (out / "index.md").read_text()
    for target in re.findall(r"\]\(([^)#][^)]*)\)", md):
        assert (out / target).is_file(), f"index.md: dangling link {target}"
    for target in re.findall(r"\]\(#([^)]+)\)", md):
        assert f'<a id="{target}">' in md, f"index.md: dangling anchor {target}"
    return doc
