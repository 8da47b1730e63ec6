"""Render a `harness.report.Report` as Markdown or as one self-contained HTML page (no external files but videos)."""

from __future__ import annotations

import base64
import html

from harness.report.blocks import Details, Grid, Heading, Image, Para, Report, Table, Video

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1180px;
       color: #1b1b1b; padding: 0 1em; line-height: 1.4; }
h1 { font-size: 1.6em; border-bottom: 2px solid #1f77b4; padding-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ddd; }
h3 { font-size: 1.05em; margin-top: 1.3em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .86em; }
th, td { border: 1px solid #d0d0d0; padding: .25em .55em; text-align: left; vertical-align: top; }
th { background: #f2f5f9; }
tr:nth-child(even) td { background: #fafafa; }
caption { caption-side: bottom; text-align: left; color: #555; font-size: .9em; padding-top: .3em; }
img.plot { display: block; max-width: 100%; margin: .4em 0 1.2em; }
p.warning { background: #fff4e5; border-left: 4px solid #ff7f0e; padding: .4em .7em; }
p.verdict-pass { background: #e8f5e9; border-left: 4px solid #2ca02c; padding: .4em .7em; font-weight: 600; }
p.verdict-fail { background: #fdecea; border-left: 4px solid #d62728; padding: .4em .7em; font-weight: 600; }
p.verdict-inconclusive { background: #fff8e1; border-left: 4px solid #ff9800; padding: .4em .7em; font-weight: 600; }
figure.video { display: inline-block; margin: .3em 1em 1em 0; }
figure.video figcaption { font-size: .85em; color: #444; max-width: 300px; }
div.grid { display: flex; flex-wrap: wrap; gap: .5em 1.5em; align-items: flex-start; }
div.grid img.plot { max-width: 560px; }
details { margin: .3em 0 1.2em; }
details summary { cursor: pointer; color: #1f77b4; }
nav { font-size: .9em; margin-bottom: 1.2em; }
nav a { margin-right: 1em; color: #1f77b4; text-decoration: none; }
"""


def render_markdown(report: Report, plot_dir: str) -> str:
    return "\n".join([f"# {report.title}", ""] + _md_blocks(report.blocks, plot_dir)).rstrip() + "\n"


def _md_blocks(blocks: list, plot_dir: str) -> list[str]:
    out: list[str] = []
    for block in blocks:
        if isinstance(block, Details):
            out += ["<details>", f"<summary>{html.escape(block.summary)}</summary>", ""]
            out += _md_blocks(block.blocks, plot_dir)
            out += ["</details>", ""]
        elif isinstance(block, Grid):
            out += _md_blocks(block.images, plot_dir)
        elif isinstance(block, Heading):
            out += ["#" * block.level + " " + block.text, ""]
        elif isinstance(block, Para):
            prefix = {"warning": "> **Warning:** ", "verdict-pass": "**", "verdict-fail": "**",
                      "verdict-inconclusive": "**"}.get(block.kind, "")
            suffix = "**" if block.kind.startswith("verdict") else ""
            out += [prefix + block.text + suffix, ""]
        elif isinstance(block, Table):
            out += _md_table(block)
        elif isinstance(block, Image):
            out += [f"![{block.alt}]({plot_dir}/{block.name}.png)", ""]
        elif isinstance(block, Video):
            out += [f"- [{block.caption}]({block.path})"]
    return out


def _md_table(table: Table) -> list[str]:
    def cell(text: str) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ")

    lines = []
    if table.caption and table.headers == ["", ""]:
        lines += [f"*{table.caption}*", ""]
    lines.append("| " + " | ".join(cell(h) for h in table.headers) + " |")
    lines.append("|" + "|".join(" --- " for _ in table.headers) + "|")
    for row in table.rows:
        lines.append("| " + " | ".join(cell(c) for c in row) + " |")
    lines.append("")
    if table.caption and table.headers != ["", ""]:
        lines += [f"*{table.caption}*", ""]
    return lines


def render_html(report: Report) -> str:
    e = html.escape
    ids: dict[int, str] = {}
    used: set[str] = set()
    for block in report.blocks:
        if isinstance(block, Heading):
            base = "".join(ch if ch.isalnum() else "-" for ch in block.text.lower()).strip("-") or "section"
            anchor, n = base, 1
            while anchor in used:
                n += 1
                anchor = f"{base}-{n}"
            used.add(anchor)
            ids[id(block)] = anchor
    nav = " ".join(f'<a href="#{ids[id(b)]}">{e(b.text)}</a>' for b in report.blocks
                   if isinstance(b, Heading) and b.level == 2)
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{e(report.title)}</title>", f"<style>{CSS}</style></head><body>", f"<h1>{e(report.title)}</h1>",
             f"<nav>{nav}</nav>"]
    parts += _html_blocks(report.blocks, ids)
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _html_blocks(blocks: list, ids: dict[int, str]) -> list[str]:
    e = html.escape
    parts: list[str] = []
    in_videos = False
    for block in blocks:
        if isinstance(block, Video):
            if not in_videos:
                parts.append('<div class="videos">')
                in_videos = True
            parts.append(f'<figure class="video"><video controls muted preload="metadata" width="256" height="256" '
                         f'src="{e(block.path)}"></video><figcaption><a href="{e(block.path)}">{e(block.caption)}'
                         "</a></figcaption></figure>")
            continue
        if in_videos:
            parts.append("</div>")
            in_videos = False
        if isinstance(block, Heading):
            anchor = ids.get(id(block))
            attr = f' id="{anchor}"' if anchor else ""
            parts.append(f"<h{block.level}{attr}>{e(block.text)}</h{block.level}>")
        elif isinstance(block, Details):
            parts.append(f"<details><summary>{e(block.summary)}</summary>")
            parts += _html_blocks(block.blocks, ids)
            parts.append("</details>")
        elif isinstance(block, Grid):
            parts.append('<div class="grid">')
            parts += [_html_image(img) for img in block.images]
            parts.append("</div>")
        elif isinstance(block, Para):
            cls = f' class="{block.kind}"' if block.kind else ""
            parts.append(f"<p{cls}>{e(block.text)}</p>")
        elif isinstance(block, Table):
            parts.append(_html_table(block))
        elif isinstance(block, Image):
            parts.append(_html_image(block))
    if in_videos:
        parts.append("</div>")
    return parts


def _html_image(img: Image) -> str:
    e = html.escape
    data = base64.b64encode(img.png).decode("ascii")
    return f'<img class="plot" data-plot="{e(img.name)}" alt="{e(img.alt)}" src="data:image/png;base64,{data}">'


def _html_table(table: Table) -> str:
    e = html.escape
    rows = []
    if any(h for h in table.headers):
        rows.append("<tr>" + "".join(f"<th>{e(h)}</th>" for h in table.headers) + "</tr>")
    for row in table.rows:
        rows.append("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>")
    caption = f"<caption>{e(table.caption)}</caption>" if table.caption else ""
    return f"<table>{caption}{''.join(rows)}</table>"
